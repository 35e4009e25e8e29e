"""`glh infer`: the inference service. Glove samples of every rig in, TK-STGN targets out.

    glh infer --checkpoint tk-stgn.pt
    glh infer --checkpoint tk-stgn.pt --device cuda --mode client --connect tcp/10.0.0.2:7447

Subscribes to `glh/*/glove/sample`, keeps a window of the last M samples per
rig and runs the model as soon as a sample completes a window: when the
service is idle the forward starts on that one sample at once; samples that
arrive while a forward runs are batched into the next one (a rig seen for the
first time is picked up on the fly). One thread decodes, batches, runs the
model and publishes; the Zenoh callback only queues the payload, so the two
never fight over the GIL. Publishes `glh/<rig>/target` (protocol.messages.Target: P-step θ̂
and ĥ, steady_prob = mean over nodes of σ(b̂), `t_capture_ns` of the newest
sample, the checkpoint's model id) and holds the liveliness token
`glh/<rig>/alive/infer` for every rig it serves (dropped after --rig-timeout
seconds of silence). A gap in a rig's `seq`, a sample that does not decode
(NaN, out of range, …) or one without kinematics resets that rig's window:
no target until M fresh samples; nothing malformed reaches the model.
Runs on CUDA when present (--device auto) and through ONNX Runtime on CPU
when it is installed (--backend auto). A status line on stderr every second:
rigs, targets/s, batch size, P-Time (glove capture -> target published)
p50/p99, forward time, gaps, rejected samples.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from inference.dataset import model_input
from protocol import codec, keys
from protocol.errors import DecodeError, GlhError, KeyExprError
from protocol.messages import ANGLE_MAX_RAD, FORCE_MAX_N, GloveSample, Target
from protocol.shutdown import stop_on_signals
from protocol.zenoh_args import add_zenoh_args, open_session

log = logging.getLogger("glh.infer")


@dataclass
class InferConfig:
    """One inference service."""

    checkpoint: str
    device: str = "auto"  # auto | cpu | cuda[:i]
    backend: str = "auto"  # auto | torch | onnx (inference/fast.py)
    threads: int | None = None  # CPU threads for the forward
    max_batch: int = 256
    rig_timeout_s: float = 5.0
    duration_s: float | None = None
    max_targets: int | None = None  # stop after this many targets in all (tests)
    status_every_s: float = 1.0

    def __post_init__(self) -> None:
        if self.device != "auto" and self.device != "cpu" and not self.device.startswith("cuda"):
            raise GlhError(f"--device {self.device!r}: use auto, cpu or cuda[:i]")
        if self.backend not in ("auto", "torch", "onnx"):
            raise GlhError(f"--backend {self.backend!r}: use auto, torch or onnx")
        if self.max_batch < 1 or self.rig_timeout_s <= 0:
            raise GlhError("--max-batch must be >= 1 and --rig-timeout > 0")


@dataclass
class RigWindow:
    samples: deque  # of (25, 4) float32 model inputs, maxlen M
    last_seq: int | None = None
    t_capture_ns: int = 0  # of the newest sample
    pending: bool = False  # a new sample since the last tick, and a full window
    seen_s: float = 0.0  # time.monotonic() of the last sample
    target_seq: int = 0


@dataclass
class BankStats:
    samples: int = 0
    gaps: int = 0
    rejected: int = 0  # did not decode, or no kinematics
    resets: int = 0


class WindowBank:
    """Per-rig windows of the last M samples: transport-free, thread-safe."""

    def __init__(self, history: int):
        self.history = history
        self.rigs: dict[str, RigWindow] = {}
        self.stats = BankStats()
        self.lock = threading.Lock()
        self.ready = threading.Event()  # set when some rig has a pending window

    def _rig(self, rig: str) -> RigWindow:
        if rig not in self.rigs:
            self.rigs[rig] = RigWindow(deque(maxlen=self.history))
        return self.rigs[rig]

    def is_pending(self, rig: str) -> bool:
        """rig has a full window that no forward has taken yet."""
        w = self.rigs.get(rig)
        return w is not None and w.pending

    def reset(self, rig: str) -> None:
        with self.lock:
            w = self._rig(rig)
            w.samples.clear()
            w.pending = False
            w.last_seq = None
            self.stats.resets += 1

    def reject(self, rig: str | None, reason: str) -> None:
        """A sample of rig (None: unknown) did not decode or is unusable: count it, reset the window."""
        self.stats.rejected += 1
        if rig is not None:
            self.reset(rig)

    def push(self, s: GloveSample) -> None:
        x = np.stack([s.bone_length_m, s.angle_rad, s.angular_velocity_rad_s, s.force_n], axis=-1)  # (25, 4)
        if not s.kinematics_valid or not np.isfinite(x).all():
            self.reject(s.rig, "no kinematics" if s.kinematics_valid else "non-finite values")
            return
        with self.lock:
            w = self._rig(s.rig)
            if w.last_seq is not None and s.seq != w.last_seq + 1:
                self.stats.gaps += 1
                self.stats.resets += 1
                w.samples.clear()
            w.last_seq = s.seq
            w.samples.append(model_input(x, s.pad_valid))
            w.t_capture_ns = s.t_capture_ns
            w.seen_s = time.monotonic()
            self.stats.samples += 1
            if len(w.samples) == self.history:
                w.pending = True
                self.ready.set()

    def take(self, max_batch: int) -> tuple[list[str], np.ndarray, list[int], list[int]]:
        """(rigs, x (B, M, 25, 4), t_capture_ns, target seq) of the pending rigs; clears them."""
        with self.lock:
            rigs = [r for r, w in self.rigs.items() if w.pending][:max_batch]
            xs, ts, seqs = [], [], []
            for r in rigs:
                w = self.rigs[r]
                w.pending = False
                xs.append(np.stack(w.samples))  # (M, 25, 4)
                ts.append(w.t_capture_ns)
                seqs.append(w.target_seq)
                w.target_seq += 1
            if not any(w.pending for w in self.rigs.values()):
                self.ready.clear()
        x = np.stack(xs) if xs else np.zeros((0, self.history, 25, 4), np.float32)
        return rigs, x, ts, seqs

    def expire(self, timeout_s: float) -> list[str]:
        """Forget rigs silent for timeout_s; returns them."""
        now = time.monotonic()
        with self.lock:
            gone = [r for r, w in self.rigs.items() if now - w.seen_s > timeout_s]
            for r in gone:
                del self.rigs[r]
        return gone


def make_targets(rigs: list[str], seqs: list[int], t_capture_ns: list[int], model_id: str,
                 theta: np.ndarray, force: np.ndarray, steady_logit: np.ndarray) -> list[Target]:
    """Model outputs (B, P, 25), (B, P, 25), (B, 25) -> one valid Target per rig (clipped to the wire ranges)."""
    theta = np.clip(theta, -ANGLE_MAX_RAD, ANGLE_MAX_RAD).astype(np.float32)
    force = np.clip(force, 0.0, FORCE_MAX_N).astype(np.float32)
    prob = 1.0 / (1.0 + np.exp(-steady_logit.astype(np.float64)))  # (B, 25)
    now = time.time_ns()
    return [Target(r, s, t, now, model_id, theta[i], force[i], float(prob[i].mean()))
            for i, (r, s, t) in enumerate(zip(rigs, seqs, t_capture_ns, strict=True))]


@dataclass
class ServiceStats:
    targets: int = 0
    ticks: int = 0
    per_rig: dict[str, int] = field(default_factory=dict)
    ptime_ms: deque = field(default_factory=lambda: deque(maxlen=5000))  # capture -> published
    forward_ms: deque = field(default_factory=lambda: deque(maxlen=5000))
    batch: deque = field(default_factory=lambda: deque(maxlen=5000))


def _pct(d: deque, q: float) -> float:
    return float(np.percentile(np.fromiter(d, float), q)) if d else float("nan")


def status_line(model_id: str, backend: str, device: str, bank: WindowBank, st: ServiceStats, rate: float) -> str:
    b = bank.stats
    return (f"infer [{model_id} {backend}/{device}] rigs={len(bank.rigs)} {rate:6.1f} targets/s "
            f"batch~{_pct(st.batch, 50):.0f} "
            f"P-Time p50 {_pct(st.ptime_ms, 50):.2f} ms p99 {_pct(st.ptime_ms, 99):.2f} ms "
            f"forward p50 {_pct(st.forward_ms, 50):.3f} ms  gaps={b.gaps} rejected={b.rejected}")


def run(cfg: InferConfig, zargs: argparse.Namespace, stop: threading.Event | None = None) -> ServiceStats:
    """Serve until duration / max_targets / stop."""
    import zenoh

    from inference.checkpoint import load_model
    from inference.fast import make_predictor

    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    stop = stop or threading.Event()
    model, ck = load_model(cfg.checkpoint)
    model_id = ck["model_id"]
    predict = make_predictor(model, cfg.backend, cfg.device, cfg.threads)  # type: ignore[arg-type]
    for b in sorted({1, min(cfg.max_batch, 32), cfg.max_batch}):  # first calls allocate: not on a rig's time
        predict(np.zeros((b, model.cfg.history, model.cfg.n_nodes, 4), np.float32))
    bank = WindowBank(model.cfg.history)
    st = ServiceStats()
    log.info("infer: %s (%s) on %s/%s, window M=%d, horizon P=%d", model_id, model.cfg.model, predict.backend,
             predict.device, model.cfg.history, model.cfg.horizon)

    # (key, payload) as received, decoded by the loop; bounded (~1 s of 200 rigs): under overload the oldest go,
    # and the seq gap they leave resets their rig's window (counted in gaps)
    inq: deque[tuple[str, bytes]] = deque(maxlen=16 * cfg.max_batch)
    wake = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:  # a Zenoh thread: hold the GIL as briefly as possible
        inq.append((str(sample.key_expr), sample.payload.to_bytes()))
        wake.set()

    def ingest(key: str, payload: bytes) -> None:
        try:
            msg = codec.decode(payload, key, expect=GloveSample)
        except DecodeError as e:
            try:
                rig = keys.parse(key).rig
            except KeyExprError:
                rig = None
            log.warning("dropped sample: %s", e)
            bank.reject(rig, e.reason)
            return
        bank.push(msg)

    with open_session(zargs) as session:
        sub = session.declare_subscriber(keys.glove_sample("*"), on_sample)
        publishers: dict[str, zenoh.Publisher] = {}
        tokens: dict[str, zenoh.LivelinessToken] = {}
        t_start = time.monotonic()
        t_status, n_status = t_start + cfg.status_every_s, 0
        try:
            while not stop.is_set():
                wake.clear()
                if not inq and not bank.ready.is_set():
                    wake.wait(0.05)
                # what arrived since the last forward is one batch; a second sample of a rig whose window is
                # still pending waits for the next one, so every sample gets its target (no coalescing)
                for _ in range(len(inq)):
                    key, payload = inq[0]
                    if bank.is_pending(key.split("/", 2)[1] if key.count("/") >= 2 else key):
                        break
                    inq.popleft()
                    ingest(key, payload)
                if bank.ready.is_set():
                    rigs, x, ts, seqs = bank.take(cfg.max_batch)
                    if rigs:
                        t0 = time.perf_counter()
                        theta, force, steady = predict(x)
                        st.forward_ms.append((time.perf_counter() - t0) * 1e3)
                        for tgt in make_targets(rigs, seqs, ts, model_id, theta, force, steady):
                            if tgt.rig not in publishers:
                                # reliable, like the glove's samples: a lost target trips the hand's watchdog;
                                # not express: a lone target leaves at once all the same, and a batch's
                                # targets share writes (~4 µs a put instead of ~70)
                                publishers[tgt.rig] = session.declare_publisher(
                                    keys.target(tgt.rig), express=False,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                                tokens[tgt.rig] = session.liveliness().declare_token(keys.alive(tgt.rig, "infer"))
                                log.info("infer: serving rig %s", tgt.rig)
                            publishers[tgt.rig].put(codec.encode(tgt, validate=False))  # built just now
                            st.ptime_ms.append((time.time_ns() - tgt.t_capture_ns) / 1e6)
                            st.per_rig[tgt.rig] = st.per_rig.get(tgt.rig, 0) + 1
                        st.targets += len(rigs)
                        st.ticks += 1
                        st.batch.append(len(rigs))
                now = time.monotonic()
                if now >= t_status:
                    for r in bank.expire(cfg.rig_timeout_s):
                        if r in tokens:
                            tokens.pop(r).undeclare()
                            publishers.pop(r).undeclare()
                            log.info("infer: rig %s went silent", r)
                    if cfg.status_every_s:
                        rate = (st.targets - n_status) / max(now - t_status + cfg.status_every_s, 1e-9)
                        print(status_line(model_id, predict.backend, predict.device, bank, st, rate),
                              file=sys.stderr, flush=True)
                    t_status, n_status = now + (cfg.status_every_s or 1.0), st.targets
                if cfg.max_targets and st.targets >= cfg.max_targets:
                    break
                if cfg.duration_s and now - t_start >= cfg.duration_s:
                    break
        finally:
            sub.undeclare()
            for tok in tokens.values():
                tok.undeclare()
            for p in publishers.values():
                p.undeclare()
    st.bank = bank.stats  # type: ignore[attr-defined]
    return st


EXAMPLES = """examples:
  glh infer --checkpoint tk-stgn.pt
  glh infer --checkpoint tk-stgn.pt --device cuda --mode client --connect tcp/10.0.0.2:7447
  glh infer --checkpoint act.pt --backend torch --threads 2 --duration 60
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="glh infer", description=__doc__.split("\n\n")[0].strip("` "),
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EXAMPLES)
    p.add_argument("--checkpoint", required=True, metavar="FILE", help="a checkpoint from `glh train`")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda[:i] (default: auto = cuda when present)")
    p.add_argument("--backend", choices=("auto", "torch", "onnx"), default="auto",
                   help="forward engine (default: auto = onnx on CPU when installed, else torch)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads for the forward")
    p.add_argument("--max-batch", type=int, default=256, help="rigs per forward at most (default: 256)")
    p.add_argument("--rig-timeout", type=float, default=5.0, metavar="S",
                   help="forget a rig silent for S seconds (default: 5)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_zenoh_args(p)
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # the GIL is handed over within 0.5 ms (not the default 5 ms) when a Zenoh thread waits for it
    sys.setswitchinterval(5e-4)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(name)s: %(message)s")
    try:
        cfg = InferConfig(checkpoint=args.checkpoint, device=args.device, backend=args.backend, threads=args.threads,
                          max_batch=args.max_batch, rig_timeout_s=args.rig_timeout, duration_s=args.duration)
        st = run(cfg, args, stop=stop_on_signals())
    except (GlhError, RuntimeError) as e:
        print(f"glh infer: {e}", file=sys.stderr)
        return 2
    print(f"glh infer: published {st.targets} targets for {len(st.per_rig)} rig(s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
