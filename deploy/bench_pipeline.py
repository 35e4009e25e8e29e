"""`glh bench pipeline`: glove sample -> target -> command over Zenoh, separate processes on loopback.

    glh bench pipeline
    glh bench pipeline --samples 10000 --rate 250 --rigs 50,200 --json pipeline.json

Three measurements in one run, each against the same local router:

1. baseline: a bare Zenoh ping-pong between two Python processes (one-way = RTT / 2);
2. pipeline: `glh glove --source synthetic` -> `glh infer` -> `glh hand --driver ideal`, one rig
   at --rate Hz for --samples samples; P-Time = the command's t_command_ns - t_capture_ns
   (the glove's clock and the hand's clock are the same clock here), and glove -> target;
3. load: --rigs N rigs at 15 Hz from one publisher process into `glh infer`: targets per sample
   (drops) and glove -> target latency p50 / p99.

The checkpoint is a freshly initialised tk-stgn unless --checkpoint is given (latency does not
depend on the weights). Targets (SPEC §11): glove -> command <= 2 ms median, <= 5 ms p99.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from deploy.procs import free_port, spawn_glh, stop_all
from protocol import codec, keys
from protocol.messages import Command, GloveSample, Target
from protocol.zenoh_args import open_session, zenoh_args

PING, PONG = "glhbench/ping", "glhbench/pong"
TARGET_P50_MS, TARGET_P99_MS = 2.0, 5.0


def _pct(a: list[float]) -> dict[str, float]:
    x = np.asarray(a, dtype=np.float64)
    if not x.size:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan"), "n": 0}
    return {"p50_ms": float(np.median(x)), "p99_ms": float(np.percentile(x, 99)), "max_ms": float(x.max()),
            "n": int(x.size)}


def _client(endpoint: str) -> argparse.Namespace:
    return zenoh_args("client", connect=[endpoint], no_multicast=True)


def _wait_infer_ready(z, timeout_s: float = 120.0) -> None:
    """Feed a warm-up rig until `glh infer` answers it (model loaded, subscribed, routes up)."""
    rig = "warmup"
    answered = threading.Event()
    sub = z.declare_subscriber(keys.target(rig), lambda s: answered.set())
    pub = z.declare_publisher(keys.glove_sample(rig))
    s = GloveSample.example(rig)
    t_end = time.monotonic() + timeout_s
    while not answered.is_set():
        if time.monotonic() > t_end:
            raise RuntimeError(f"glh infer did not answer within {timeout_s:.0f} s")
        s.t_capture_ns = time.time_ns()
        pub.put(codec.encode(s))
        s.seq += 1
        answered.wait(0.02)
    sub.undeclare()
    pub.undeclare()


# -- 1. bare ping-pong ------------------------------------------------------------------------
def echo_main(endpoint: str) -> int:
    """Child: echo every ping payload back on the pong key until stdin closes."""
    import zenoh

    with open_session(_client(endpoint)) as z:
        pub = z.declare_publisher(PONG, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        z.declare_subscriber(PING, lambda s: pub.put(s.payload.to_bytes()))
        z.liveliness().declare_token("glhbench/alive/echo")
        print("READY", flush=True)
        sys.stdin.read()
    return 0


def bench_pingpong(endpoint: str, n: int) -> dict[str, float]:
    import zenoh

    rtt: list[float] = []
    got = threading.Event()
    child = subprocess.Popen([sys.executable, "-m", "deploy.bench_pipeline", "--echo", endpoint],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout and child.stdout.readline().strip() == "READY", "echo process did not start"
        with open_session(_client(endpoint)) as z:
            def on_pong(s) -> None:
                rtt.append((time.perf_counter_ns() - int(s.payload.to_bytes())) / 1e6)
                got.set()

            z.declare_subscriber(PONG, on_pong)
            pub = z.declare_publisher(PING, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
            for _ in range(200):  # until the route exists (bounded)
                got.clear()
                pub.put(str(time.perf_counter_ns()).encode())
                if got.wait(0.05):
                    break
            rtt.clear()
            for _ in range(n):
                got.clear()
                pub.put(str(time.perf_counter_ns()).encode())
                got.wait(1.0)
    finally:
        if child.stdin:
            child.stdin.close()
        child.wait(10)
    return _pct([r / 2 for r in rtt])


# -- 2. the pipeline ---------------------------------------------------------------------------
def bench_pipeline(endpoint: str, checkpoint: Path, samples: int, rate_hz: float) -> dict[str, dict]:
    rig = "benchpipe"
    zflags = ["--mode", "client", "--connect", endpoint, "--no-multicast"]
    commands: list[float] = []
    targets: list[float] = []
    done = threading.Event()
    hand_up = threading.Event()

    def on_command(s) -> None:
        c = codec.decode(s.payload.to_bytes(), str(s.key_expr), expect=Command)
        if not c.safe and c.t_capture_ns:
            commands.append((c.t_command_ns - c.t_capture_ns) / 1e6)
            if len(commands) >= samples:
                done.set()

    def on_target(s) -> None:
        t = codec.decode(s.payload.to_bytes(), str(s.key_expr), expect=Target)
        targets.append((t.t_infer_ns - t.t_capture_ns) / 1e6)

    with open_session(_client(endpoint)) as z:
        z.declare_subscriber(keys.command(rig), on_command)
        z.declare_subscriber(keys.target(rig), on_target)
        z.liveliness().declare_subscriber(keys.alive(rig, "hand"), lambda s: hand_up.set())
        infer = spawn_glh("infer", "--checkpoint", str(checkpoint), "--threads", "1", *zflags)
        hand = spawn_glh("hand", "--rig", rig, "--profile", "inspire-right", "--driver", "ideal",
                    "--rate", str(rate_hz), *zflags)
        glove = None
        try:
            if not hand_up.wait(60):
                raise RuntimeError("the hand-controller did not come up")
            _wait_infer_ready(z)
            glove = spawn_glh("glove", "--source", "synthetic", "--rig", rig, "--rate", str(rate_hz), "--no-raw",
                         "--max-samples", str(samples + int(rate_hz * 2)), *zflags)
            # done when enough commands arrived, or the glove finished and the pipeline went quiet
            threading.Thread(target=_quiet_after_exit, args=(glove, commands, done), daemon=True).start()
            done.wait(samples / rate_hz + 30)
        finally:
            stop_all((glove, hand, infer))
    return {"command": _pct(commands[:samples]), "target": _pct(targets[:samples])}


def _quiet_after_exit(proc: subprocess.Popen, counted: list, done: threading.Event, quiet_s: float = 0.5) -> None:
    proc.wait()
    n = -1
    while not done.is_set() and len(counted) != n:
        n = len(counted)
        done.wait(quiet_s)
    done.set()


# -- 3. many rigs ------------------------------------------------------------------------------
def load_publisher_main(endpoint: str, rigs: int, seconds: float) -> int:
    """Child: publish `rigs` rigs' glove samples at 15 Hz for `seconds`."""
    import zenoh

    names = [f"load{i:03d}" for i in range(rigs)]
    with open_session(_client(endpoint)) as z:
        pubs = [z.declare_publisher(keys.glove_sample(r), congestion_control=zenoh.CongestionControl.BLOCK)
                for r in names]
        print("READY", flush=True)
        sys.stdin.readline()  # go
        rng = np.random.default_rng(0)
        base = [GloveSample.example(r) for r in names]
        period, t0 = 1 / 15, time.monotonic()
        n_ticks = int(seconds * 15)
        for k in range(n_ticks):
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for s, pub in zip(base, pubs):
                s.seq = k
                s.t_capture_ns = time.time_ns()
                s.angle_rad = rng.uniform(0, 1, 25).astype(np.float32)
                pub.put(codec.encode(s))
        print(f"SENT {n_ticks * rigs}", flush=True)
        sys.stdin.readline()
    return 0


def bench_load(endpoint: str, checkpoint: Path, rigs: int, seconds: float) -> dict[str, float]:
    lat: list[float] = []
    lock = threading.Lock()

    def on_target(s) -> None:
        t = codec.decode(s.payload.to_bytes(), str(s.key_expr), expect=Target)
        if t.rig == "warmup":
            return
        with lock:
            lat.append((time.time_ns() - t.t_capture_ns) / 1e6)

    with open_session(_client(endpoint)) as z:
        z.declare_subscriber(keys.target("*"), on_target)
        infer = spawn_glh("infer", "--checkpoint", str(checkpoint), "--threads", "1", "--mode", "client",
                     "--connect", endpoint, "--no-multicast")
        pub = subprocess.Popen([sys.executable, "-m", "deploy.bench_pipeline", "--load-publisher", endpoint,
                                "--load-rigs", str(rigs), "--load-seconds", str(seconds)],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert pub.stdout and pub.stdout.readline().strip() == "READY", "load publisher did not start"
            _wait_infer_ready(z)
            pub.stdin.write("go\n")  # type: ignore[union-attr]
            pub.stdin.flush()  # type: ignore[union-attr]
            sent = int(pub.stdout.readline().split()[1])
            t_end = time.monotonic() + 5.0
            expected = sent - rigs * 3  # the first M-1 samples of each rig fill its window
            while time.monotonic() < t_end and len(lat) < expected:
                time.sleep(0.05)
        finally:
            if pub.stdin:
                pub.stdin.close()
            stop_all((pub, infer))
    out = _pct(lat)
    out.update(sent=sent, targets=len(lat), expected=expected, dropped=max(expected - len(lat), 0))
    return out


def _checkpoint(path: Path) -> Path:
    from inference.checkpoint import make_checkpoint, save_checkpoint
    from inference.model import TKSTGNConfig, build_model

    model = build_model(TKSTGNConfig())
    return save_checkpoint(make_checkpoint(model, {"note": "untrained, for latency only"}), path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="glh bench pipeline", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="examples:\n  glh bench pipeline\n"
                                       "  glh bench pipeline --samples 10000 --rate 250 --rigs 50,200 --json p.json")
    p.add_argument("--samples", type=int, default=10000, help="pipeline samples (default: 10000)")
    p.add_argument("--rate", type=float, default=250.0, help="pipeline glove rate, Hz (default: 250)")
    p.add_argument("--rigs", default="50,200", help="load test rig counts at 15 Hz (default: 50,200)")
    p.add_argument("--load-s", type=float, default=8.0, help="seconds per load test (default: 8)")
    p.add_argument("--pings", type=int, default=2000, help="ping-pong round trips (default: 2000)")
    p.add_argument("--checkpoint", type=Path, default=None, help="model to serve (default: untrained tk-stgn)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as flat JSON")
    p.add_argument("--echo", help=argparse.SUPPRESS)
    p.add_argument("--load-publisher", help=argparse.SUPPRESS)
    p.add_argument("--load-rigs", type=int, help=argparse.SUPPRESS)
    p.add_argument("--load-seconds", type=float, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.echo:
        return echo_main(a.echo)
    if a.load_publisher:
        return load_publisher_main(a.load_publisher, a.load_rigs, a.load_seconds)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn_glh("router", "--listen", endpoint, "--no-multicast")
    figures: dict[str, float] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="glh-pipe-") as tmp:
            ck = a.checkpoint or _checkpoint(Path(tmp) / "tk-stgn.pt")
            print("ping-pong …", file=sys.stderr, flush=True)
            for k, v in bench_pingpong(endpoint, a.pings).items():
                figures[f"pipeline.zenoh_pingpong.oneway.{k}"] = v
            print(f"pipeline: {a.samples} samples at {a.rate:g} Hz …", file=sys.stderr, flush=True)
            for hop, stats in bench_pipeline(endpoint, ck, a.samples, a.rate).items():
                for k, v in stats.items():
                    figures[f"pipeline.glove_to_{hop}.{k}"] = v
            for n in (int(x) for x in a.rigs.split(",") if x):
                print(f"load: {n} rigs at 15 Hz …", file=sys.stderr, flush=True)
                for k, v in bench_load(endpoint, ck, n, a.load_s).items():
                    figures[f"pipeline.load_{n}rigs.glove_to_target.{k}"] = v
    finally:
        stop_all((router,))
    p50 = figures.get("pipeline.glove_to_command.p50_ms", float("nan"))
    base = figures.get("pipeline.zenoh_pingpong.oneway.p50_ms", float("nan"))
    figures["pipeline.glove_to_command.p50_over_pingpong_ratio"] = p50 / base if base else float("nan")
    figures["pipeline.target.p50_ms"], figures["pipeline.target.p99_ms"] = TARGET_P50_MS, TARGET_P99_MS
    figures["pipeline.machine.cpu_count"] = os.cpu_count() or 0
    print("glh bench pipeline")
    print(f"{'measure':<58}{'value':>12}")
    for k, v in figures.items():
        print(f"{k:<58}{v:>12.3f}" if isinstance(v, float) else f"{k:<58}{v:>12}")
    if a.json:
        a.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
