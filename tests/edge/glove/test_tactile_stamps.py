"""Tactile frames are stamped one by one from their own arrival, not one time per serial read chunk."""

from __future__ import annotations

import os
import time

from edge.glove.tactile import FRAME_LEN, TactileReader, TactileStreamParser, encode_frame
from edge.glove.tactile_sim import PtyPair

COUNTS = [1000] * 25
WAIT_S = 10.0


def _frames(seq0: int, n: int) -> bytes:
    return b"".join(encode_frame(3, seq0 + k, COUNTS) for k in range(n))


def test_the_parser_says_how_many_bytes_followed_each_frame():
    p = TactileStreamParser()
    frames = p.feed(_frames(0, 3) + b"\xa5")  # a trailing half sync stays buffered
    assert [f.bytes_after for f in frames] == [2 * FRAME_LEN + 1, FRAME_LEN + 1, 1]


def test_frames_of_one_chunk_get_their_own_times_by_line_rate_and_board_rate():
    r = TactileReader("loop://", baud=921600, frame_rate_hz=200.0)
    r._t_prev_read = 1_000_000_000
    frames = TactileStreamParser().feed(_frames(10, 5))
    t_read = 2_000_000_000
    ts = r.stamp_frames(t_read, frames)
    assert ts[-1] == t_read  # the newest frame ended the chunk: it arrived when the read returned
    gaps = [b - a for a, b in zip(ts[:-1], ts[1:], strict=True)]
    assert all(g == 5_000_000 for g in gaps), gaps  # 200 Hz board: 5 ms per seq step, not one shared time
    # a seq gap (a lost frame) spaces its neighbours by two periods
    frames = TactileStreamParser().feed(encode_frame(3, 20, COUNTS) + encode_frame(3, 22, COUNTS))
    ts2 = r.stamp_frames(t_read + 50_000_000, frames)
    assert ts2[1] - ts2[0] == 10_000_000


def test_without_a_known_rate_the_line_rate_and_the_previous_read_bound_the_times():
    r = TactileReader("loop://", baud=115200)
    r._t_prev_read = 1_999_990_000  # 10 us before this read: no frame of it can be older
    frames = TactileStreamParser().feed(_frames(0, 3))
    ts = r.stamp_frames(2_000_000_000, frames)
    assert ts == sorted(set(ts)) and ts[-1] == 2_000_000_000
    assert ts[0] >= r._t_prev_read + 1  # clamped to after the previous read returned
    r2 = TactileReader("loop://", baud=115200)
    ts_free = r2.stamp_frames(2_000_000_000, TactileStreamParser().feed(_frames(0, 3)))
    byte_ns = 10e9 / 115200
    assert abs((ts_free[2] - ts_free[1]) - FRAME_LEN * byte_ns) < 2  # one frame's bytes apart at the line rate


def test_a_burst_over_a_pty_is_stamped_frame_by_frame():
    with PtyPair() as pty, TactileReader(pty.slave_path, frame_rate_hz=250.0) as reader:
        time.sleep(0.05)  # the reader is waiting on an idle line
        t_before = time.time_ns()
        os.write(pty.master_fd, _frames(100, 8))  # a board that was held up delivers 8 frames at once
        assert reader.wait_until(lambda r: r.stats.frames_ok >= 8, WAIT_S)
        t_after = time.time_ns()
        readings = reader.poll()
    ts = [x.t_capture_ns for x in readings]
    assert [x.board_seq for x in readings] == list(range(100, 108))
    assert len(set(ts)) == len(ts) and ts == sorted(ts)
    assert ts[-1] <= t_after
    # frames that came in the same read are 4 ms (one 250 Hz period) apart, not stamped alike
    same_read = [b - a for a, b in zip(ts[:-1], ts[1:], strict=True) if b - a < 3_000_000]
    assert not same_read, [b - a for a, b in zip(ts[:-1], ts[1:], strict=True)]
    assert ts[0] >= t_before - 8 * 4_000_000  # no earlier than the burst can have started
