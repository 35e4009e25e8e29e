"""The end-of-run summary of `glh up`: a grasp table only for grasps, and "—" where nothing was held."""

from __future__ import annotations

import numpy as np

from deploy.up import summary
from protocol import codec
from protocol.messages import Event, GloveSample
from recorder.writer import SessionWriter


def write_session(path, outcomes: list[tuple[str, bool]], rig: str = "rig1") -> None:
    """One episode per (object, held) written through the recorder's writer: start, 3 samples, stop."""
    t0 = 1_000_000_000_000
    z = np.zeros(25, np.float32)
    seq = {"s": 0, "e": 0}
    with SessionWriter(path) as w:
        for ep, (obj, held) in enumerate(outcomes):
            base = t0 + ep * 10_000_000_000
            ev = Event(rig, seq["e"], base, "start", ep, {"object": obj})
            seq["e"] += 1
            w.write(codec.key_for(ev), codec.encode(ev), base)
            for n in range(3):
                t = base + n * 66_666_667
                h = z.copy()
                h[0] = 2.0 * (n + 1)
                s = GloveSample(rig, seq["s"], t, "right", "hand-18.5cm-right", z + 0.03, z, z, h, np.ones(25, bool))
                seq["s"] += 1
                w.write(codec.key_for(s), codec.encode(s), t)
            t = base + 3 * 66_666_667
            ev = Event(rig, seq["e"], t, "stop", ep, {"success": str(held).lower()})
            seq["e"] += 1
            w.write(codec.key_for(ev), codec.encode(ev), t)


def test_a_failed_object_shows_a_dash_not_zero_forces(tmp_path):
    write_session(tmp_path / "s.mcap", [("bottleS", True), ("jar", False)])
    text = summary(tmp_path, 0, ["rig1"])
    rows = {line.split()[0]: line for line in text.splitlines()}
    assert "6.00 ± 0.00" in rows["bottleS"]  # its terminal force, one held attempt
    assert rows["jar"].split()[1:3] == ["1", "0"]
    assert "0.00" not in rows["jar"] and rows["jar"].split()[3:] == ["—"] * 5
    assert "SR 50 %" in text and "Replay: glh view" in text


def test_synthetic_gloves_get_no_grasp_table(tmp_path):
    write_session(tmp_path / "s.mcap", [("bottleS", True), ("jar", True)])
    text = summary(tmp_path, 0, ["rig1"], grasps=False)
    assert len(text.splitlines()) == 1 and "SR" not in text and "FEM" not in text
    assert text.startswith("2 synthetic glove episode(s)") and f"Replay: glh view {tmp_path / 's.mcap'}" in text


def test_glh_up_without_sim_ends_with_the_episode_line_not_a_grasp_table(tmp_path):
    from tests.helpers import free_port, glh, stop

    p = glh("up", "--port", str(free_port()), "--duration", "8", "--out", str(tmp_path / "rec"))
    out, err = stop(p, timeout=90)
    assert p.returncode == 0, err[-2000:]
    last = out.strip().splitlines()[-1]
    assert "synthetic glove episode(s) recorded" in last and "Replay: glh view" in last, out[-2000:]
    assert "SR " not in out and "FEM-AT" not in out and "0.00 ± 0.00" not in out
