"""`glh up`: the main job on this machine, supervised, with a live status view.

    glh up --duration 30              # router + synthetic glove + live monitor, 30 s
    glh up --rigs 3                   # three synthetic gloves
    glh up                            # until Ctrl-C

Starts, as child processes under one supervisor: the embedded Zenoh router
(tcp/127.0.0.1:7447) and one `glh glove --source synthetic` publisher per
rig; then shows the live monitor in the foreground. A child that dies is
restarted with exponential backoff (1 s, 2 s, 4 s, … at most 10 s). Ctrl-C or
SIGTERM stops everything: children get SIGINT, then SIGKILL after 5 s.

(The simulated world, inference, hand-controller and recorder join `glh up`
in later releases; see the README's roadmap.)
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from protocol.shutdown import stop_on_signals
from protocol.zenoh_args import DEFAULT_ENDPOINT, zenoh_args

STOP_GRACE_S = 5.0
MAX_BACKOFF_S = 10.0


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    log: list[str] = field(default_factory=list)

    def start(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", *self.argv],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)


class Supervisor:
    """Start children, restart the ones that die, stop them all on request."""

    def __init__(self, children: list[Child]):
        self.children = children
        self.events: list[str] = []

    def __enter__(self) -> Supervisor:
        for c in self.children:
            c.start()
        return self

    def poll(self) -> None:
        now = time.monotonic()
        for c in self.children:
            if c.proc is None or c.proc.poll() is None:
                if c.proc is None and now >= c.next_start:
                    c.start()
                continue
            code = c.proc.returncode
            c.restarts += 1
            delay = min(2.0 ** (c.restarts - 1), MAX_BACKOFF_S)
            self.events.append(f"{c.name} exited with code {code}; restart {c.restarts} in {delay:.0f} s")
            print(f"glh up: {self.events[-1]}", file=sys.stderr, flush=True)
            c.proc, c.next_start = None, now + delay

    def __exit__(self, *exc: object) -> None:
        for c in reversed(self.children):
            c.stop()
        deadline = time.monotonic() + STOP_GRACE_S
        for c in reversed(self.children):
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="glh up", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="examples:\n  glh up --duration 30\n  glh up --rigs 3")
    p.add_argument("--rigs", type=int, default=1, help="number of synthetic gloves (default: 1)")
    p.add_argument("--rate", type=float, default=15.0, help="model rate in Hz (default: 15)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the first glove (default: 0)")
    a = p.parse_args(argv)
    if not 1 <= a.rigs <= 64:
        p.error("--rigs: use 1..64")
    stop = stop_on_signals()
    children = [Child("router", ["router"])]
    children += [Child(f"glove rig{i + 1}", ["glove", "--source", "synthetic", "--rig", f"rig{i + 1}",
                                             "--rate", str(a.rate), "--seed", str(a.seed + i)])
                 for i in range(a.rigs)]
    print(f"glh up: router on {DEFAULT_ENDPOINT}, {a.rigs} synthetic glove(s); Ctrl-C stops", file=sys.stderr)
    from viewer import monitor

    with Supervisor(children) as sup:
        watchdog_stop = threading.Event()

        def watch() -> None:
            while not watchdog_stop.wait(0.2):
                sup.poll()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            mon = monitor.run(zenoh_args(), "*", a.duration, 1.0, stop)
        finally:
            watchdog_stop.set()
            watcher.join()
    for rig, v in sorted(mon.rigs.items()):
        print(f"glh up: {rig}: {v.samples} samples, {v.gaps} gaps, {v.bad} malformed", file=sys.stderr)
    for e in sup.events:
        print(f"glh up: event: {e}", file=sys.stderr)
    return 0
