"""`glh record info`: keys, counts, rates, gaps, episodes, compression, truncated and recovered files.

    .venv/bin/pytest -q tests/recorder/test_info.py
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from protocol import codec
from protocol.messages import Event, GloveSample
from protocol.topology import NUM_NODES
from recorder.info import collect, main, render
from recorder.recover import recover
from recorder.writer import RECORDER_TOPIC, SessionWriter

T0 = 1_700_000_000_000_000_000
PERIOD_NS = 66_666_667  # 15 Hz


def _sample(rig: str, seq: int, t: int) -> GloveSample:
    z = np.zeros(NUM_NODES, np.float32)
    return GloveSample(rig, seq, t, "right", "hand-18.5cm-right", z + 0.03, z + 0.2, z, z + 1.0,
                       np.ones(NUM_NODES, bool))


def write(path: Path, skip_seq: set[int] = frozenset(), samples: int = 60, bad: int = 0) -> None:
    """One episode of `samples` glove samples at 15 Hz; seqs in skip_seq are never sent (a gap)."""
    with SessionWriter(path, {"rig": "demo"}, chunk_size=2048) as w:
        t = T0
        w.write("glh/demo/event", codec.encode(Event("demo", 0, t, "start", 0,
                                                     {"object": "jar", "grasp_mode": "side", "demonstrator": "d1"})), t)
        for i in range(samples):
            t = T0 + (i + 1) * PERIOD_NS
            if i not in skip_seq:
                w.write("glh/demo/glove/sample", codec.encode(_sample("demo", i, t)), t + 1000)
        for j in range(bad):
            w.write("glh/demo/glove/sample", b"\x81\xa1x\x01", t + 2000 + j)  # msgpack {"x": 1}: not a sample
        t += PERIOD_NS
        w.write("glh/demo/event", codec.encode(Event("demo", 1, t, "stop", 0, {"success": "true"})), t)


def test_counts_rates_gaps_episodes(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write(path, skip_seq={10, 11, 12, 30}, bad=2)
    info = collect(path)
    keys = {k.key: k for k in info.keys}
    s = keys["glh/demo/glove/sample"]
    assert s.schema == "glh.GloveSample" and s.count == 60 - 4  # the 2 bad ones are stored on recorder/malformed
    assert s.gaps == 2 and s.missing == 4  # seq 10-12 and 30
    assert s.undecodable == 2 and info.undecodable == 2
    assert abs(s.longest_silence_s - 4 * PERIOD_NS / 1e9) < 1e-3  # 3 missing samples: 4 periods of silence
    assert 13.0 < s.rate_hz < 15.5
    assert keys["glh/demo/event"].count == 2 and RECORDER_TOPIC in keys
    (ep,) = info.episodes
    assert (ep["object"], ep["grasp_mode"], ep["demonstrator"], ep["success"]) == ("jar", "side", "d1", "true")
    # messages stored on the sample key while open (flagged ones are on recorder/malformed)
    assert ep["samples"] == 56 and abs(ep["duration_s"] - 61 * PERIOD_NS / 1e9) < 1e-6
    (f,) = info.files
    assert f.complete and f.compression == "zstd" and f.chunks and f.chunks > 1
    assert f.uncompressed_bytes > 0 and f.bytes == path.stat().st_size
    assert abs(info.duration_s - 61 * PERIOD_NS / 1e9) < 1e-3
    text = render(info)
    assert "glh/demo/glove/sample" in text and "jar" in text and "nan" not in text.lower()


def test_json_cli_truncated_and_recovered(tmp_path: Path, capsys) -> None:
    d = tmp_path / "rec"
    d.mkdir()
    full = tmp_path / "full.mcap"
    write(full, samples=200)
    cut = d / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])  # a recorder killed mid-write
    assert main([str(cut), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["files"][0]["complete"] is False and got["files"][0]["compression"] is None
    n_cut = {k["key"]: k["count"] for k in got["keys"]}["glh/demo/glove/sample"]
    assert 0 < n_cut < 200
    assert main([str(cut)]) == 0
    assert "truncated" in capsys.readouterr().out
    recover(cut)  # the directory now holds cut.mcap and cut.recovered.mcap: info reads the recovered one
    info = collect(d)
    (f,) = info.files
    assert f.path.endswith(".recovered.mcap") and f.recovered_from and f.complete
    assert {k.key: k.count for k in info.keys}["glh/demo/glove/sample"] == n_cut
    assert "written by `glh record recover`" in render(info)


def test_cli_through_glh_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    write(path, samples=10)
    glh = shutil.which("glh", path=str(Path(sys.executable).parent))
    ok = subprocess.run([glh, "record", "info", str(path)], capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    assert "episodes:   1" in ok.stdout and "glh.GloveSample" in ok.stdout
    bad = subprocess.run([glh, "record", "info", str(tmp_path / "nope.mcap")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "nope.mcap" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_damaged_chunk_is_listed(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write(full, samples=300)
    data = bytearray(full.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)  # a disk error inside one chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    info = collect(bad)
    assert info.damage and info.damage[0]["file"] == str(bad) and info.damage[0]["length"] > 0
    lost = info.damage[0]["messages"]
    n = {k.key: k.count for k in info.keys}["glh/demo/glove/sample"]
    assert lost and n == 300 - lost  # everything else is read
    assert "skipped" in render(info) and f"{lost} messages lost" in render(info)
