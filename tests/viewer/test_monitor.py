import msgpack
import numpy as np

from protocol import codec, keys
from protocol.messages import Event, GloveSample
from tests.helpers import glh, stop
from viewer.monitor import Monitor, force_bar


def test_monitor_counts_gaps_and_malformed_and_never_shows_them():
    mon = Monitor()
    key = keys.glove_sample("rig1")
    for seq in (0, 1, 2, 5):
        s = GloveSample.example("rig1", seq)
        mon.on_payload(key, codec.encode(s))
    bad = msgpack.unpackb(codec.encode(GloveSample.example("rig1", 6)), raw=False)
    bad["force_n"] = np.full(25, np.nan, "<f4").tobytes()
    mon.on_payload(key, msgpack.packb(bad, use_bin_type=True))
    mon.on_payload(key, b"\xff\x00garbage")
    mon.on_payload(keys.event("rig1"), codec.encode(Event("rig1", 0, 0, "phase", 0, {"phase": "closing",
                                                                                      "object": "jar"})))
    v = mon.rigs["rig1"]
    assert (v.samples, v.gaps, v.bad, v.last_seq) == (4, 1, 2, 5)
    assert "closing jar" in v.line("rig1") and "gaps 1 bad 2" in v.line("rig1")


def test_force_bar_scales_per_finger():
    f = np.zeros(25, np.float32)
    f[3:7] = 2.5  # index finger: 10 N in total
    bar = force_bar(f)
    assert "I█" in bar and "T " in bar


def test_glh_up_runs_the_local_pipeline(tmp_path):
    """The README's main command, shortened: router + synthetic glove + monitor, clean exit."""
    p = glh("up", "--duration", "6", "--out", str(tmp_path / "rec"))
    out, err = stop(p, timeout=60)
    assert p.returncode == 0, err
    assert "rig1" in out and " Hz" in out
    summary = [line for line in err.splitlines() if line.startswith("glh up: rig1:")]
    assert summary and " 0 gaps, 0 malformed" in summary[0], err
    assert int(summary[0].split()[3]) >= 45  # ≥ 45 samples in 6 s at 15 Hz after start-up
