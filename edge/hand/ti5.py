"""Ti5 hand over RS485 batch frames (pyserial): framing and the `ti5` driver.

    glh hand --rig demo --profile ti5-right --driver ti5 --port sim://ti5 --simulated
    glh hand --rig lab3 --profile ti5-right-no-pinky --driver ti5 --port /dev/ttyUSB1

Frames (from the vendor's ROS SDK, details inferred):
18 bytes `FF FF | 03 | mode | … | FF FF`, no checksum; batch mode 0xA3 carries
6 × (angle byte, 00). The batch frame has no force limit and the hand sends
no reply, so the driver is open loop: read() reports the last set-points with
status STATUS_UNMEASURED and 0 N, flagged as echoed (position_measured and
force_measured False; when idle, read() writes the last frame again once it is older than
stale_after_s, so the echo is never older than that and a lost port is noticed),
and the controller enforces the force ceiling from the glove's pads alone.
Faults it can see: a write or flush that fails or is short (retried, then DriverError: any error pyserial
raises on a vanished port, termios.error from the flush included);
bytes from a hand that should never answer are discarded and counted.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from edge.hand.driver import STATUS_UNMEASURED, DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from edge.hand.serial_port import PORT_ERRORS, is_simulated, open_serial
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
        self.t_write_ns = 0  # when the last frame was written

    @property
    def simulated(self) -> bool:  # only ever when asked for by name
        return is_simulated(self.config.port)

    def describe(self) -> str:
        return f"ti5 on {self.config.port}" + (" (SIMULATED)" if self.simulated else "")

    def open(self) -> None:
        if not self.config.port:
            raise DriverError("ti5: no --port given (a serial device, e.g. /dev/ttyUSB1, or sim://ti5)")
        self.port, self.sim = open_serial(self.config.port, self.config.baudrate, self.config.timeout_s)
        if self.sim is not None:
            self.sim.start_faults(self.config.sim_faults, self.profile)
        for s, a in zip(self.slots, self.profile.actuators, strict=True):
            self.angles[s] = int(round(a.open_position))

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except PORT_ERRORS:
                pass
            self.port = None
        if self.sim is not None:
            self.sim.stop()

    def _drain(self) -> None:
        """A batch-mode hand never answers: whatever it sent is discarded and counted."""
        try:
            n = self.port.in_waiting
            if n:
                self.counters["unexpected bytes"] += len(self.port.read(n))
        except PORT_ERRORS:
            pass  # the write below reports a lost port

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        sp, _ = self.checked(setpoint, force_limit_n)
        for s, v in zip(self.slots, np.rint(sp).clip(0, 255), strict=True):
            self.angles[s] = int(v)
        self._write(batch_frame(self.angles))

    def _write(self, frame: bytes) -> None:
        self._drain()
        last: Exception | None = None
        for attempt in range(self.config.retries + 1):
            try:
                if self.port.write(frame) == FRAME_LEN:
                    self.port.flush()
                    self.t_write_ns = self.now_ns()
                    if attempt:
                        self.counters["retried"] += 1
                    return
                last = DriverError("short write")
            except PORT_ERRORS as e:  # flush(): termios.error, not an OSError, when the port vanished mid-write
                last = e if isinstance(e, OSError) else OSError(*e.args)  # "[Errno 5] Input/output error"
            self.counters["write failures"] += 1
        raise DriverError(f"ti5: {self.config.port}: write failed after {self.config.retries + 1} attempts: {last}")

    def read(self) -> DriverState:
        c = self.profile.num_actuators
        if self.t_write_ns and self.now_ns() - self.t_write_ns > self.config.stale_s * 1e9:
            # idle: the last frame again (the same angles: no motion), so the echo is at most one period old and
            # a port that went away is noticed now, not at the next command
            self._write(batch_frame(self.angles))
        pos = np.array([self.angles[s] for s in self.slots], float)
        stale = self.now_ns() - self.t_write_ns > self.config.stale_s * 1e9
        return DriverState(self.t_write_ns, pos, np.zeros(c), (STATUS_UNMEASURED,) * c, (0,) * c,
                           position_measured=(False,) * c, force_measured=(False,) * c, stale=(stale,) * c,
                           fault=("",) * c)

    def probe(self) -> list[tuple[str, str]]:
        return [("device", self.describe() + ": port opened"),
                ("identity", "not in the protocol (batch mode 0xA3 frames get no reply)"),
                ("firmware", "not in the protocol"),
                ("actuators", f"{N_SLOTS} slots"),
                ("positions", "not readable (open loop); nothing was sent, so the hand did not move"),
                ("status", "not in the protocol")]
