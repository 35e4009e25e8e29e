"""The corrupt-MCAP matrix: (truncated, 64 bytes flipped mid-chunk, garbage, empty) x (glh view --save,
glh train, glh glove --source replay, glh record recover, glh record info, the Recording API).

Damaged files: everything readable is used, one warning line per damaged range, exit 0. Unreadable files:
one line naming the file, non-zero exit. Never a traceback."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

from deploy.procs import GLH, free_port
from edge.glove.publisher import Stamper, publish_order
from edge.glove.source import GloveConfig, make_source
from recorder.read import Recording, RecordingError, _File
from recorder.recover import recover
from recorder.writer import SessionWriter

DAMAGE = ("truncated", "flipped", "garbage", "empty")
READABLE = ("truncated", "flipped")
RIG = "crpt"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    d = tmp_path_factory.mktemp("corrupt")
    src = make_source(GloveConfig(rig=RIG, seed=1, raw=False, realtime=False))
    stamp = Stamper()
    t0 = 1_700_000_000_000_000_000
    good = d / "good.mcap"
    with SessionWriter(good, chunk_size=64 * 1024, flush_every_s=10) as w:  # 4 episodes, 7 chunks
        for k in range(4 * 11 * 15 + 2):
            t = t0 + k * 66_666_667
            for msg in publish_order(src.step(t)):
                key, payload = stamp(msg)
                w.write(key, payload, t + 1_000_000)
    data = good.read_bytes()
    (d / "truncated.mcap").write_bytes(data[: len(data) * 6 // 10])
    f = _File(good)
    assert len(f.chunks) >= 5
    mid_chunk = f.chunks[len(f.chunks) // 2]
    mid = (mid_chunk.offset + mid_chunk.end) // 2
    b = bytearray(data)
    b[mid:mid + 64] = bytes(x ^ 0xFF for x in b[mid:mid + 64])
    (d / "flipped.mcap").write_bytes(bytes(b))
    (d / "garbage.mcap").write_bytes(os.urandom(len(data) // 4))
    (d / "empty.mcap").write_bytes(b"")
    return {"dir": d, "total": sum(1 for _ in Recording(good).raw_messages("**")), "mid_chunk": mid_chunk}


def _run(args: list[str], timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GLH, *args], capture_output=True, text=True, timeout=timeout)


def _check(r: subprocess.CompletedProcess[str], damage: str, path: Path) -> list[str]:
    """The common contract of every cell; -> the damage warning lines."""
    assert "Traceback" not in r.stderr, r.stderr
    if damage in READABLE:
        assert r.returncode == 0, r.stderr
        lines = [line for line in r.stderr.splitlines() if "unreadable" in line and path.name in line]
        assert len(lines) == 1, r.stderr  # one line per damaged range: these files have one each
        return lines
    assert r.returncode != 0
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and path.name in lines[0], r.stderr
    assert ("not an MCAP" if damage == "garbage" else "empty") in lines[0]
    return lines


@pytest.mark.parametrize("damage", DAMAGE)
def test_view_save(corpus: dict, damage: str, tmp_path: Path) -> None:
    path = corpus["dir"] / f"{damage}.mcap"
    out = tmp_path / "out.rrd"
    r = _run(["view", str(path), "--save", str(out)])
    _check(r, damage, path)
    if damage in READABLE:
        assert out.stat().st_size > 0
        n = int(re.search(r"glh view: (\d+) messages", r.stdout + r.stderr).group(1))
        assert 0 < n < corpus["total"]


@pytest.mark.parametrize("damage", DAMAGE)
def test_train(corpus: dict, damage: str, tmp_path: Path) -> None:
    path = corpus["dir"] / f"{damage}.mcap"
    out = tmp_path / "m.pt"
    r = _run(["train", "--data", str(path), "--out", str(out), "--epochs", "1", "--graph-dim", "8", "--lstm-dim",
              "16", "--mlp-dim", "32", "--horizon", "2", "--no-progress", "--threads", "1", "--device", "cpu"])
    _check(r, damage, path)
    assert out.exists() == (damage in READABLE)


@pytest.mark.parametrize("damage", DAMAGE)
def test_replay(corpus: dict, damage: str) -> None:
    path = corpus["dir"] / f"{damage}.mcap"
    r = _run(["glove", "--source", "replay", "--from", str(path), "--speed", "100", "--rig", RIG, "--no-multicast",
              "--listen", f"tcp/127.0.0.1:{free_port()}"], timeout=120)
    _check(r, damage, path)
    if damage in READABLE:
        assert int(re.search(r"published (\d+) samples", r.stderr).group(1)) > 100


@pytest.mark.parametrize("damage", DAMAGE)
def test_recover(corpus: dict, damage: str, tmp_path: Path) -> None:
    path = corpus["dir"] / f"{damage}.mcap"
    out = tmp_path / "rec.mcap"
    r = _run(["record", "recover", str(path), "--out", str(out)])
    lines = _check(r, damage, path)
    if damage not in READABLE:
        return
    kept = int(re.search(r"kept (\d+) messages", r.stderr).group(1))
    assert sum(1 for _ in Recording(out).raw_messages("**")) == kept
    if damage == "flipped":  # exactly the middle chunk: its messages and its time range
        c = corpus["mid_chunk"]
        lost = int(re.search(r"lost ([\d,]+) messages", lines[0]).group(1).replace(",", ""))
        assert lost == c.messages and kept + lost == corpus["total"]
        assert "(complete, 1 damaged range(s), lost " in r.stderr
    else:
        assert "an unknown number" in lines[0] and "truncated" in r.stderr


@pytest.mark.parametrize("damage", DAMAGE)
def test_record_info(corpus: dict, damage: str) -> None:
    path = corpus["dir"] / f"{damage}.mcap"
    r = _run(["record", "info", str(path), "--json"])
    _check(r, damage, path)
    if damage in READABLE:
        import json

        info = json.loads(r.stdout)
        assert len(info["damage"]) == 1 and 0 < info["messages"] < corpus["total"]


@pytest.mark.parametrize("damage", DAMAGE)
def test_recording_api(corpus: dict, damage: str, caplog: pytest.LogCaptureFixture) -> None:
    """What `record info` and every other reader sees: Recording.check() lists each damaged range once."""
    path = corpus["dir"] / f"{damage}.mcap"
    if damage not in READABLE:
        with pytest.raises(RecordingError, match="not an MCAP" if damage == "garbage" else "empty"):
            Recording(path)
        return
    rec = Recording(path)
    dmg = rec.check()
    assert len(dmg) == 1
    rec.check()  # reading again warns no more
    assert len([r for r in caplog.records if r.name == "glh.read"]) == 1
    n = sum(1 for _ in rec.raw_messages("**"))
    if damage == "flipped":
        assert dmg[0].messages == corpus["mid_chunk"].messages and n + dmg[0].messages == corpus["total"]
        assert (dmg[0].t_start_ns, dmg[0].t_end_ns) == (corpus["mid_chunk"].t_start_ns, corpus["mid_chunk"].t_end_ns)
    else:
        assert dmg[0].messages is None and 0 < n < corpus["total"]
    assert recover(path, path.with_suffix(".fixed.mcap")).messages == n


def test_garbage_in_a_directory_is_skipped_with_one_line(corpus: dict, tmp_path: Path,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / "a.mcap").write_bytes((corpus["dir"] / "flipped.mcap").read_bytes())
    (tmp_path / "b.mcap").write_bytes((corpus["dir"] / "garbage.mcap").read_bytes())
    rec = Recording(tmp_path)
    assert [f.path.name for f in rec.files] == ["a.mcap"] and len(rec.unreadable) == 1
    assert any("b.mcap is not an MCAP" in r.getMessage() for r in caplog.records)


def test_overwritten_region_across_chunks_reads_the_chunks_after(corpus: dict, tmp_path: Path) -> None:
    """20 kB of garbage over a chunk boundary (headers included): the reader resyncs on the next chunk."""
    good = corpus["dir"] / "good.mcap"
    f = _File(good)
    a, b = f.chunks[2], f.chunks[3]
    data = bytearray(good.read_bytes())
    start = a.end - 10_000
    data[start:start + 20_000] = os.urandom(20_000)
    assert start + 20_000 > b.offset  # the next chunk's header is overwritten too
    bad = tmp_path / "over.mcap"
    bad.write_bytes(bytes(data))
    rec = Recording(bad)
    n = sum(1 for _ in rec.raw_messages("**"))
    dmg = rec.check()
    assert dmg and all(d.offset >= a.offset for d in dmg)
    later = sum(c.messages for c in f.chunks[4:])
    earlier = sum(c.messages for c in f.chunks[:2])
    assert earlier + later <= n < corpus["total"]  # everything outside the two hit chunks is read
    assert all(d.t_start_ns is not None and d.t_end_ns is not None for d in dmg)
    r = recover(bad, tmp_path / "over.fixed.mcap")
    assert r.messages == n and r.lost == corpus["total"] - n  # exact: the file's own count minus what was kept
