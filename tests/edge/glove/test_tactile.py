"""Tactile framing, stream parser, reader (pty and loop://) and pad health.

    .venv/bin/pytest -q tests/edge/glove/test_tactile.py
"""

from __future__ import annotations

import binascii
import logging
import struct

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.glove.calibration import Calibration, PadCalibration
from edge.glove.tactile import (
    FRAME_LEN,
    PadHealth,
    TactileReader,
    TactileStreamParser,
    crc16_ccitt,
    encode_frame,
)
from edge.glove.tactile_sim import PtyPair, SimulatedTactileBoard
from protocol.errors import SourceError
from protocol.messages import FORCE_MAX_N, RawTactileFrame
from protocol.topology import NODE_INDEX, NUM_NODES

WAIT_S = 5.0  # upper bound for any wait on the reader thread; tests finish far sooner

# the worked frame of edge/glove/TACTILE.md
WORKED_HEX = (
    "A5 5A 07 00 02 01 19 00 00 E8 03 D0 07 B8 0B A0 0F 88 13 70 17 58 1B 40 1F 28 23 10 27 F8 2A "
    "E0 2E C8 32 B0 36 98 3A 80 3E 68 42 50 46 38 4A 20 4E 08 52 F0 55 D8 59 C0 5D 27 25"
)
WORKED_COUNTS = [1000 * i for i in range(25)]


def struct_frame(board_id: int, seq: int, counts: list[int], n: int = 25) -> bytes:
    """The frame built from the format table alone (independent of encode_frame)."""
    body = struct.pack("<HHB", board_id, seq, n) + struct.pack(f"<{len(counts)}H", *counts)
    return b"\xa5\x5a" + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


def frames(board_id: int, seqs: range | list[int], base: int = 1000) -> list[bytes]:
    return [encode_frame(board_id, s, [(base + s + i) % 65536 for i in range(25)]) for s in seqs]


def sim_calibration(board: SimulatedTactileBoard, glove_id: int) -> Calibration:
    """The exact linear calibration of the simulated board's pad model."""
    pads = [PadCalibration(65535 * float(g0), (1.0 / float(k), 0.0))
            for g0, k in zip(board.g0, board.sensitivity, strict=True)]
    return Calibration(glove_id, "2025-01-01T00:00:00+00:00", "linear", pads)


# ---- format ---------------------------------------------------------------------------

def test_crc_check_value() -> None:
    assert crc16_ccitt(b"123456789") == 0x29B1
    assert crc16_ccitt(b"") == 0xFFFF


def bitwise_crc16_ccitt_false(data: bytes) -> int:
    """The CRC from its definition (poly 0x1021, init 0xFFFF, MSB first, no xorout), one bit at a time."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


@given(st.binary(max_size=200))
def test_crc_matches_definition(data: bytes) -> None:
    assert crc16_ccitt(data) == bitwise_crc16_ccitt_false(data)
    if data:  # a running CRC continues across chunks, as the parser feeds it
        cut = len(data) // 2
        assert crc16_ccitt(data[cut:], crc16_ccitt(data[:cut])) == crc16_ccitt(data)


def test_worked_frame_matches_table_and_doc() -> None:
    built = struct_frame(7, 258, WORKED_COUNTS)
    assert len(built) == FRAME_LEN == 59
    assert built == bytes.fromhex(WORKED_HEX)
    assert encode_frame(7, 258, WORKED_COUNTS) == built
    [fr] = TactileStreamParser().feed(built)
    assert (fr.board_id, fr.seq) == (7, 258)
    assert fr.raw_counts.dtype == np.uint16 and fr.raw_counts.tolist() == WORKED_COUNTS


def test_encode_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="25"):
        encode_frame(1, 0, [0] * 24)
    with pytest.raises(ValueError, match="65535"):
        encode_frame(1, 0, [70000] * 25)


# ---- parser ---------------------------------------------------------------------------

def test_garbage_before_and_between_is_skipped() -> None:
    a, b = frames(3, [10, 11])
    p = TactileStreamParser()
    out = p.feed(b"\x00\xa5\x13garbage" + a + b"\xa5\xa5\x5a" + b)
    # the "A5 5A" in the junk is a false sync: its window spans b, so it is a length/CRC error
    assert [f.seq for f in out] == [10, 11]
    assert p.stats.frames_ok == 2 and p.stats.seq_gaps == 0
    assert p.stats.bytes_skipped == 10 + 3 and p.stats.length_errors == 1
    assert p.buffered == 0


@pytest.mark.parametrize("damage", ["flip_count", "flip_crc", "truncate", "insert_sync"])
def test_corrupted_frame_between_two_good_ones_loses_only_itself(damage: str) -> None:
    a, bad, c = frames(9, [1, 2, 3])
    bad = bytearray(bad)
    if damage == "flip_count":
        bad[20] ^= 0x40
    elif damage == "flip_crc":
        bad[-1] ^= 0x01
    elif damage == "truncate":
        bad = bad[:30]
    else:
        bad[30:30] = b"\xa5\x5a\x09\x00"
    p = TactileStreamParser()
    out = p.feed(a + bytes(bad) + c)
    assert [f.seq for f in out] == [1, 3]
    assert p.stats.crc_errors >= 1
    assert p.stats.seq_gaps == 1
    assert p.stats.bytes_skipped == len(bad)


def test_wrong_pad_count_is_counted_and_skipped() -> None:
    short = struct_frame(4, 7, list(range(16)), n=16)
    good = encode_frame(4, 8, range(25))
    p = TactileStreamParser()
    out = p.feed(short + good)
    assert [f.seq for f in out] == [8]
    assert p.stats.length_errors == 1
    assert "16 pads" in (p.stats.last_error or "")


def test_seq_gaps_wrap_around() -> None:
    p = TactileStreamParser()
    out = p.feed(b"".join(frames(1, [65534, 65535, 0, 1, 5])))
    assert [f.seq for f in out] == [65534, 65535, 0, 1, 5]
    assert p.stats.seq_gaps == 1
    # another board has its own sequence
    p.feed(encode_frame(2, 100, range(25)))
    assert p.stats.seq_gaps == 1


def test_every_split_point_gives_the_same_frames() -> None:
    stream = b"".join(frames(5, range(3)))
    for cut in range(len(stream) + 1):
        p = TactileStreamParser()
        out = p.feed(stream[:cut]) + p.feed(stream[cut:])
        assert [f.seq for f in out] == [0, 1, 2], cut


@settings(max_examples=60, deadline=None)
@given(
    seqs=st.lists(st.integers(0, 65535), min_size=1, max_size=6),
    junk=st.lists(st.binary(max_size=20), min_size=7, max_size=7),
    cuts=st.lists(st.integers(0, 500), max_size=12),
)
def test_arbitrary_chunking_gives_the_same_frames(seqs: list[int], junk: list[bytes], cuts: list[int]) -> None:
    good = frames(77, seqs)
    stream = b"".join(j + f for j, f in zip(junk, good, strict=False)) + junk[-1]
    whole = TactileStreamParser()
    expected = [(f.seq, f.raw_counts.tolist()) for f in whole.feed(stream)]
    assert [s for s, _ in expected] == seqs  # junk never hides a good frame
    p, got, pos = TactileStreamParser(), [], 0
    for c in sorted(min(c, len(stream)) for c in cuts) + [len(stream)]:
        got += p.feed(stream[pos:c])
        pos = c
    assert [(f.seq, f.raw_counts.tolist()) for f in got] == expected
    assert p.stats == whole.stats


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_arbitrary_bytes_never_raise_and_every_byte_is_accounted(chunks: list[bytes]) -> None:
    p = TactileStreamParser()
    n_frames = sum(len(p.feed(c)) for c in chunks)
    total = sum(len(c) for c in chunks)
    assert p.stats.frames_ok == n_frames
    assert n_frames * FRAME_LEN + p.stats.bytes_skipped + p.buffered == total
    assert p.buffered < FRAME_LEN


# ---- reader over a pty ---------------------------------------------------------------

def constant_forces() -> np.ndarray:
    f = np.zeros(NUM_NODES)
    f[NODE_INDEX["Index3"]] = 5.0
    f[NODE_INDEX["Thumb3"]] = 12.5
    f[NODE_INDEX["Hand"]] = 40.0  # above FORCE_MAX_N: must clip
    return f


def test_reader_over_pty_gives_calibrated_forces() -> None:
    sens = np.linspace(0.015, 0.025, NUM_NODES)
    with PtyPair() as pty:
        board = SimulatedTactileBoard(pty.master_fd, board_id=5, rate_hz=500, force_fn=lambda t: constant_forces(),
                                      sensitivity=sens, seed=1)
        cal = sim_calibration(board, glove_id=5)
        with board, TactileReader(pty.slave_path, calibration=cal) as reader:
            assert reader.wait_until(lambda r: r.stats.frames_ok >= 20, WAIT_S)
            readings = reader.poll()
        assert len(readings) >= 20 and reader.stats.crc_errors == 0
    want = np.clip(constant_forces(), 0, FORCE_MAX_N)
    seqs = [r.board_seq for r in readings]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for r in readings:
        assert r.calibrated and r.board_id == 5
        assert r.raw_counts.shape == (NUM_NODES,) and r.force_n.dtype == np.float32
        np.testing.assert_allclose(r.force_n, want, atol=0.02)
    ts = [r.t_capture_ns for r in readings]
    assert ts == sorted(ts)
    msg = readings[-1].to_message("rig1", 0)
    assert isinstance(msg, RawTactileFrame) and msg.board_id == 5


def test_reader_survives_the_port_disappearing() -> None:
    pty = PtyPair()
    board = SimulatedTactileBoard(pty.master_fd, board_id=2, rate_hz=500)
    with board, TactileReader(pty.slave_path, reopen_backoff_s=(0.01, 0.05)) as reader:
        assert reader.wait_until(lambda r: r.stats.frames_ok >= 3, WAIT_S)
        board.stop()
        pty.close()  # unplugged: the device node is gone
        assert reader.wait_until(lambda r: r.stats.disconnects >= 1, WAIT_S)
        assert reader.running  # still trying to reopen, with backoff
        # (not asserting `connected`: another process may reuse the /dev/pts number meanwhile)
    assert not reader.running


def test_missing_port_at_start_is_a_helpful_source_error() -> None:
    with pytest.raises(SourceError) as e:
        TactileReader("/dev/glh-no-such-tactile-port").start()
    text = str(e.value)
    assert "/dev/glh-no-such-tactile-port" in text
    for hint in ("permissions", "cable", "--tactile-port"):
        assert hint in text


def test_calibration_of_another_glove_is_flagged_not_applied(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.ERROR, logger="edge.glove.tactile")
    with PtyPair() as pty, SimulatedTactileBoard(pty.master_fd, board_id=5, rate_hz=500,
                                                 force_fn=lambda t: constant_forces()) as board:
        other = sim_calibration(board, glove_id=99)
        with TactileReader(pty.slave_path, calibration=other) as reader:
            assert reader.wait_until(lambda r: r.stats.frames_ok >= 10, WAIT_S)
            readings = reader.poll()
            stats = reader.stats
        assert stats.calibration_mismatch >= len(readings) >= 10
        assert all(not r.calibrated and not r.force_n.any() for r in readings)
        errors = [r for r in caplog.records if r.levelno == logging.ERROR]
        assert len(errors) == 1 and "99" in errors[0].getMessage() and "5" in errors[0].getMessage()
        # without the id check the same calibration is applied
        with TactileReader(pty.slave_path, calibration=other, board_id_check=False) as reader:
            assert reader.wait(WAIT_S)
            r = reader.poll()[0]
        assert r.calibrated and r.force_n.max() > 1.0


def test_no_calibration_gives_raw_only() -> None:
    with PtyPair() as pty, SimulatedTactileBoard(pty.master_fd, board_id=3, rate_hz=500,
                                                 force_fn=lambda t: constant_forces()):
        with TactileReader(pty.slave_path) as reader:
            assert reader.wait(WAIT_S)
            r = reader.poll()[0]
    assert not r.calibrated and not r.force_n.any() and r.raw_counts.max() > 1000


# ---- reader over loop:// with injected corruption --------------------------------------

def loop_port() -> serial.SerialBase:
    return serial.serial_for_url("loop://", baudrate=921600, timeout=0.05, write_timeout=1.0)


@pytest.mark.parametrize("corruption", ["flip", "insert", "truncate", "cycle"])
def test_loop_corruption_loses_only_the_corrupted_frames(corruption: str) -> None:
    port = loop_port()
    board = SimulatedTactileBoard(port, board_id=8, rate_hz=1000, force_fn=lambda t: constant_forces(),
                                  corrupt_every=4, corruption=corruption, max_frames=42, seed=3)
    cal = sim_calibration(board, glove_id=8)
    with TactileReader(port, calibration=cal) as reader, board:
        assert board.wait_frames(42, WAIT_S)
        assert reader.wait_until(lambda r: r.stats.frames_ok >= 42 - len(board.corrupted_seqs), WAIT_S)
        readings = reader.poll()
        stats = reader.stats
    lost = board.corrupted_seqs
    assert lost == list(range(3, 42, 4))  # every 4th frame of 42
    assert [r.board_seq for r in readings] == [s for s in range(42) if s not in lost]
    assert all(r.calibrated for r in readings)
    np.testing.assert_allclose(readings[-1].force_n, np.clip(constant_forces(), 0, FORCE_MAX_N), atol=0.02)
    assert stats.crc_errors + stats.length_errors >= len(lost)
    if corruption == "flip":
        assert stats.crc_errors == len(lost) and stats.length_errors == 0
    assert stats.seq_gaps == len(lost)
    assert stats.bytes_skipped > 0


def test_loop_garbage_between_frames_loses_nothing() -> None:
    port = loop_port()
    board = SimulatedTactileBoard(port, board_id=8, rate_hz=1000, corrupt_every=3, corruption="garbage",
                                  max_frames=30, seed=4)
    with TactileReader(port) as reader, board:
        assert board.wait_frames(30, WAIT_S)
        assert reader.wait_until(lambda r: r.stats.frames_ok >= 30, WAIT_S)
        seqs = [r.board_seq for r in reader.poll()]
        stats = reader.stats
    assert seqs == list(range(30)) and board.corrupted_seqs == []
    assert stats.bytes_skipped > 0 and stats.seq_gaps == 0


class _FlakyPort:
    """Wraps a shared loop:// port; `broken` makes the next read fail like an unplugged USB adapter."""

    def __init__(self, inner: serial.SerialBase) -> None:
        self.inner, self.broken, self.is_open = inner, False, True

    @property
    def in_waiting(self) -> int:
        return self.inner.in_waiting

    def read(self, n: int) -> bytes:
        if self.broken:
            raise serial.SerialException("device reports readiness to read but returned no data")
        return self.inner.read(n)

    def close(self) -> None:
        self.is_open = False


def test_reader_reopens_after_a_disconnect() -> None:
    inner = loop_port()
    opened: list[_FlakyPort] = []
    fail_next_open = [False]

    class Reader(TactileReader):
        def _open_port(self):  # type: ignore[override]
            if fail_next_open[0]:
                fail_next_open[0] = False
                raise OSError(2, "No such file or directory")
            opened.append(_FlakyPort(inner))
            return opened[-1]

    with Reader("usb-adapter", reopen_backoff_s=(0.01, 0.05)) as reader, \
            SimulatedTactileBoard(inner, board_id=1, rate_hz=1000):
        assert reader.wait_until(lambda r: r.stats.frames_ok >= 5, WAIT_S)
        fail_next_open[0] = True
        opened[-1].broken = True
        assert reader.wait_until(lambda r: r.stats.reconnects >= 1, WAIT_S)
        n = reader.stats.frames_ok
        assert reader.wait_until(lambda r: r.stats.frames_ok >= n + 5, WAIT_S)
        stats = reader.stats
    assert stats.disconnects == 1 and len(opened) == 2 and not fail_next_open[0]


# ---- pad health -------------------------------------------------------------------------

def ms(t: float) -> int:
    return int(t * 1e6)


def test_pad_on_the_rail_is_invalid_after_half_a_second() -> None:
    h = PadHealth()
    raw = np.full(NUM_NODES, 1000, dtype=np.uint16)
    rng = np.random.default_rng(0)
    for t in range(0, 1000, 5):  # 1 s at 200 Hz, pad 3 shorted from 200 ms
        r = raw + rng.integers(0, 5, NUM_NODES).astype(np.uint16)
        if t >= 200:
            r[3] = 65535 - (t // 5) % 20  # at the rail even while it wobbles
        h.update(ms(t), r)
        if t == 650:
            assert h.valid_mask().all()
    mask = h.valid_mask()
    assert not mask[3] and mask.sum() == NUM_NODES - 1 and h.reasons()[3] == "rail"
    h.update(ms(1005), raw)
    assert h.valid_mask().all()


def test_stuck_pad_is_invalid_after_two_seconds_but_zero_is_fine() -> None:
    h = PadHealth()
    rng = np.random.default_rng(1)
    for t in range(0, 2500, 5):
        r = (2000 + rng.integers(0, 8, NUM_NODES)).astype(np.uint16)
        r[0] = 0  # unloaded pad reading exactly zero: normal
        r[7] = 3333  # frozen channel
        h.update(ms(t), r)
        if t == 1900:
            assert h.valid_mask().all()
    assert h.reasons()[7] == "stuck"
    assert h.valid_mask().sum() == NUM_NODES - 1


def test_pads_disabled_in_the_calibration_are_invalid() -> None:
    cal = Calibration.nominal(1)
    cal = Calibration(1, cal.created, "linear", [
        PadCalibration(0.0, (20.0, 0.0), enabled=(i != 4)) for i in range(NUM_NODES)
    ])
    h = PadHealth(cal)
    h.update(0, np.full(NUM_NODES, 100))
    assert h.valid_mask().tolist() == [i != 4 for i in range(NUM_NODES)]
    assert h.reasons()[4] == "disabled"
