"""Mocap receiver end to end on loopback: UDP datagrams and a TCP server the receiver connects to.

    .venv/bin/pytest -q tests/edge/glove/test_mocap.py

Frames are built here with struct.pack from the offsets in edge/glove/bvh.py's docstring.
Every wait is on the receiver's condition (or a socket timeout), bounded.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from edge.glove.mocap import AxisBroadcaster, MocapReceiver, parse_url
from protocol.errors import ConfigError
from protocol.topology import HAND_JOINTS

TIMEOUT_S = 5.0
INDEX2 = HAND_JOINTS.index("HandIndex2")
RIGHT_WRIST, LEFT_WRIST = 16, 39  # 59-joint hierarchy


def frame(frame_index: int, right_deg: float = 30.0, left_deg: float = -30.0, *, nan: bool = False,
          token2: int = 0xEEFF) -> bytes:
    """A 59-joint binary frame without displacement: Index2 flexed about Z on both hands."""
    values = [0.0] * (6 + 3 * 58)
    for wrist, deg in ((RIGHT_WRIST, right_deg), (LEFT_WRIST, left_deg)):
        joint = wrist + INDEX2
        values[6 + 3 * (joint - 1) + 2] = math.nan if nan else deg
    h = bytearray(64)
    struct.pack_into("<H", h, 0, 0xDDFF)
    struct.pack_into("<H", h, 6, len(values))
    struct.pack_into("<I", h, 10, 0)
    h[14:22] = b"Avatar00"
    struct.pack_into("<I", h, 46, frame_index)
    struct.pack_into("<H", h, 62, token2)
    return bytes(h) + struct.pack(f"<{len(values)}f", *values)


def text_frame(deg: float) -> bytes:
    values = [0.0] * (6 + 3 * 58)
    values[6 + 3 * (RIGHT_WRIST + INDEX2 - 1) + 2] = deg
    return ("0 Avatar00 " + " ".join(f"{v:.4f}" for v in values) + " ||\n").encode()


@pytest.fixture
def server() -> Iterator[socket.socket]:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(TIMEOUT_S)
    yield srv
    srv.close()


def _accept(srv: socket.socket) -> socket.socket:
    conn, _ = srv.accept()
    conn.settimeout(TIMEOUT_S)
    return conn


def _collect(rx: MocapReceiver, n: int) -> list:
    """Poll until n samples arrived (bounded)."""
    got: list = []
    deadline = time.monotonic() + TIMEOUT_S
    while len(got) < n and time.monotonic() < deadline:
        rx.wait(deadline - time.monotonic())
        got += rx.poll()
    return got


# ----------------------------------------------------------------------------- urls

@pytest.mark.parametrize("url", ["http://127.0.0.1:7001", "udp://127.0.0.1", "tcp://:7001", "127.0.0.1:7001",
                                 "tcp://127.0.0.1:0", "udp://127.0.0.1:99999", "tcp://host:port", ""])
def test_bad_url_is_a_config_error_that_says_what_to_write(url: str) -> None:
    with pytest.raises(ConfigError, match="udp://HOST:PORT or tcp://HOST:PORT"):
        MocapReceiver(url)


def test_urls_parse() -> None:
    assert parse_url("udp://0.0.0.0:7012") == ("udp", "0.0.0.0", 7012)
    assert parse_url("TCP://axis.local:7001") == ("tcp", "axis.local", 7001)
    assert parse_url("udp://[::1]:7012") == ("udp", "::1", 7012)


def test_bad_sides_rejected() -> None:
    with pytest.raises(ConfigError):
        MocapReceiver("udp://127.0.0.1:0", sides=("middle",))


# ----------------------------------------------------------------------------- udp

def test_udp_frames_arrive_stamped_and_a_bad_datagram_loses_only_itself() -> None:
    with MocapReceiver("udp://127.0.0.1:0") as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        assert rx.port > 0
        dest = ("127.0.0.1", rx.port)
        t0 = time.time_ns()
        tx.sendto(frame(1), dest)
        tx.sendto(frame(2)[:500], dest)  # truncated datagram
        tx.sendto(frame(3, nan=True), dest)
        tx.sendto(b"\x00garbage", dest)
        tx.sendto(frame(4, token2=0), dest)
        tx.sendto(frame(5, 45.0, -45.0), dest)
        samples = _collect(rx, 4)
        t1 = time.time_ns()
        assert rx.wait_for(lambda: rx.stats.packets == 6, TIMEOUT_S)
        stats = rx.stats
    assert [(s.frame_index, s.side) for s in samples] == [(1, "right"), (1, "left"), (5, "right"), (5, "left")]
    assert all(t0 <= s.t_capture_ns <= t1 for s in samples)
    assert samples[0].angle_rad[INDEX2] == pytest.approx(math.radians(30), abs=1e-4)
    assert samples[1].angle_rad[INDEX2] == pytest.approx(math.radians(30), abs=1e-4)
    assert samples[3].angle_rad[INDEX2] == pytest.approx(math.radians(45), abs=1e-4)
    assert samples[2].rotation_deg.shape == (20, 3) and samples[2].rotation_deg[INDEX2, 2] == pytest.approx(45.0)
    assert stats.frames_ok == 2 and stats.frames_bad == 4
    assert stats.connected is True and rx.stats.connected is False  # bound while open, not after close


def test_udp_sides_filter_and_poll_returns_only_new_samples() -> None:
    with MocapReceiver("udp://127.0.0.1:0", sides=("left",)) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(frame(7), ("127.0.0.1", rx.port))
        assert rx.wait(TIMEOUT_S)
        got = rx.poll()
        assert [(s.side, s.frame_index) for s in got] == [("left", 7)]
        assert rx.poll() == []
        assert rx.wait(0.05) is False


def test_udp_text_frames() -> None:
    with MocapReceiver("udp://127.0.0.1:0", sides=("right",)) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.sendto(text_frame(30.0), ("127.0.0.1", rx.port))
        tx.sendto(text_frame(20.0), ("127.0.0.1", rx.port))
        got = _collect(rx, 2)
    assert [round(float(s.angle_rad[INDEX2]), 4) for s in got] == [round(math.radians(30), 4),
                                                                    round(math.radians(20), 4)]


def test_udp_close_is_prompt() -> None:
    rx = MocapReceiver("udp://127.0.0.1:0")
    rx.start()
    t = time.monotonic()
    rx.close()
    assert time.monotonic() - t < 1.0
    rx.close()  # idempotent


# ----------------------------------------------------------------------------- tcp

def test_tcp_stream_in_odd_chunks(server: socket.socket) -> None:
    port = server.getsockname()[1]
    with MocapReceiver(f"tcp://127.0.0.1:{port}", sides=("right",)) as rx:
        conn = _accept(server)
        assert rx.wait_for(lambda: rx.stats.connected, TIMEOUT_S)
        stream = frame(1) + b"\x13\x37junk" + frame(2, nan=True) + frame(3, 10.0) + frame(4, 20.0)
        with conn:
            for a in range(0, len(stream), 333):
                conn.sendall(stream[a:a + 333])
            got = _collect(rx, 3)
        assert [s.frame_index for s in got] == [1, 3, 4]
        assert got[1].angle_rad[INDEX2] == pytest.approx(math.radians(10), abs=1e-4)
        assert rx.stats.frames_bad == 2  # the junk run and the NaN frame
        assert rx.stats.connects == 1 and rx.stats.reconnects == 0


def test_tcp_reconnects_after_the_server_drops_and_a_partial_frame_does_not_poison(server: socket.socket) -> None:
    port = server.getsockname()[1]
    with MocapReceiver(f"tcp://127.0.0.1:{port}", sides=("right",), backoff_max_s=0.2) as rx:
        with _accept(server) as conn:
            conn.sendall(frame(1) + frame(2)[:300])  # then the connection drops mid-frame
            assert len(_collect(rx, 1)) == 1
        assert rx.wait_for(lambda: rx.stats.reconnects >= 1 or rx.stats.connects >= 2, TIMEOUT_S)
        with _accept(server) as conn:
            assert rx.wait_for(lambda: rx.stats.connected and rx.stats.connects == 2, TIMEOUT_S)
            conn.sendall(frame(3))
            got = _collect(rx, 1)
        assert [s.frame_index for s in got] == [3]
        assert rx.stats.reconnects >= 1


def test_tcp_connection_refused_is_retried_until_the_server_listens() -> None:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))  # bound, not listening: connects are refused
    port = srv.getsockname()[1]
    try:
        with MocapReceiver(f"tcp://127.0.0.1:{port}", sides=("right",), backoff_s=0.01, backoff_max_s=0.05) as rx:
            assert rx.wait_for(lambda: rx.stats.reconnects >= 2, TIMEOUT_S)
            assert not rx.stats.connected and "refused" in rx.stats.last_error.lower()
            srv.listen(1)
            srv.settimeout(TIMEOUT_S)
            with _accept(srv) as conn:
                conn.sendall(frame(9))
                got = _collect(rx, 1)
            assert [s.frame_index for s in got] == [9]
    finally:
        srv.close()


def test_tcp_close_is_prompt_while_connected_and_while_retrying(server: socket.socket) -> None:
    rx = MocapReceiver(f"tcp://127.0.0.1:{server.getsockname()[1]}")
    rx.start()
    conn = _accept(server)
    assert rx.wait_for(lambda: rx.stats.connected, TIMEOUT_S)
    t = time.monotonic()
    rx.close()
    assert time.monotonic() - t < 1.0
    conn.close()

    dead = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    dead.bind(("127.0.0.1", 0))
    rx = MocapReceiver(f"tcp://127.0.0.1:{dead.getsockname()[1]}", backoff_s=1.0, backoff_max_s=5.0)
    rx.start()
    assert rx.wait_for(lambda: bool(rx.stats.last_error), TIMEOUT_S)
    t = time.monotonic()
    rx.close()
    assert time.monotonic() - t < 1.0
    dead.close()


# ----------------------------------------------------------------------------- simulated Axis Studio

def test_axis_broadcaster_over_udp_round_trips_joint_angles() -> None:
    angles = np.linspace(-0.2, 1.2, 20)
    with MocapReceiver("udp://127.0.0.1:0") as rx, AxisBroadcaster(f"udp://127.0.0.1:{rx.port}") as tx:
        tx.send_angles({"right": angles, "left": angles[::-1]})
        got = _collect(rx, 2)
    by_side = {s.side: s for s in got}
    np.testing.assert_allclose(by_side["right"].angle_rad, angles, atol=1e-5)
    np.testing.assert_allclose(by_side["left"].angle_rad, angles[::-1], atol=1e-5)


@pytest.mark.parametrize("fmt", ["binary", "text"])
def test_axis_broadcaster_serves_tcp_clients_and_they_reconnect(fmt: str) -> None:
    with AxisBroadcaster("tcp://127.0.0.1:0", fmt=fmt, num_joints=60, with_disp=True) as tx, \
            MocapReceiver(f"tcp://127.0.0.1:{tx.port}", sides=("right",), backoff_max_s=0.2) as rx:
        assert tx.wait_clients(1, TIMEOUT_S)
        tx.send_angles({"right": np.full(20, 0.5)})
        [s] = _collect(rx, 1)
        assert s.pose.angle_rad[INDEX2] == pytest.approx(0.5, abs=1e-5)
        tx.drop_clients()
        assert rx.wait_for(lambda: rx.stats.connects >= 2, TIMEOUT_S)
        assert tx.wait_clients(1, TIMEOUT_S)
        tx.send_angles({"right": np.full(20, 0.25)})
        [s] = _collect(rx, 1)
        assert s.angle_rad[0] == pytest.approx(0.25, abs=1e-5)
        assert rx.stats.reconnects >= 1
