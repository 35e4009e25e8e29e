"""`glh calibrate tactile` end to end, in process, against a pty-backed simulated board.

    .venv/bin/pytest -q tests/edge/glove/test_calibrate_cli.py
"""

from __future__ import annotations

import io
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.glove import calibrate
from edge.glove.calibrate import G_STANDARD, parse_pads, parse_weight
from edge.glove.calibration import load
from edge.glove.tactile_sim import PtyPair, SimulatedTactileBoard
from protocol.topology import NODE_INDEX, NUM_NODES

PROMPT = re.compile(r"(Remove all weight from the glove|Place ([\d.]+) (g|kg) on pad (\w+)), then press Enter: $")


class Operator(io.TextIOBase):
    """The person at the bench: reads the last prompt, puts the asked weight on the simulated glove,
    waits until the board has sent frames under that load, then 'presses Enter'."""

    def __init__(self, out: io.StringIO, board: SimulatedTactileBoard, load_n: np.ndarray,
                 answers: int | None = None, interrupt_at: int | None = None, places_weights: bool = True) -> None:
        self.out, self.board, self.load_n, self.places_weights = out, board, load_n, places_weights
        self.answers, self.interrupt_at, self.asked = answers, interrupt_at, []

    def readable(self) -> bool:
        return True

    def readline(self, size: int = -1) -> str:  # type: ignore[override]
        m = PROMPT.search(self.out.getvalue())
        assert m, f"no prompt before reading stdin: {self.out.getvalue()[-200:]!r}"
        self.asked.append(m.group(1))
        if self.interrupt_at is not None and len(self.asked) > self.interrupt_at:
            raise KeyboardInterrupt
        if self.answers is not None and len(self.asked) > self.answers:
            return ""  # EOF
        self.load_n[:] = 0.0
        if m.group(2) and self.places_weights:
            kg = float(m.group(2)) / (1000 if m.group(3) == "g" else 1)
            self.load_n[NODE_INDEX[m.group(4)]] = kg * G_STANDARD
        sent = self.board.frames_sent
        assert self.board.wait_frames(sent + 3, 5.0)
        return "\n"


@pytest.fixture
def bench():
    """A simulated glove (board id 12) on a pty, its shared load, and a stdout buffer."""
    load_n = np.zeros(NUM_NODES)
    sens = np.linspace(0.012, 0.03, NUM_NODES)
    with PtyPair() as pty, SimulatedTactileBoard(pty.master_fd, board_id=12, rate_hz=500,
                                                 force_fn=lambda t: load_n.copy(), sensitivity=sens,
                                                 seed=5) as board:
        yield pty, board, load_n, io.StringIO()


def use_stdio(monkeypatch: pytest.MonkeyPatch, operator: Operator) -> Operator:
    """Route the command's stdout to the operator's buffer and its stdin to the operator
    (patched inside the test body: pytest re-installs its own capture between phases)."""
    monkeypatch.setattr(sys, "stdout", operator.out)
    monkeypatch.setattr(sys, "stdin", operator)
    return operator


def args(pty: PtyPair, out_file: Path, *extra: str) -> list[str]:
    return ["tactile", "--port", pty.slave_path, "--weights", "100g,0.5kg", "--pads", "Index3,thumb3",
            "--frames", "10", "--settle", "0.1", "--timeout", "3", "--out", str(out_file), *extra]


@pytest.mark.parametrize("model", ["linear", "poly2"])
def test_calibrate_end_to_end(bench, monkeypatch: pytest.MonkeyPatch, tmp_path: Path, model: str) -> None:
    pty, board, load_n, out = bench
    operator = use_stdio(monkeypatch, Operator(out, board, load_n))
    out_file = tmp_path / "glove12.toml"
    assert calibrate.main(args(pty, out_file, "--model", model, "--glove-id", "12")) == 0
    assert operator.asked == [
        "Remove all weight from the glove",
        "Place 100 g on pad Index3", "Place 100 g on pad Thumb3",
        "Place 0.5 kg on pad Index3", "Place 0.5 kg on pad Thumb3",
    ]
    text = out.getvalue()
    assert "Index3" in text and "R²" in text and f"wrote {out_file}" in text

    cal = load(out_file)
    assert cal.glove_id == 12 and cal.model == model
    pads = [NODE_INDEX["Thumb3"], NODE_INDEX["Index3"]]
    assert sorted(np.flatnonzero(cal.enabled_mask()).tolist()) == sorted(pads)
    for grams in (100, 200, 500, 800):
        f = np.zeros(NUM_NODES)
        f[pads] = grams / 1000 * G_STANDARD
        got = cal.apply(board.counts_for(f))
        np.testing.assert_allclose(got[pads], f[pads], rtol=0.04, err_msg=f"{grams} g")
        assert not got[[i for i in range(NUM_NODES) if i not in pads]].any()
    assert all(cal.pads[i].r2 > 0.99 for i in pads)


def test_end_of_input_aborts_cleanly(bench, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    pty, board, load_n, out = bench
    use_stdio(monkeypatch, Operator(out, board, load_n, answers=2))
    out_file = tmp_path / "glove12.toml"
    assert calibrate.main(args(pty, out_file)) == 2
    assert "aborted, nothing written" in capsys.readouterr().err
    assert not out_file.exists()


def test_ctrl_c_aborts_cleanly(bench, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    pty, board, load_n, out = bench
    use_stdio(monkeypatch, Operator(out, board, load_n, interrupt_at=1))
    out_file = tmp_path / "glove12.toml"
    assert calibrate.main(args(pty, out_file)) == 130
    assert "nothing written" in capsys.readouterr().err
    assert not out_file.exists() and not list(tmp_path.iterdir())


def test_no_response_writes_nothing(bench, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    pty, board, load_n, out = bench
    use_stdio(monkeypatch, Operator(out, board, load_n, places_weights=False))
    out_file = tmp_path / "glove12.toml"
    assert calibrate.main(args(pty, out_file)) == 1
    assert "no selected pad responded" in capsys.readouterr().err
    assert "DISABLED" in out.getvalue() and not out_file.exists()


def test_wrong_glove_id_is_refused(bench, monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    pty, board, load_n, out = bench
    use_stdio(monkeypatch, Operator(out, board, load_n))
    assert calibrate.main(args(pty, tmp_path / "x.toml", "--glove-id", "13")) == 1
    assert "reports id 12, not --glove-id 13" in capsys.readouterr().err


def test_missing_port_says_what_to_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = calibrate.main(["tactile", "--port", "/dev/glh-no-such-port", "--out", str(tmp_path / "x.toml")])
    assert code == 1
    err = capsys.readouterr().err
    assert "/dev/glh-no-such-port" in err and "permissions" in err


def test_help_shows_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    assert calibrate.main(["tactile", "--help"]) == 0
    text = capsys.readouterr().out
    assert "example:" in text and "glh calibrate tactile --port" in text and "--weights" in text
    assert calibrate.main(["--help"]) == 0
    assert "glh calibrate" in capsys.readouterr().out


@pytest.mark.parametrize("bad, message", [
    ("50lb", "unknown unit 'lb'"),
    ("50", "missing unit"),
    ("heavy", "expected a number and a unit"),
    ("0g", "more than zero"),
])
def test_bad_weights_are_usage_errors(bad: str, message: str, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ValueError, match=message):
        parse_weight(bad)
    code = calibrate.main(["tactile", "--port", "loop://", "--weights", f"100g,{bad}", "--out", str(tmp_path / "x")])
    assert code == 2 and message in capsys.readouterr().err


def test_weight_and_pad_parsing() -> None:
    assert parse_weight("100g").newtons == pytest.approx(0.1 * G_STANDARD)
    assert parse_weight(" 1 KG ").newtons == pytest.approx(G_STANDARD)
    assert parse_weight("0.5kg").label == "0.5 kg"
    assert parse_pads("all") == list(range(NUM_NODES))
    assert parse_pads("thumb3,Index3,Index3") == [NODE_INDEX["Thumb3"], NODE_INDEX["Index3"]]
    with pytest.raises(ValueError, match="unknown pad 'Index9'"):
        parse_pads("Index9")
