"""Child `glh` processes: start one, stop several, find a free loopback port, find who holds a port.

    python -c "from deploy.procs import free_port; print(free_port())"
    python -c "from deploy.procs import port_holder; print(port_holder(7447))"

Used by `glh up`, the benchmarks that run real processes, and the tests. A child started with
`die_with_parent=True` gets SIGTERM when its parent dies, however it dies (even SIGKILL): the
child asks the kernel for it itself (prctl PR_SET_PDEATHSIG, Linux) as the first thing
`glh` does, told by the GLH_DIE_WITH environment variable, so no pre-exec hook runs in a
threaded parent.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

GLH = (sys.executable, "-m", "deploy.cli")  # the `glh` command of this interpreter
DIE_WITH_ENV = "GLH_DIE_WITH"  # the parent's pid: the child dies (SIGTERM) when it does
PR_SET_PDEATHSIG = 1


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a listener could bind host:port now (as a Zenoh listener would: SO_REUSEADDR)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def port_holder(port: int) -> str | None:
    """'pid N (command line)' of the process listening on TCP `port`, if /proc tells (Linux, same user)."""
    inodes: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                f = line.split()
                if len(f) > 9 and f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                    inodes.add(f"socket:[{f[9]}]")
    if not inodes:
        return None
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            for fd in (proc / "fd").iterdir():
                with contextlib.suppress(OSError):
                    if os.readlink(fd) in inodes:
                        argv = [a.decode(errors="replace") for a in
                                (proc / "cmdline").read_bytes().split(b"\0") if a]
                        at = next((i for i, a in enumerate(argv) if a == "deploy.cli" or a.endswith("/glh")), None)
                        cmd = " ".join(["glh", *argv[at + 1:]] if at is not None else argv)
                        return f"pid {proc.name}: {cmd[:100]}"
    return None


def die_with_parent() -> None:
    """In a child started with die_with_parent=True: SIGTERM me when my parent dies (no-op elsewhere)."""
    parent = os.environ.pop(DIE_WITH_ENV, None)  # not inherited by my own children
    if not parent or not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if str(os.getppid()) != parent:  # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


def spawn_glh(*args: str, die_with_parent: bool = False, **popen_kw) -> subprocess.Popen:
    """Start `glh ARGS…` (stdout discarded, stderr piped as text, unless popen_kw says otherwise).

    die_with_parent: the child gets SIGTERM when this process dies, even by SIGKILL (Linux). Spawn
    such children from a thread that lives as long as the process: the kernel ties it to the thread.
    """
    popen_kw.setdefault("stdout", subprocess.DEVNULL)
    popen_kw.setdefault("stderr", subprocess.PIPE)
    popen_kw.setdefault("text", True)
    if die_with_parent:
        popen_kw["env"] = {**(popen_kw.get("env") or os.environ), DIE_WITH_ENV: str(os.getpid())}
    return subprocess.Popen([*GLH, *args], **popen_kw)


def signal_all(procs: Iterable[subprocess.Popen | None], sig: int) -> None:
    for p in procs:
        if p is not None and p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(sig)


def stop_all(procs: Iterable[subprocess.Popen | None], sig: int = signal.SIGTERM, grace_s: float = 10.0) -> None:
    """Send `sig` to every running process, wait for all within one grace period, then kill the rest."""
    live = [p for p in procs if p is not None]
    signal_all(live, sig)
    deadline = time.monotonic() + grace_s
    for p in live:
        try:
            p.wait(max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def rss_mb(pid: int) -> float | None:
    """Resident memory of process `pid` in MB (VmRSS from /proc; None when it is gone or there is no /proc)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None
