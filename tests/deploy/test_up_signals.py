"""Ctrl-C on `glh up --sim`: every child stops, the recording is finalised and readable, a summary prints."""

import signal
import time

from mcap.reader import make_reader

from recorder.read import Recording
from tests.helpers import glh, stop


def test_ctrl_c_stops_everything_and_finalises_the_recording(tmp_path):
    out = tmp_path / "rec"
    p = glh("up", "--sim", "--objects", "carambola,nailong,pitaya,jar", "--out", str(out))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("*.mcap")):  # bounded poll of the file system
        time.sleep(0.2)
    time.sleep(3.0)  # let a few periods run (a fixed bound, not a condition)
    p.send_signal(signal.SIGINT)
    stdout, stderr = stop(p, timeout=60)
    assert p.returncode == 0, stderr[-2000:]
    files = sorted(out.glob("*.mcap"))
    for f in files:  # finalised: the summary section and footer were written, no recovery needed
        with open(f, "rb") as fh:
            assert make_reader(fh).get_summary() is not None, f
    rec = Recording(files)
    assert any(True for _ in rec.messages("glh/rig1/glove/sample"))
    assert "Replay: glh view" in stdout or "no grasp episodes" in stdout
