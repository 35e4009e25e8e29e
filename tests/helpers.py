"""Test helpers: run `glh` as a real child process, unique rig names, free loopback ports."""

from __future__ import annotations

import subprocess
import uuid

from deploy.procs import free_port, spawn_glh

__all__ = ["free_port", "glh", "stop", "unique_rig"]


def glh(*args: str, **kw) -> subprocess.Popen:
    """Start `glh ARGS…` as a child process (same interpreter as the tests), stdout and stderr piped."""
    kw.setdefault("stdout", subprocess.PIPE)
    return spawn_glh(*args, **kw)


def unique_rig(prefix: str = "t") -> str:
    return f"{prefix}{uuid.uuid4().hex[:10]}"


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[str, str]:
    """SIGINT-free stop for children that end by themselves: wait, else kill; return (stdout, stderr)."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()
