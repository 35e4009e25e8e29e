"""The README's tour, as a new user runs it, in order and scaled down (short durations, few grasps, 1 epoch).

The commands are read from the README's tour block, so the test follows the README; only the
sizes are changed (SCALE), `--web` becomes `--save FILE` (a verifiable .rrd instead of a browser)
and a synthetic glove feeds the hand while `glh infer` serves. Each command is checked for its
exit status and for what the README says it produces. The local router is the test run's own
(GLH_ZENOH_ENDPOINT, see conftest.py), so the commands run with the README's flags.
"""

from __future__ import annotations

import re
import shlex
import signal
import subprocess
import threading
from pathlib import Path

import pytest

from recorder.read import Recording
from tests.helpers import glh, stop

pytestmark = pytest.mark.slow
README = Path(__file__).resolve().parents[1] / "README.md"

#: (command, flag) -> the scaled-down value
SCALE = {
    ("glove", "--duration"): "6",
    ("sim", "--objects"): "carambola,bottleS",
    ("sim", "--grasps"): "2",
    ("train", "--epochs"): "1",
    ("bench", "--objects"): "carambola",
}
BENCH_EXTRA = ["--attempts", "1", "--max-attempts", "1", "--jobs", "1", "--no-progress"]
# The simulated Inspire hand answers from a thread of the hand's own process: on a loaded machine that thread can
# miss the real hand's 25 ms reply window (a driver error, exit 3). The tour is not about reply timing (the fault
# tests are): give the simulator 0.5 s.
HAND_EXTRA = ["--timeout", "0.5"]


def tour() -> list[tuple[list[str], bool]]:
    """The tour block's commands as (argv without `glh`, runs in the background)."""
    text = README.read_text()
    block = re.search(r"## A tour[^\n]*\n+```sh\n(.*?)```", text, re.S)
    assert block, "README has no tour block"
    lines, joined = [], ""
    for raw in block.group(1).splitlines():
        line = raw.split(" #", 1)[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if line.endswith("\\"):
            joined += line[:-1] + " "
            continue
        joined += line
        if joined.strip():
            lines.append(joined.strip())
        joined = ""
    out = []
    for line in lines:
        argv = shlex.split(line)
        background = argv[-1] == "&"
        argv = argv[:-1] if background else argv
        assert argv[0] == "glh", line
        out.append((argv[1:], background))
    return out


def scaled(argv: list[str]) -> list[str]:
    argv = list(argv)
    for i, a in enumerate(argv[:-1]):
        if (argv[0], a) in SCALE:
            argv[i + 1] = SCALE[(argv[0], a)]
    if argv[0] == "bench":
        argv += BENCH_EXTRA
    if argv[0] == "hand" and "sim://inspire" in argv:
        argv += HAND_EXTRA
    return argv


def run(argv: list[str], cwd: Path, timeout: float) -> str:
    p = glh(*argv, cwd=cwd)
    out, err = stop(p, timeout=timeout)
    assert p.returncode == 0, f"glh {' '.join(argv)} -> {p.returncode}\n{err[-3000:]}"
    assert "Traceback" not in err, err[-3000:]
    return out + err


class Background:
    """A `glh … &`: its output is read by threads, so a test can wait for a line of it."""

    def __init__(self, argv: list[str], cwd: Path) -> None:
        self.argv, self.p = argv, glh(*argv, cwd=cwd)
        self.lines: list[str] = []
        self.changed = threading.Condition()
        self.threads = [threading.Thread(target=self._read, args=(f,), daemon=True)
                        for f in (self.p.stdout, self.p.stderr)]
        for t in self.threads:
            t.start()

    def _read(self, f) -> None:
        for line in f:
            with self.changed:
                self.lines.append(line)
                self.changed.notify_all()
        with self.changed:  # end of output: the process is ending
            self.changed.notify_all()

    def wait_for(self, needle: str, timeout: float) -> None:
        with self.changed:
            ok = self.changed.wait_for(lambda: any(needle in line for line in self.lines) or self.p.poll() is not None,
                                       timeout)
        assert ok and any(needle in line for line in self.lines), \
            f"glh {self.argv[0]}: no {needle!r} within {timeout} s:\n{self.text()[-2000:]}"

    def wait_until(self, pred, timeout: float, what: str) -> None:
        """Until pred(all output so far) holds (or the process ended), at most timeout s."""
        with self.changed:
            ok = self.changed.wait_for(lambda: pred("".join(self.lines)) or self.p.poll() is not None, timeout)
        assert ok and pred(self.text()), f"glh {self.argv[0]}: no {what} within {timeout} s:\n{self.text()[-2000:]}"

    def text(self) -> str:
        with self.changed:
            return "".join(self.lines)

    def interrupt(self) -> str:
        """Ctrl-C: it must stop within 30 s with 0 or 130 and no traceback."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            self.p.wait(30)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            raise AssertionError(f"glh {self.argv[0]} ignored Ctrl-C for 30 s") from None
        for t in self.threads:
            t.join(5)
        text = self.text()
        assert self.p.returncode in (0, 130), f"glh {self.argv[0]} -> {self.p.returncode}\n{text[-3000:]}"
        assert "Traceback" not in text, text[-3000:]
        return text


def test_the_readme_tour_runs_in_order(tmp_path):
    steps = tour()
    names = [a[0] for a, _ in steps]
    assert names == ["router", "record", "glove", "sim", "train", "eval", "infer", "hand", "view", "bench"], names
    demos = tmp_path / "demos"
    background: dict[str, Background] = {}
    try:
        # glh router & ; glh record --out demos/ & ; glh glove --source sim --rig demo --duration 60
        for argv, bg in steps[:3]:
            argv = scaled(argv)
            if bg:
                background[argv[0]] = b = Background(argv, tmp_path)
                b.wait_for("recording" if argv[0] == "record" else "listening", 60)
            else:
                glove_text = run(argv, tmp_path, 120)
        # every sample the glove published is recorded, from seq 0 (how many it publishes in its 6 s depends on the
        # machine's load: a late tick is skipped, not sent twice); the recorder gets the last ones before Ctrl-C
        sent = re.search(r"glh glove: published (\d+) samples, (\d+) messages", glove_text)
        assert sent and int(sent[1]) >= 15, glove_text[-2000:]  # >= 1 s of its 15 Hz
        n_sent, m_sent = int(sent[1]), int(sent[2])
        background["record"].wait_until(lambda text: max(map(int, re.findall(r"total=(\d+)", text)), default=0)
                                        >= m_sent, 60, f"total >= {m_sent}")
        background.pop("record").interrupt()
        rec = Recording(demos)
        seqs = [m.seq for _k, _t, m in rec.messages("glh/demo/glove/sample")]
        assert seqs == list(range(n_sent)), f"the recording holds {len(seqs)} glove samples of {n_sent} sent"
        n_before = len(rec.episodes())
        assert n_before >= 1

        # glh sim demos … --out demos/  (the bench's demonstrations join the glove's recording)
        argv = scaled(steps[3][0])
        run(argv, tmp_path, 600)
        episodes = Recording(demos).episodes()
        assert len(episodes) - n_before == 2 * 2 * 2, [e.labels for e in episodes]  # objects × grasps × demonstrators

        # glh train … --epochs 10 --out tk-stgn.pt
        run(scaled(steps[4][0]), tmp_path, 600)
        from inference.checkpoint import load_model

        model, ck = load_model(tmp_path / "tk-stgn.pt")
        assert ck["model_id"].startswith("tk-stgn")

        # glh eval --checkpoint tk-stgn.pt --data demos/ … --split val
        text = run(scaled(steps[5][0]), tmp_path, 300)
        assert "tk-stgn" in text and "repeat-last" in text, text[-2000:]

        # glh infer --checkpoint tk-stgn.pt & ; glh hand --rig demo … (fed by a synthetic glove on rig demo)
        background["infer"] = Background(scaled(steps[6][0]), tmp_path)
        background["infer"].wait_for("infer:", 120)
        hand = background["hand"] = Background(scaled(steps[7][0]), tmp_path)
        hand.wait_for("hand demo", 60)
        run(["glove", "--source", "synthetic", "--rig", "demo", "--duration", "5"], tmp_path, 60)
        text = background.pop("hand").interrupt()
        commands = re.search(r"glh hand: (\d+) commands", text)
        assert commands and int(commands[1]) >= 30, text[-2000:]
        background.pop("infer").interrupt()

        # glh view demos/ --episode 3 --web -> --save: a verifiable .rrd
        argv = scaled(steps[8][0])
        argv = [a for a in argv if a != "--web"] + ["--save", str(tmp_path / "ep3.rrd")]
        run(argv, tmp_path, 300)
        from viewer.cli import _rerun_exe

        v = subprocess.run([_rerun_exe(), "rrd", "verify", str(tmp_path / "ep3.rrd")], capture_output=True,
                           text=True, timeout=60)
        assert v.returncode == 0, v.stdout + v.stderr

        # glh bench grasp --approach human,tk-stgn,admittance --objects seen --checkpoint tk-stgn=tk-stgn.pt
        text = run(scaled(steps[9][0]) + ["--out", str(tmp_path / "report")], tmp_path, 900)
        for approach in ("human", "tk-stgn", "admittance"):
            assert approach in text, text[-2000:]
        assert any((tmp_path / "report").iterdir())
    finally:
        for b in background.values():
            if b.p.poll() is None:
                b.p.kill()
            b.p.wait(20)
