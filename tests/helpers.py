"""Test helpers: run `glh` as a real child process, unique rig names, free loopback ports."""

from __future__ import annotations

import socket
import subprocess
import sys
import uuid


def glh(*args: str, **kw) -> subprocess.Popen:
    """Start `glh ARGS…` as a child process (same interpreter as the tests)."""
    return subprocess.Popen([sys.executable, "-m", "deploy.cli", *args], stdout=kw.pop("stdout", subprocess.PIPE),
                            stderr=kw.pop("stderr", subprocess.PIPE), text=True, **kw)


def unique_rig(prefix: str = "t") -> str:
    return f"{prefix}{uuid.uuid4().hex[:10]}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[str, str]:
    """SIGINT-free stop for children that end by themselves: wait, else kill; return (stdout, stderr)."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()
