"""Ti5 hand over RS485 batch frames (pyserial): framing and the `ti5` driver.

    glh hand --rig demo --profile ti5-right --driver ti5 --port sim://ti5
    glh hand --rig lab3 --profile ti5-right-no-pinky --driver ti5 --port /dev/ttyUSB1

Frames (from the vendor's ROS SDK, details inferred):
18 bytes `FF FF | 03 | mode | … | FF FF`, no checksum; batch mode 0xA3 carries
6 × (angle byte, 00). The batch frame has no force limit and the hand sends
no reply, so the driver is open loop: read() reports the last set-points with
status STATUS_UNMEASURED and 0 N, and the controller enforces the force
ceiling from the glove's pads alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from edge.hand.driver import STATUS_UNMEASURED, DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from edge.hand.serial_port import open_serial
from protocol.errors import DriverError

SYNC = b"\xff\xff"
ADDRESS = 0x03
MODE_BATCH = 0xA3
N_SLOTS = 6
FRAME_LEN = 18


def batch_frame(angles: list[int]) -> bytes:
    """FF FF 03 A3 a0 00 a1 00 … a5 00 FF FF (18 bytes)."""
    if len(angles) != N_SLOTS or any(not 0 <= a <= 0xFF for a in angles):
        raise DriverError(f"ti5: a batch frame takes {N_SLOTS} angle bytes 0..255, got {angles}")
    return SYNC + bytes((ADDRESS, MODE_BATCH)) + b"".join(bytes((a, 0)) for a in angles) + SYNC


def parse_batch_frame(raw: bytes) -> list[int]:
    if len(raw) != FRAME_LEN or raw[:2] != SYNC or raw[-2:] != SYNC or raw[2] != ADDRESS or raw[3] != MODE_BATCH:
        raise DriverError(f"ti5: not a batch frame: {raw.hex(' ')}")
    if any(raw[5 + 2 * i] for i in range(N_SLOTS)):
        raise DriverError(f"ti5: batch frame padding bytes must be 00: {raw.hex(' ')}")
    return [raw[4 + 2 * i] for i in range(N_SLOTS)]


class Ti5Driver(HandDriver):
    name = "ti5"
    measures_force = False

    def __init__(self, profile: HandProfile, config: DriverConfig | None = None):
        super().__init__(profile, config)
        self.slots = [a.driver_index for a in profile.actuators]
        if any(not 0 <= s < N_SLOTS for s in self.slots):
            raise DriverError(f"ti5: profile {profile.name} has driver_index outside 0..{N_SLOTS - 1}")
        self.port: Any = None
        self.angles = [0] * N_SLOTS

    def open(self) -> None:
        if not self.config.port:
            raise DriverError("ti5: no --port given (a serial device, e.g. /dev/ttyUSB1, or sim://ti5)")
        self.port = open_serial(self.config.port, self.config.baudrate, self.config.timeout_s)
        for s, a in zip(self.slots, self.profile.actuators, strict=True):
            self.angles[s] = int(round(a.open_position))

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        sp, _ = self.checked(setpoint, force_limit_n)
        for s, v in zip(self.slots, np.rint(sp).clip(0, 255), strict=True):
            self.angles[s] = int(v)
        frame = batch_frame(self.angles)
        last: Exception | None = None
        for _ in range(self.config.retries + 1):
            try:
                if self.port.write(frame) == FRAME_LEN:
                    return
                last = DriverError("short write")
            except OSError as e:
                last = e
        raise DriverError(f"ti5: {self.config.port}: write failed after {self.config.retries + 1} attempts: {last}")

    def read(self) -> DriverState:
        c = self.profile.num_actuators
        pos = np.array([self.angles[s] for s in self.slots], float)
        return DriverState(self.now_ns(), pos, np.zeros(c), (STATUS_UNMEASURED,) * c, (0,) * c)
