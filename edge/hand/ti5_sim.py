"""A simulated Ti5 hand served on a pseudo-terminal: parses batch frames, resynchronises on garbage.

    glh hand --rig demo --profile ti5-right --driver ti5 --port sim://ti5 --simulated

`SimTi5Hand.feed()` takes the bytes the host wrote, finds 18-byte batch
frames (edge/hand/ti5.py), applies their angles and counts bad frames; the
hand never answers (as the real one in batch mode). Injected faults
(edge/hand/sim_device.py): `mute` (that slot ignores its angle: the protocol
has no way to notice), `garbage` (the hand sends noise, which a batch-mode hand
never does: the driver counts it), `delay` and `status` (no effect: there are
no replies and no status), `unplug` (the pty closes: the next write fails).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from edge.hand import ti5
from protocol.errors import DriverError

log = logging.getLogger("glh.hand.sim")


class SimTi5Hand:
    def __init__(self) -> None:
        self.angles = [0] * ti5.N_SLOTS
        self.frames: list[bytes] = []
        self.bad_frames = 0
        self.mute: set[int] = set()
        self.noise = False
        self.pty: Any = None  # the PtyDevice serving this hand (serial_port.open_serial)
        self._schedule: Any = None
        self.t_last = 0.0
        self._buf = bytearray()
        self._cond = threading.Condition()

    def wait_frames(self, n: int, timeout_s: float = 2.0) -> bool:
        """Block until `n` frames arrived in all (the pty serves asynchronously); False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while len(self.frames) < n:
                if not self._cond.wait(max(0.0, deadline - time.monotonic())) and time.monotonic() >= deadline:
                    return False
            return True

    def feed(self, data: bytes) -> bytes:
        with self._cond:
            out = self._feed(data)
            self._cond.notify_all()
            return out

    def _feed(self, data: bytes) -> bytes:
        self._buf += data
        while True:
            start = self._buf.find(ti5.SYNC + bytes((ti5.ADDRESS,)))
            if start < 0:
                del self._buf[:max(0, len(self._buf) - 2)]
                break
            if start:
                self.bad_frames += 1
                del self._buf[:start]
            if len(self._buf) < ti5.FRAME_LEN:
                break
            raw = bytes(self._buf[:ti5.FRAME_LEN])
            try:
                angles = ti5.parse_batch_frame(raw)
                self.angles = [self.angles[i] if i in self.mute else a for i, a in enumerate(angles)]
                self.frames.append(raw)
                self.t_last = time.time()
                del self._buf[:ti5.FRAME_LEN]
            except DriverError:
                self.bad_frames += 1
                del self._buf[:2]
        return b"\x5a\xa5noise" if self.noise else b""

    # ---- fault injection -------------------------------------------------------------
    def start_faults(self, specs, profile) -> None:
        from edge.hand.sim_device import FaultSchedule, resolve_actuator

        self._schedule = FaultSchedule(tuple(specs), lambda a: resolve_actuator(profile, a))
        self._schedule.start(self)

    def inject(self, fault: Any, slot: Any) -> None:
        if fault.kind == "mute":
            self.mute.add(slot)
        elif fault.kind == "garbage":
            self.noise = True
        elif fault.kind == "unplug":
            self.pty.unplug()
        elif fault.kind == "clear":
            self.mute.clear()
            self.noise = False

    def stop(self) -> None:
        if self._schedule is not None:
            self._schedule.stop()
        if self.pty is not None:
            self.pty.stop()
        if self.frames:
            log.info("simulated ti5: stopped; last batch frame angles %s, written %.3f s before the port closed; "
                     "%d frames, %d bad", " ".join(map(str, self.angles)), time.time() - self.t_last, len(self.frames),
                     self.bad_frames)
