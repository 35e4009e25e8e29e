"""Child `glh` processes: start one, stop several, find a free loopback port.

    python -c "from deploy.procs import free_port; print(free_port())"

Used by `glh up`, the benchmarks that run real processes, and the tests.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable

GLH = (sys.executable, "-m", "deploy.cli")  # the `glh` command of this interpreter


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn_glh(*args: str, **popen_kw) -> subprocess.Popen:
    """Start `glh ARGS…` (stdout discarded, stderr piped as text, unless popen_kw says otherwise)."""
    popen_kw.setdefault("stdout", subprocess.DEVNULL)
    popen_kw.setdefault("stderr", subprocess.PIPE)
    popen_kw.setdefault("text", True)
    return subprocess.Popen([*GLH, *args], **popen_kw)


def stop_all(procs: Iterable[subprocess.Popen], sig: int = signal.SIGTERM, grace_s: float = 10.0) -> None:
    """Send `sig` to every running process, wait for all within one grace period, then kill the rest."""
    procs = [p for p in procs if p is not None]
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
