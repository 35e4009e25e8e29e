"""Inspire RH56 (DFX/BFX) over RS485: framing, register map, and the `inspire` driver.

    glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire
    glh hand --rig lab1 --profile inspire-left --driver inspire --port /dev/ttyUSB0

Frames (verified): request `EB 90 | id | len |
cmd | addr_lo addr_hi | data… | cs`, response header `90 EB`; len counts cmd
to the end of data; cs = sum of every byte after the 2-byte header, & 0xFF;
16-bit values little-endian. Read 0x11 asks for `nbytes` from `addr`; write
0x12 is acknowledged with status 01. 115200 8N1, hand id 1 by default.
Angles 0-1000 (1000 = open); FORCE_SET 0-1000 is scaled to the profile's
force_max_n (inferred). Error bits and status codes (inferred from the
vendor manual, confirm on hardware) are decoded by `describe_error`.
"""

from __future__ import annotations

import logging
import struct
from typing import Any

import numpy as np

from edge.hand.driver import DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from edge.hand.serial_port import open_serial
from protocol.errors import DriverError

log = logging.getLogger("glh.hand.inspire")

REQUEST_HEADER = b"\xeb\x90"
RESPONSE_HEADER = b"\x90\xeb"
CMD_READ, CMD_WRITE = 0x11, 0x12
N_SLOTS = 6  # 0 pinky, 1 ring, 2 middle, 3 index, 4 thumb bend, 5 thumb rotation
UNCHANGED = 0xFFFF
FULL_SCALE = 1000

#: register name -> byte address ("6 × i16" blocks are 12 bytes)
REGISTERS: dict[str, int] = {
    "HAND_ID": 1000, "CLEAR_ERROR": 1004, "SAVE": 1005, "POS_SET": 1474, "ANGLE_SET": 1486, "FORCE_SET": 1498,
    "SPEED_SET": 1522, "POS_ACT": 1534, "ANGLE_ACT": 1546, "FORCE_ACT": 1582, "CURRENT": 1594, "ERROR": 1606,
    "STATUS": 1612, "TEMP": 1618,
}
#: error bit -> meaning (inferred)
ERROR_BITS: dict[int, str] = {0: "locked rotor", 1: "over-temperature", 2: "over-current", 3: "motor fault",
                              4: "communication fault"}
#: status code -> meaning (inferred)
STATUS_CODES: dict[int, str] = {0: "releasing", 1: "grasping", 2: "position reached", 3: "force reached",
                                5: "current protection", 6: "locked rotor stop", 7: "fault stop"}


def checksum(body: bytes) -> int:
    """Sum of the bytes after the 2-byte header, & 0xFF."""
    return sum(body) & 0xFF


def frame(hand_id: int, cmd: int, addr: int, data: bytes) -> bytes:
    """One request frame: EB 90 id len cmd addr_lo addr_hi data cs."""
    body = bytes((hand_id, 3 + len(data), cmd)) + struct.pack("<H", addr) + data
    return REQUEST_HEADER + body + bytes((checksum(body),))


def read_request(hand_id: int, addr: int, nbytes: int) -> bytes:
    return frame(hand_id, CMD_READ, addr, bytes((nbytes,)))


def write_request(hand_id: int, addr: int, data: bytes) -> bytes:
    return frame(hand_id, CMD_WRITE, addr, data)


def pack_i16(values: np.ndarray | list[int]) -> bytes:
    """(n,) integers -> n little-endian 16-bit values (0xFFFF passes as 'unchanged')."""
    return b"".join(struct.pack("<H", int(v) & 0xFFFF) for v in values)


def unpack_i16(data: bytes, signed: bool = True) -> np.ndarray:
    return np.frombuffer(data, dtype="<i2" if signed else "<u2").astype(np.int64)


def response_frame(hand_id: int, cmd: int, addr: int, data: bytes) -> bytes:
    """A response (what the hand sends): 90 EB id len cmd addr data cs (used by the simulated hand)."""
    body = bytes((hand_id, 3 + len(data), cmd)) + struct.pack("<H", addr) + data
    return RESPONSE_HEADER + body + bytes((checksum(body),))


def parse_response(raw: bytes, hand_id: int, cmd: int, addr: int) -> bytes:
    """Validate a complete response and return its data bytes; DriverError says what is wrong."""
    if len(raw) < 8:
        raise DriverError(f"inspire: short response ({len(raw)} bytes: {raw.hex(' ')})")
    if raw[:2] != RESPONSE_HEADER:
        raise DriverError(f"inspire: bad header {raw[:2].hex(' ')} (want 90 eb)")
    body, cs = raw[2:-1], raw[-1]
    if checksum(body) != cs:
        raise DriverError(f"inspire: checksum {cs:02x}, computed {checksum(body):02x} in {raw.hex(' ')}")
    rid, length, rcmd = body[0], body[1], body[2]
    (raddr,) = struct.unpack("<H", body[3:5])
    if len(body) != 2 + length:
        raise DriverError(f"inspire: length field {length} but {len(body) - 2} bytes follow")
    if (rid, rcmd, raddr) != (hand_id, cmd, addr):
        raise DriverError(f"inspire: response for id {rid} cmd {rcmd:#x} addr {raddr}, "
                          f"expected id {hand_id} cmd {cmd:#x} addr {addr}")
    return bytes(body[5:])


def describe_error(bits: int) -> str:
    return ", ".join(m for b, m in ERROR_BITS.items() if bits >> b & 1) or "ok"


class InspireDriver(HandDriver):
    """RS485 register access with retries; set-points and read-back in profile order."""

    name = "inspire"

    def __init__(self, profile: HandProfile, config: DriverConfig | None = None):
        super().__init__(profile, config)
        self.port: Any = None
        slots = [a.driver_index for a in profile.actuators]
        if any(not 0 <= s < N_SLOTS for s in slots):
            raise DriverError(f"inspire: profile {profile.name} has driver_index outside 0..{N_SLOTS - 1}")
        self.slots = np.array(slots)  # (C,) register slot of each actuator
        self.last_force_raw: np.ndarray | None = None
        self.retried = 0  # requests that needed a retry

    # ---- transport -------------------------------------------------------------------
    def _transact(self, request: bytes, cmd: int, addr: int) -> bytes:
        cfg = self.config
        last: Exception | None = None
        for attempt in range(cfg.retries + 1):
            try:
                self.port.reset_input_buffer()
                self.port.write(request)
                head = self.port.read(4)
                if len(head) < 4:
                    raise DriverError(f"inspire: no answer within {cfg.timeout_s * 1e3:.0f} ms")
                if head[:2] != RESPONSE_HEADER:
                    raise DriverError(f"inspire: garbage {head.hex(' ')} instead of a response header")
                rest = self.port.read(head[3] + 1)
                data = parse_response(head + rest, cfg.hand_id, cmd, addr)
                if attempt:
                    self.retried += 1
                return data
            except DriverError as e:
                last = e
                log.debug("inspire: attempt %d/%d failed: %s", attempt + 1, cfg.retries + 1, e)
            except OSError as e:  # serial.SerialException is an OSError
                last = DriverError(f"inspire: port {cfg.port}: {e}")
        raise DriverError(f"inspire: {cfg.port}: no valid answer after {cfg.retries + 1} attempts; last: {last}")

    def read_register(self, name: str, nbytes: int) -> bytes:
        addr = REGISTERS[name]
        data = self._transact(read_request(self.config.hand_id, addr, nbytes), CMD_READ, addr)
        if len(data) != nbytes:
            raise DriverError(f"inspire: {name}: asked {nbytes} bytes, got {len(data)}")
        return data

    def write_register(self, name: str, data: bytes) -> None:
        addr = REGISTERS[name]
        ack = self._transact(write_request(self.config.hand_id, addr, data), CMD_WRITE, addr)
        if ack != b"\x01":
            raise DriverError(f"inspire: write {name} refused (status {ack.hex(' ')})")

    def _slots_of(self, values: np.ndarray, fill: int) -> list[int]:
        out = [fill] * N_SLOTS
        for s, v in zip(self.slots, values, strict=True):
            out[s] = int(v)
        return out

    # ---- HandDriver ------------------------------------------------------------------
    def open(self) -> None:
        if not self.config.port:
            raise DriverError("inspire: no --port given (a serial device, e.g. /dev/ttyUSB0, or sim://inspire)")
        self.port = open_serial(self.config.port, self.config.baudrate, self.config.timeout_s)
        self.write_register("CLEAR_ERROR", b"\x01")
        speed = int(self.config.options.get("speed", FULL_SCALE))
        self.write_register("SPEED_SET", pack_i16(self._slots_of(np.full(len(self.slots), speed), UNCHANGED)))

    def close(self) -> None:
        if self.port is not None:
            self.port.close()
            self.port = None

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        sp, fl = self.checked(setpoint, force_limit_n)
        raw_force = np.rint(fl / self.profile.force_max_n * FULL_SCALE).clip(0, FULL_SCALE)
        if self.last_force_raw is None or not np.array_equal(raw_force, self.last_force_raw):
            self.write_register("FORCE_SET", pack_i16(self._slots_of(raw_force, UNCHANGED)))
            self.last_force_raw = raw_force
        self.write_register("ANGLE_SET", pack_i16(self._slots_of(np.rint(sp), UNCHANGED)))

    def read(self) -> DriverState:
        angle = unpack_i16(self.read_register("ANGLE_ACT", 2 * N_SLOTS))  # (6,) slot order
        force = unpack_i16(self.read_register("FORCE_ACT", 2 * N_SLOTS))  # (6,) signed raw
        err_status = self.read_register("ERROR", 2 * N_SLOTS)  # ERROR (6 × u8) then STATUS (6 × u8)
        errors, status = err_status[:N_SLOTS], err_status[N_SLOTS:]
        s = self.slots
        force_n = force[s] / FULL_SCALE * self.profile.force_max_n
        state = DriverState(self.now_ns(), angle[s].astype(np.float64), force_n.astype(np.float64),
                            tuple(int(status[i]) for i in s), tuple(int(errors[i]) for i in s))
        for a, e in zip(self.profile.actuators, state.error, strict=True):
            if e:
                log.warning("inspire: %s: %s", a.name, describe_error(e))
        return state
