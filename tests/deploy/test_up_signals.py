"""Ctrl-C on `glh up --sim`: every child stops, the recording is finalised and readable, a summary prints."""

import signal
import threading

from mcap.reader import make_reader

from protocol import keys
from protocol.zenoh_args import open_session, zenoh_args
from recorder.read import Recording
from tests.helpers import free_port, glh, stop


def test_ctrl_c_stops_everything_and_finalises_the_recording(tmp_path):
    out, port = tmp_path / "rec", free_port()
    p = glh("up", "--sim", "--objects", "carambola,nailong,pitaya,jar", "--out", str(out), "--port", str(port))
    seen, enough = [0], threading.Event()

    def on_sample(_s) -> None:
        seen[0] += 1
        if seen[0] >= 30:  # two seconds of the closed loop running
            enough.set()

    with open_session(zenoh_args("client", connect=[f"tcp/127.0.0.1:{port}"], no_multicast=True)) as z:
        z.declare_subscriber(keys.glove_sample("rig1"), on_sample)
        assert enough.wait(180), f"only {seen[0]} glove samples from glh up"
    p.send_signal(signal.SIGINT)
    stdout, stderr = stop(p, timeout=60)
    assert p.returncode == 0, stderr[-2000:]
    files = sorted(out.glob("*.mcap"))
    for f in files:  # finalised: the summary section and footer were written, no recovery needed
        with open(f, "rb") as fh:
            assert make_reader(fh).get_summary() is not None, f
    rec = Recording(files)
    assert sum(1 for _ in rec.messages("glh/rig1/glove/sample")) >= 25
    assert "Replay: glh view" in stdout or "no grasp episodes" in stdout
    assert "Traceback" not in stderr
