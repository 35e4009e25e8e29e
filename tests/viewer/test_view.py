"""`glh view` replay: MCAP -> .rrd through send_columns batches, blueprint, episodes, truncated and unknown keys.

    .venv/bin/pytest -q tests/viewer/test_view.py
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from protocol import codec
from protocol.messages import GloveSample
from protocol.topology import NODE_INDEX, NUM_NODES
from recorder.writer import SessionWriter
from viewer import cli
from viewer.cli import _rerun_exe
from viewer.columns import decode_batch
from recorder.hand3d import forward
from viewer.synth import write_session


def _verify(rrd: Path) -> None:
    r = subprocess.run([_rerun_exe(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("view") / "demo.mcap"
    write_session(path, duration_s=12.0)
    return path


def test_help_has_examples(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "example" in out and "glh view" in out


def test_replay_mcap_and_episode_verify(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([str(session), "--save", str(tmp_path / "all.rrd")]) == 0
    assert cli.main([str(session), "--episode", "0", "--save", str(tmp_path / "ep.rrd")]) == 0
    assert "0 undecodable" in capsys.readouterr().out
    for name in ("all.rrd", "ep.rrd"):
        _verify(tmp_path / name)
    assert cli.main([str(session), "--episode", "99", "--save", str(tmp_path / "x.rrd")]) == 2


def test_truncated_and_unknown_keys(session: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cut = tmp_path / "cut.mcap"
    data = session.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert cli.main([str(cut), "--save", str(tmp_path / "cut.rrd")]) == 0
    assert "truncated" in caplog.text
    _verify(tmp_path / "cut.rrd")
    odd = tmp_path / "odd.mcap"
    with SessionWriter(odd, validate=False) as w:  # header check only: a NaN payload is stored on its key
        w.write("glh/demo/custom/thing", b"\x81\xa1a\x01", 1_000)
        bad = codec.encode(GloveSample.example("demo")).replace(np.float32(0.03).tobytes(),
                                                                np.float32(np.nan).tobytes(), 1)
        w.write("glh/demo/glove/sample", bad, 2_000)
        w.write("glh/demo/glove/sample", codec.encode(GloveSample.example("demo", seq=1)), 3_000)
    assert cli.main([str(odd), "--save", str(tmp_path / "odd.rrd")]) == 0
    assert "undecodable" in caplog.text
    _verify(tmp_path / "odd.rrd")


def test_column_decoder_agrees_with_codec() -> None:
    key = "glh/demo/glove/sample"
    good = [GloveSample.example("demo", seq=i) for i in range(3)]
    good[1].angle_rad[NODE_INDEX["Index1"]] = 0.5
    payloads = [codec.encode(m) for m in good]
    nan = codec.encode(GloveSample.example("demo")).replace(np.float32(0.03).tobytes(), np.float32(np.nan).tobytes(), 1)
    batches, bad = decode_batch(key, payloads + [nan, b"\xc1"])
    assert [i for i, _r in bad] == [3, 4] and "NaN" in bad[0][1]
    (batch,) = batches
    np.testing.assert_array_equal(batch.angle_rad, np.stack([m.angle_rad for m in good]))
    assert batch.seq.tolist() == [0, 1, 2] and batch.pad_valid.shape == (3, NUM_NODES)


def test_forward_kinematics_mirrors_and_flexes() -> None:
    bones = np.full(NUM_NODES, 0.03)
    flat, _ = forward(bones, np.zeros((1, NUM_NODES)))
    bent, strips = forward(bones, np.full((1, NUM_NODES), 0.8))
    left, _ = forward(bones, np.full((1, NUM_NODES), 0.8), "left")
    tip = NODE_INDEX["Middle3"]
    assert abs(flat[0, tip, 2]) < 1e-6 and bent[0, tip, 2] > 0.02  # flexion curls toward the palm side (+z)
    np.testing.assert_allclose(left[..., 0], -bent[..., 0], atol=1e-6)
    assert len(strips) == 6 and strips[0].shape[0] == 1


def test_recorder_rrd_and_view_share_one_layout(tmp_path: Path) -> None:
    """The recorder's own .rrd holds every entity the blueprint's hand and finger panels show, and the same
    entities as `glh view x.mcap --save` (read back with rerun's own chunk reader)."""
    from viewer.blueprint import _has, referenced, rrd_entities

    mcap = tmp_path / "demo.mcap"
    write_session(mcap, duration_s=6.0, rrd=True)
    recorded = rrd_entities(mcap.with_suffix(".rrd"))
    missing = [e for e in sorted(referenced(["demo"])) if not _has(recorded, e)]
    assert not missing, f"the recorder's .rrd lacks {missing}"
    assert {"demo/angle_rad/measured/index", "demo/force_n/target/thumb", "demo/hand3d/target/pads",
            "demo/target/steady_prob", "demo/latency_ms/capture_to_command"} <= recorded
    assert not any(e.endswith("/pads") and "/hand3d/" not in e for e in recorded)  # no second 3D layout
    assert cli.main([str(mcap), "--save", str(tmp_path / "view.rrd")]) == 0
    assert rrd_entities(tmp_path / "view.rrd") == recorded
    _verify(mcap.with_suffix(".rrd"))


def test_blueprint_hides_panels_without_data() -> None:
    from viewer.blueprint import finger_contents, rig_layout, view_names

    glove_only = {f"demo/angle_rad/measured/{f}" for f in ("thumb", "index")} | {"demo/force_n/measured/index"}
    per_quantity = {q: [f for f, _c in fingers] for q, _u, fingers in finger_contents("demo", glove_only)}
    assert per_quantity == {"θ": ["thumb", "index"], "h": ["index"]}
    names = view_names(rig_layout("demo", glove_only))
    assert names[1:] == ["thumb θ (rad)", "index θ (rad)", "index h (N)"], names  # no events, commands, ...
    full = view_names(rig_layout("demo"))
    assert len(full) == 1 + 1 + 12 + 3 and "steady probability (model)" in full and not any("̂" in n for n in full)


def test_titles_fit_their_panels() -> None:
    """Every panel title fits its panel at the browser test's 1600 px width (the web viewer is one canvas, so
    this is checked on the layout: ~7.5 px per character of the 13 px UI font, ~100 px of title-bar icons)."""
    from viewer.blueprint import FINGER_COLUMNS, rig_layout, view_names

    names = view_names(rig_layout("demo"))
    widths = {"hand": 1600 * 2 / 5, "panel": 1600 * 3 / 5 / FINGER_COLUMNS}
    for name in names:
        room = widths["hand"] if name.startswith("demo hand") or name.startswith("demo events") else widths["panel"]
        assert len(name) * 7.5 + 100 <= room, f"{name!r} is cut at {room:.0f} px"
    assert all("(" in n for n in names if " θ " in n or " h " in n)  # quantity and unit, not a bare finger name
