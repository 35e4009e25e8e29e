"""The shared status line: redrawn in place on a terminal, at most every 10 s into a log, never `nan`.

    .venv/bin/pytest -q tests/protocol/test_statusline.py
"""

from __future__ import annotations

import io
import os
import subprocess

import pytest

from protocol.statusline import ENV_EVERY_S, LOG_EVERY_S, StatusLine, num
from tests.helpers import free_port, glh, stop, unique_rig


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_into_a_log_at_most_every_10_s(monkeypatch) -> None:
    monkeypatch.delenv(ENV_EVERY_S, raising=False)
    out, clock = io.StringIO(), Clock()
    line = StatusLine(out, clock=clock)
    assert not line.tty and line.every_s == LOG_EVERY_S == 10.0
    shown = []
    for second in range(31):  # a service offers its line every second for 30 s
        clock.t = float(second)
        shown.append(line.show(f"rate {second}"))
    assert [s for s, ok in enumerate(shown) if ok] == [0, 10, 20, 30]
    assert out.getvalue() == "rate 0\nrate 10\nrate 20\nrate 30\n"
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
    made = []
    clock.t = 35.0
    assert not line.update(lambda: made.append(1) or "x") and not made  # not built when not due
    assert line.show("final", force=True) and out.getvalue().endswith("final\n")


def test_on_a_terminal_redrawn_in_place() -> None:
    out, clock = io.StringIO(), Clock()
    line = StatusLine(out, tty=True, clock=clock)
    for second in range(3):
        clock.t = float(second)
        assert line.show(f"rate {second}")
    line.end()
    assert out.getvalue() == "\rrate 0\x1b[K\rrate 1\x1b[K\rrate 2\x1b[K\n"
    block = io.StringIO()
    board = StatusLine(block, tty=True, clock=clock)
    board.show(["a", "b", "c"])
    board.show(["d", "e", "f"])
    assert block.getvalue() == "\ra\x1b[K\nb\x1b[K\nc\x1b[K" + "\x1b[2F\rd\x1b[K\ne\x1b[K\nf\x1b[K"


def test_environment_override(monkeypatch) -> None:
    monkeypatch.setenv(ENV_EVERY_S, "1")
    assert StatusLine(io.StringIO()).every_s == 1.0
    monkeypatch.setenv(ENV_EVERY_S, "soon")
    assert StatusLine(io.StringIO()).every_s == LOG_EVERY_S


def test_num_never_prints_nan() -> None:
    assert num(float("nan")) == "-" and num(None) == "-" and num(float("inf"), ".1f") == "-"
    assert num(1.2345) == "1.23" and num(3, ".0f") == "3"


def test_idle_inference_status_has_no_nan() -> None:
    from inference.serve import ServiceStats, WindowBank, status_line

    st = ServiceStats()
    idle = status_line("tk-stgn", "torch", "cpu", WindowBank(8), st, 0.0)
    assert "nan" not in idle.lower() and "idle" in idle and "P-Time" not in idle
    st.ptime_ms.extend([1.0, 2.0, 3.0])
    st.forward_ms.extend([0.5])
    st.batch.extend([1])
    busy = status_line("tk-stgn", "torch", "cpu", WindowBank(8), st, 15.0)
    assert "P-Time p50 2.00 ms" in busy and "nan" not in busy.lower()


@pytest.mark.slow
def test_glove_into_a_pipe_is_quiet() -> None:
    """A real `glh glove` whose stderr is a pipe (a log): one status line in 4 s, not four."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = glh("router", "--listen", endpoint, "--no-multicast")
    env = {k: v for k, v in os.environ.items() if k != ENV_EVERY_S}
    try:
        p = glh("glove", "--rig", unique_rig(), "--duration", "4", "--mode", "client", "--connect", endpoint,
                "--no-multicast", env=env, stdout=subprocess.DEVNULL)
        _out, err = stop(p, timeout=60)
    finally:
        router.terminate()
        stop(router)
    assert p.returncode == 0, err
    status = [line for line in err.splitlines() if line.startswith("glove ")]
    assert len(status) == 1, err  # at 1 s; the next would be at 11 s
    assert "\r" not in err and "nan" not in err.lower()
