"""Ruiyan RY-H1 over CAN (python-can): 0xAA position/speed/current frames, reply decoding, the driver.

    glh hand --rig demo --profile ry-h1-left --driver ruiyan --can-interface virtual
    glh hand --rig lab2 --profile ry-h1-left --driver ruiyan --can-interface socketcan --can-channel can0

Frames (verified from public scripts): standard 11-bit
id = motor id 1-6 (0 = broadcast), replies on 0x100 + id; 1 Mbit/s.
0xAA: `[AA, posL, posH, spdL, spdH, curL, curH, 00]`, position 0-4095 over
the full stroke. A reply is one little-endian u64 bitfield: cmd 8 bits,
status 8, position 12, velocity 12 (signed), current 12 (signed, mA),
force/tactile 12. 0xA0 reads info (same reply), 0xA5 clears errors.
With `--can-interface virtual` the driver starts the shipped simulated motor
set (edge/hand/ruiyan_sim.py) on the same channel, in this process.
The force limit travels as the current limit: force_max_n <-> `current_full_scale_ma`
(option, default 1500 mA, inferred); the reply's force field 0-4095 <-> force_max_n (inferred).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.hand.driver import DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from protocol.errors import DriverError

CMD_POSITION, CMD_READ_INFO, CMD_CLEAR_ERRORS = 0xAA, 0xA0, 0xA5
REPLY_BASE = 0x100
POSITION_MAX = 4095
FIELD_MAX = 4095
#: reply bitfield layout: name -> (lowest bit, width, signed)
REPLY_FIELDS: dict[str, tuple[int, int, bool]] = {
    "cmd": (0, 8, False), "status": (8, 8, False), "position": (16, 12, False),
    "velocity": (28, 12, True), "current_ma": (40, 12, True), "force": (52, 12, False),
}


def position_frame(position: int, speed: int, current_ma: int) -> bytes:
    """0xAA payload: [AA, posL, posH, spdL, spdH, curL, curH, 00]."""
    return struct.pack("<BHHHB", CMD_POSITION, position, speed, current_ma, 0)


def command_frame(cmd: int) -> bytes:
    return bytes((cmd, 0, 0, 0, 0, 0, 0, 0))


@dataclass(frozen=True)
class Reply:
    motor_id: int
    cmd: int
    status: int
    position: int
    velocity: int
    current_ma: int
    force: int


def decode_reply(arbitration_id: int, data: bytes) -> Reply:
    if not REPLY_BASE < arbitration_id <= REPLY_BASE + 0x7F or len(data) != 8:
        raise DriverError(f"ruiyan: not a reply: id {arbitration_id:#x}, {len(data)} bytes")
    (word,) = struct.unpack("<Q", bytes(data))
    vals: dict[str, int] = {}
    for name, (lo, width, signed) in REPLY_FIELDS.items():
        v = (word >> lo) & ((1 << width) - 1)
        vals[name] = v - (1 << width) if signed and v >> (width - 1) else v
    return Reply(arbitration_id - REPLY_BASE, **vals)


def encode_reply(r: Reply) -> tuple[int, bytes]:
    """(arbitration id, payload) of a reply (used by the simulated motors)."""
    word = 0
    for name, (lo, width, _) in REPLY_FIELDS.items():
        word |= (getattr(r, name) & ((1 << width) - 1)) << lo
    return REPLY_BASE + r.motor_id, struct.pack("<Q", word)


class RuiyanDriver(HandDriver):
    name = "ruiyan"

    def __init__(self, profile: HandProfile, config: DriverConfig | None = None):
        super().__init__(profile, config)
        self.ids = [a.driver_index for a in profile.actuators]  # (C,) motor ids
        if any(not 1 <= i <= 0x7F for i in self.ids):
            raise DriverError(f"ruiyan: profile {profile.name}: driver_index must be a motor id 1..127")
        self.bus: Any = None
        self.sim: Any = None
        self.replies: dict[int, Reply] = {}
        self.retried = 0

    def open(self) -> None:
        try:
            import can
        except ImportError as e:
            raise DriverError(f"ruiyan: python-can is not installed ({e})") from None
        c = self.config
        if c.can_interface == "virtual":
            from edge.hand.ruiyan_sim import SimRuiyanHand

            self.sim = SimRuiyanHand(self.ids, channel=c.can_channel, **c.options.get("sim", {}))
            self.sim.start()
        try:
            self.bus = can.Bus(interface=c.can_interface, channel=c.can_channel, bitrate=c.can_bitrate)
        except (can.CanError, OSError, ValueError) as e:
            raise DriverError(f"ruiyan: cannot open CAN {c.can_interface}:{c.can_channel}: {e}") from None
        self._exchange({i: command_frame(CMD_CLEAR_ERRORS) for i in self.ids})

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self.sim is not None:
            self.sim.stop()
            self.sim = None

    def _exchange(self, payloads: dict[int, bytes]) -> None:
        """Send one frame per motor, collect each motor's reply; retry the silent ones, then DriverError."""
        import can

        pending = dict(payloads)
        for attempt in range(self.config.retries + 1):
            for mid, data in pending.items():
                self.bus.send(can.Message(arbitration_id=mid, data=data, is_extended_id=False))
            deadline = time.monotonic() + self.config.timeout_s
            while pending and (left := deadline - time.monotonic()) > 0:
                msg = self.bus.recv(left)
                if msg is None:
                    break
                try:
                    r = decode_reply(msg.arbitration_id, msg.data)
                except DriverError:
                    continue  # other traffic on the bus
                if r.motor_id in pending:
                    self.replies[r.motor_id] = r
                    del pending[r.motor_id]
            if not pending:
                self.retried += bool(attempt)
                return
        raise DriverError(f"ruiyan: {self.config.can_interface}:{self.config.can_channel}: motors "
                          f"{sorted(pending)} did not answer after {self.config.retries + 1} attempts")

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        sp, fl = self.checked(setpoint, force_limit_n)
        speed = int(self.config.options.get("speed", 1000))
        full_ma = float(self.config.options.get("current_full_scale_ma", 1500))
        cur = np.rint(fl / self.profile.force_max_n * full_ma).astype(int)
        pos = np.rint(sp).clip(0, POSITION_MAX).astype(int)
        self._exchange({m: position_frame(int(p), speed, int(c)) for m, p, c in zip(self.ids, pos, cur, strict=True)})

    def read(self) -> DriverState:
        if any(m not in self.replies for m in self.ids):
            self._exchange({m: command_frame(CMD_READ_INFO) for m in self.ids})
        rs = [self.replies[m] for m in self.ids]
        force = np.array([r.force for r in rs], float) / FIELD_MAX * self.profile.force_max_n
        status = tuple(r.status for r in rs)
        self.replies = {}  # the next read asks again unless a send refreshed them
        return DriverState(self.now_ns(), np.array([r.position for r in rs], float), force,
                           status, tuple(int(s & 0xF0) for s in status))
