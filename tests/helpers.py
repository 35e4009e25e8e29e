"""Test helpers: run `glh` as a real child process, unique rig names, free loopback ports."""

from __future__ import annotations

import os
import subprocess
import uuid

from deploy.procs import free_port, spawn_glh
from protocol.statusline import ENV_EVERY_S

__all__ = ["free_port", "glh", "stop", "unique_rig"]


def glh(*args: str, **kw) -> subprocess.Popen:
    """Start `glh ARGS…` as a child process (same interpreter as the tests), stdout and stderr piped.

    Its status lines come every second (a pipe would get one every 10 s): tests wait on what they say.
    """
    kw.setdefault("stdout", subprocess.PIPE)
    kw.setdefault("env", {**os.environ, ENV_EVERY_S: "1"})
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
