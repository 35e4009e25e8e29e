"""A simulated 25-pad tactile board that speaks the framed format of edge/glove/tactile.py.

    python -m edge.glove.tactile_sim --seconds 2      # board on a pty; prints the path, reads it back

Per pad, with force F (N) from `force_fn(t)` (t = seconds since start):

    G   = g0 + k * F                     (conductance, normalised to full scale)
    raw = full_scale * G + noise         (noise: seeded normal, std `noise_counts`)

clipped to [0, 65535] and rounded. Frames are written at `rate_hz` to a pyserial
URL, an already open pyserial port (e.g. `loop://` shared with a reader), or an OS
file descriptor such as the master side of `os.openpty()` (see `PtyPair`).
`corrupt_every=N` damages every N-th frame sent (the N-th, 2N-th, ...) with one of:

    flip      flip one byte after the sync (a CRC error; n is left alone)
    insert    insert garbage (including a fake sync) in the middle of the frame
    truncate  cut the frame short
    garbage   write garbage *between* frames (no frame is lost, bytes are skipped)
    cycle     flip, insert, truncate in turn

`corrupted_seqs` lists the seqs of frames that were damaged (and so are lost).
"""

from __future__ import annotations

import argparse
import os
import select
import threading
import time
import tty
from collections.abc import Callable

import numpy as np
import serial

from edge.glove.tactile import FRAME_LEN, SYNC, encode_frame
from protocol.topology import NUM_NODES

FULL_SCALE = 65535
CORRUPTIONS = ("flip", "insert", "truncate", "garbage", "cycle")
LOSSY_CORRUPTIONS = ("flip", "insert", "truncate")
HEADER_MIN = 3  # a truncated frame keeps at least the sync and one byte

ForceFn = Callable[[float], np.ndarray]


class PtyPair:
    """A pseudo terminal in raw mode: the board writes `master_fd`, a reader opens `slave_path`.

    The slave fd stays open here until close(), so the device node and its raw
    termios settings persist while a reader opens and closes it.
    """

    def __init__(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        self.slave_path = os.ttyname(self.slave_fd)

    def close_master(self) -> None:
        """Pull the plug: readers of the slave see an I/O error."""
        if self.master_fd >= 0:
            os.close(self.master_fd)
            self.master_fd = -1

    def close(self) -> None:
        self.close_master()
        if self.slave_fd >= 0:
            os.close(self.slave_fd)
            self.slave_fd = -1

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SimulatedTactileBoard:
    """Writes framed tactile frames at `rate_hz` from a thread; start()/stop() or `with`."""

    def __init__(
        self,
        port_url_or_fd: str | int | serial.SerialBase,
        board_id: int = 1,
        rate_hz: float = 200.0,
        force_fn: ForceFn | None = None,
        sensitivity: float | np.ndarray = 0.02,
        g0: float | np.ndarray = 0.02,
        *,
        noise_counts: float = 2.0,
        seed: int = 0,
        corrupt_every: int | None = None,
        corruption: str = "flip",
        start_seq: int = 0,
        max_frames: int | None = None,
    ) -> None:
        if corruption not in CORRUPTIONS:
            raise ValueError(f"corruption: {corruption!r} is not one of {', '.join(CORRUPTIONS)}")
        if corrupt_every is not None and corrupt_every < 1:
            raise ValueError("corrupt_every: expected a positive integer")
        self.target = port_url_or_fd
        self.board_id = board_id
        self.rate_hz = rate_hz
        self.force_fn: ForceFn = force_fn or (lambda t: np.zeros(NUM_NODES))
        self.sensitivity = np.broadcast_to(np.asarray(sensitivity, dtype=np.float64), (NUM_NODES,)).copy()
        self.g0 = np.broadcast_to(np.asarray(g0, dtype=np.float64), (NUM_NODES,)).copy()
        self.noise_counts = noise_counts
        self.corrupt_every = corrupt_every
        self.corruption = corruption
        self.max_frames = max_frames
        self.seq = start_seq & 0xFFFF
        self.frames_sent = 0
        self.frames_dropped = 0  # the reader side was not draining (pty full / write timeout)
        self.corrupted_seqs: list[int] = []
        self.write_errors = 0
        self._rng = np.random.default_rng(seed)
        self._n_corrupted = 0
        self._stop = threading.Event()
        self._sent = threading.Condition()
        self._thread: threading.Thread | None = None
        self._ser: serial.SerialBase | None = None
        self._own_ser = False
        self._t0 = 0.0

    # ---- the pad model -----------------------------------------------------------------

    def counts_for(self, force_n: np.ndarray, noise: bool = False) -> np.ndarray:
        """(25,) uint16 raw counts the board sends for force_n (N) per pad."""
        f = np.broadcast_to(np.asarray(force_n, dtype=np.float64), (NUM_NODES,))
        raw = FULL_SCALE * (self.g0 + self.sensitivity * np.maximum(f, 0.0))
        if noise and self.noise_counts > 0:
            raw = raw + self._rng.normal(0.0, self.noise_counts, NUM_NODES)
        return np.clip(np.rint(raw), 0, FULL_SCALE).astype(np.uint16)

    def next_frame(self, t_s: float) -> bytes:
        """The bytes of the next frame (maybe corrupted); advances seq."""
        seq = self.seq
        frame = encode_frame(self.board_id, seq, self.counts_for(self.force_fn(t_s), noise=True))
        self.seq = (seq + 1) & 0xFFFF
        n = self.corrupt_every
        if n is not None and self.frames_sent % n == n - 1:
            frame = self._corrupt(frame, seq)
        return frame

    def _corrupt(self, frame: bytes, seq: int) -> bytes:
        mode = self.corruption
        if mode == "cycle":
            mode = LOSSY_CORRUPTIONS[self._n_corrupted % len(LOSSY_CORRUPTIONS)]
        self._n_corrupted += 1
        rng = self._rng
        if mode == "garbage":
            junk = bytes(rng.integers(0, 256, int(rng.integers(1, 12)), dtype=np.uint8)) + SYNC[:1]
            return junk + frame
        self.corrupted_seqs.append(seq)
        b = bytearray(frame)
        if mode == "flip":
            i = int(rng.choice([j for j in range(2, FRAME_LEN) if j != 6]))
            b[i] ^= 1 << int(rng.integers(0, 8))
            return bytes(b)
        if mode == "insert":
            junk = bytes(rng.integers(0, 256, int(rng.integers(1, 8)), dtype=np.uint8)) + SYNC
            i = int(rng.integers(3, FRAME_LEN - 3))
            return bytes(b[:i]) + junk + bytes(b[i:])
        # truncate
        return bytes(b[: int(rng.integers(HEADER_MIN, FRAME_LEN - 1))])

    # ---- output ------------------------------------------------------------------------

    def _open(self) -> None:
        t = self.target
        if isinstance(t, serial.SerialBase):
            self._ser = t
        elif isinstance(t, str):
            self._ser = serial.serial_for_url(t, baudrate=921600, write_timeout=0.2)
            self._own_ser = True
        else:
            os.set_blocking(t, False)

    def _write(self, data: bytes) -> None:
        if self._ser is not None:
            try:
                self._ser.write(data)
            except serial.SerialTimeoutException:
                self.frames_dropped += 1
            return
        if not isinstance(self.target, int):  # _open() set _ser for a port or URL: only a descriptor is left
            raise TypeError(f"tactile board output {self.target!r}: not a file descriptor")
        fd = self.target
        view = memoryview(data)
        deadline = time.monotonic() + 0.2
        while view and not self._stop.is_set():
            try:
                n = os.write(fd, view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    self.frames_dropped += 1
                    return
                select.select([], [fd], [], 0.02)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                self._write(self.next_frame(now - self._t0))
            except OSError:
                self.write_errors += 1  # the other side is gone; keep the clock running
            with self._sent:
                self.frames_sent += 1
                self._sent.notify_all()
            if self.max_frames is not None and self.frames_sent >= self.max_frames:
                break
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -10 * period:  # fell far behind (loaded machine): do not burst
                next_t = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def wait_frames(self, n: int, timeout_s: float) -> bool:
        """Block until at least n frames have been sent in total."""
        with self._sent:
            return self._sent.wait_for(lambda: self.frames_sent >= n, timeout=timeout_s)

    def start(self) -> SimulatedTactileBoard:
        if self._thread is None:
            self._open()
            self._t0 = time.monotonic()
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="tactile-sim", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        t, self._thread = self._thread, None
        if t is not None:
            t.join(timeout=2.0)
        if self._own_ser and self._ser is not None:
            self._ser.close()
            self._ser = None

    def __enter__(self) -> SimulatedTactileBoard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()



def main(argv: list[str] | None = None) -> int:
    """Demo: a board on a pty, read back with TactileReader for a few seconds."""
    from edge.glove.calibration import Calibration
    from edge.glove.tactile import TactileReader

    ap = argparse.ArgumentParser(prog="python -m edge.glove.tactile_sim", description=main.__doc__)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--board-id", type=int, default=1)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args(argv)

    def press(t: float) -> np.ndarray:
        return np.full(NUM_NODES, 5.0 * (1 + np.sin(2 * np.pi * t)))

    with PtyPair() as pty, SimulatedTactileBoard(pty.master_fd, args.board_id, args.rate, press):
        print(f"board {args.board_id} on {pty.slave_path}")
        cal = Calibration.nominal(args.board_id)
        with TactileReader(pty.slave_path, calibration=cal) as reader:
            end = time.monotonic() + args.seconds
            while time.monotonic() < end:
                if reader.wait(0.5):
                    last = reader.poll()[-1]
                    print(f"seq {last.board_seq:5d}  raw[0] {int(last.raw_counts[0]):5d}  "
                          f"F[0] {last.force_n[0]:6.2f} N", end="\r")
            print()
            print(reader.stats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
