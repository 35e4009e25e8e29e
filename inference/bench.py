"""`glh bench inference`: model forward latency at batch 1 and batched throughput, tk-stgn vs act.

    glh bench inference
    glh bench inference --json inference.json --threads 2 --batches 1,32,256

For each model (default configs, random weights: speed does not depend on
them; or --checkpoint files) and each backend (eager PyTorch, ONNX Runtime
when installed, CUDA when present), measured in one run on the same machine:
P-Time of the forward at batch 1 (median and p99 over --iters calls, after
warm-up) and throughput in windows/s at each batch size (median of 5 timed
repeats). The first row per model is the fast path the service uses
(`--backend auto`). Targets on 2 CPU cores: tk-stgn
≤ 0.3 ms median at batch 1 and ≥ 3,000 windows/s batched (200 rigs × 15 Hz).
Bounded: about a minute with the defaults.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from inference.fast import Backend, Predictor, make_predictor, onnx_available
from inference.model import GraspModel, TKSTGNConfig, build_model, parameter_count
from protocol.errors import ConfigError
from protocol.paths import positive_ints

TARGET_P50_MS = 0.3
TARGET_WINDOWS_PER_S = 3000.0


def latency_ms(predict: Predictor, x: np.ndarray, iters: int, budget_s: float) -> np.ndarray:
    for _ in range(min(50, iters)):
        predict(x)
    out = []
    t_end = time.perf_counter() + budget_s
    for _ in range(iters):
        t0 = time.perf_counter()
        predict(x)
        out.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end:
            break
    return np.array(out) * 1e3


def throughput(predict: Predictor, x: np.ndarray, budget_s: float) -> float:
    """windows/s: median of 5 repeats of as many calls as fit budget_s / 5."""
    predict(x)
    t0 = time.perf_counter()
    predict(x)
    per_call = max(time.perf_counter() - t0, 1e-6)
    calls = max(1, int(budget_s / 5 / per_call))
    rates = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            predict(x)
        rates.append(calls * x.shape[0] / (time.perf_counter() - t0))
    return float(np.median(rates))


def bench_model(name: str, model: GraspModel, backends: list[tuple[Backend, str]], batches: list[int], iters: int,
                threads: int, budget_s: float) -> dict[str, float | str]:
    out: dict[str, float | str] = {f"{name}.params": float(parameter_count(model))}
    cfg = model.cfg
    rng = np.random.default_rng(0)
    for i, (backend, device) in enumerate(backends):
        pred = make_predictor(model, backend, device, threads)
        tag = f"{name}.{pred.backend}" + (".cuda" if pred.device.startswith("cuda") else "")
        x1 = rng.random((1, cfg.history, cfg.n_nodes, 4), dtype=np.float32)
        lat = latency_ms(pred, x1, iters, budget_s)
        out[f"{tag}.batch1.p50_ms"] = float(np.median(lat))
        out[f"{tag}.batch1.p99_ms"] = float(np.percentile(lat, 99))
        for b in batches:
            xb = rng.random((b, cfg.history, cfg.n_nodes, 4), dtype=np.float32)
            out[f"{tag}.batch{b}.windows_per_s"] = throughput(pred, xb, budget_s / max(1, len(batches)))
        if i == 0:  # the fast path, under the model's own name
            out[f"{name}.batch1.p50_ms"] = out[f"{tag}.batch1.p50_ms"]
            out[f"{name}.batch1.p99_ms"] = out[f"{tag}.batch1.p99_ms"]
            out[f"{name}.best.windows_per_s"] = max(out[f"{tag}.batch{b}.windows_per_s"] for b in batches)
            out[f"{name}.fast_path"] = f"{pred.backend}/{pred.device}"
    return out


def table(res: dict, names: list[str], batches: list[int]) -> str:
    lines = [f"{'model/backend':<24} {'p50 ms':>8} {'p99 ms':>8} " + " ".join(f"{'b' + str(b) + ' win/s':>12}"
                                                                       for b in batches)]
    tags = sorted({k.rsplit(".batch1.p50_ms", 1)[0] for k in res if k.endswith(".batch1.p50_ms")
                   and k.count(".") > 2})
    for n in names:
        for tag in [t for t in tags if t.split(".")[0] == n]:
            cells = " ".join(f"{res[f'{tag}.batch{b}.windows_per_s']:>12,.0f}" for b in batches)
            lines.append(f"{tag:<24} {res[f'{tag}.batch1.p50_ms']:>8.3f} {res[f'{tag}.batch1.p99_ms']:>8.3f} {cells}")
    if "tk-stgn.batch1.p50_ms" in res:
        p50, best = res["tk-stgn.batch1.p50_ms"], res["tk-stgn.best.windows_per_s"]
        lines.append(f"\ntk-stgn fast path ({res['tk-stgn.fast_path']}): batch-1 p50 {p50:.3f} ms "
                     f"(target <= {TARGET_P50_MS} ms: {'met' if p50 <= TARGET_P50_MS else 'NOT met'}), "
                     f"best {best:,.0f} windows/s (target >= {TARGET_WINDOWS_PER_S:,.0f}: "
                     f"{'met' if best >= TARGET_WINDOWS_PER_S else 'NOT met'})")
        if "act.batch1.p50_ms" in res:
            lines.append(f"act / tk-stgn batch-1 p50: {res['act.batch1.p50_ms'] / p50:.2f}x")
    return "\n".join(lines)


EXAMPLES = """examples:
  glh bench inference
  glh bench inference --json inference.json --threads 2 --batches 1,32,256
  glh bench inference --checkpoint tk-stgn.pt act.pt
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="glh bench inference", description=__doc__.split("\n\n")[0].replace("`", ""),
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXAMPLES)
    p.add_argument("--models", default="tk-stgn,act", help="comma-separated (default: tk-stgn,act)")
    p.add_argument("--checkpoint", nargs="+", default=None, metavar="FILE", help="bench these checkpoints instead")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (default: 2)")
    p.add_argument("--batches", default="1,8,32,64,128,256", help="throughput batch sizes (default: %(default)s)")
    p.add_argument("--iters", type=int, default=2000, help="batch-1 calls per backend at most (default: 2000)")
    p.add_argument("--budget", type=float, default=4.0, metavar="S",
                   help="seconds per latency and per throughput sweep of one backend (default: 4)")
    p.add_argument("--json", metavar="FILE", help="write the figures as flat JSON")
    args = p.parse_args(argv)
    if args.threads < 1:
        raise ConfigError(f"--threads {args.threads}: use 1 or more")
    batches = positive_ints(args.batches, "--batches", "1,32,256")
    torch.set_num_threads(args.threads)
    if args.checkpoint:
        from inference.checkpoint import load_model

        models = [(lambda m: (m.cfg.model, m))(load_model(c)[0]) for c in args.checkpoint]
    else:
        models = [(n, build_model(TKSTGNConfig(model=n))) for n in args.models.split(",") if n]
    backends: list[tuple[Backend, str]] = [("auto", "cpu")]
    if onnx_available():
        backends += [("onnx", "cpu"), ("torch", "cpu")]
    if torch.cuda.is_available():
        backends.append(("torch", "cuda"))
    res: dict = {"threads": args.threads, "torch": torch.__version__, "machine": platform.machine(),
                 "cpu_count": float(__import__("os").cpu_count() or 0)}
    for name, model in models:
        print(f"benchmarking {name} ...", file=sys.stderr, flush=True)
        res.update(bench_model(name, model.eval(), backends, batches, args.iters, args.threads, args.budget))
    print(table(res, [n for n, _ in models], batches))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
