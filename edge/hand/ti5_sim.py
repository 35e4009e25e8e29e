"""A simulated Ti5 hand behind a pyserial-like port: parses batch frames, resynchronises on garbage.

    glh hand --rig demo --profile ti5-right --driver ti5 --port sim://ti5

`SimTi5Port.write()` feeds bytes to `SimTi5Hand`, which finds 18-byte batch
frames (edge/hand/ti5.py), applies their angles and counts bad frames; the
hand never answers (as the real one in batch mode), so read() returns b"".
"""

from __future__ import annotations

import threading

from edge.hand import ti5
from protocol.errors import DriverError


class SimTi5Hand:
    def __init__(self) -> None:
        self.angles = [0] * ti5.N_SLOTS
        self.frames: list[bytes] = []
        self.bad_frames = 0
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data
        while True:
            start = self._buf.find(ti5.SYNC + bytes((ti5.ADDRESS,)))
            if start < 0:
                del self._buf[:max(0, len(self._buf) - 2)]
                return
            if start:
                self.bad_frames += 1
                del self._buf[:start]
            if len(self._buf) < ti5.FRAME_LEN:
                return
            raw = bytes(self._buf[:ti5.FRAME_LEN])
            try:
                self.angles = ti5.parse_batch_frame(raw)
                self.frames.append(raw)
                del self._buf[:ti5.FRAME_LEN]
            except DriverError:
                self.bad_frames += 1
                del self._buf[:2]


class SimTi5Port:
    def __init__(self, hand: SimTi5Hand | None = None, timeout: float = 0.05):
        self.hand = hand or SimTi5Hand()
        self.timeout = timeout
        self.is_open = True
        self._lock = threading.Lock()

    def write(self, data: bytes) -> int:
        with self._lock:
            if not self.is_open:
                raise OSError("port is closed")
            self.hand.feed(bytes(data))
            return len(data)

    def read(self, n: int = 1) -> bytes:
        return b""

    def reset_input_buffer(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False
