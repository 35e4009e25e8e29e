"""Inspire RH56 (DFX/BFX) over RS485: framing, register map, and the `inspire` driver.

    glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire --simulated
    glh hand --rig lab1 --profile inspire-left --driver inspire --port /dev/ttyUSB0

Frames (verified): request `EB 90 | id | len |
cmd | addr_lo addr_hi | data… | cs`, response header `90 EB`; len counts cmd
to the end of data; cs = sum of every byte after the 2-byte header, & 0xFF;
16-bit values little-endian. Read 0x11 asks for `nbytes` from `addr`; write
0x12 is acknowledged with status 01. 115200 8N1, hand id 1 by default.
Angles 0-1000 (1000 = open); FORCE_SET 0-1000 is scaled to the profile's
force_max_n (inferred). Error bits and status codes (inferred from the
vendor manual, confirm on hardware) are decoded by `describe_error`.

Request/response matching: a response counts only when its hand id, command
and register address are the request's and it arrives within `timeout_s` of
it; anything else (a late answer to an earlier request, garbage, a bad
checksum) is discarded and counted in `counters`. After a silent window the
driver waits another `timeout_s` (discarding what comes) before it retries,
so an answer up to two windows late never passes for the retry's (one later
still, e.g. three windows late, can land in the retry's window and cannot be
told apart: the protocol has no sequence number; data read on a retry is
flagged stale); retries stop at
`retries` or when the exchange budget (two control periods in `glh hand`) is
spent -> DriverError. Faults: a non-zero ERROR byte or a STATUS code of 5, 6
or 7 (current protection, locked-rotor stop, fault stop; inferred) is the
actuator's fault.
"""

from __future__ import annotations

import logging
import select
import struct
import time
from typing import Any

import numpy as np

from edge.hand.driver import DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from edge.hand.serial_port import PORT_ERRORS, is_simulated, open_serial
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


#: STATUS codes that are faults (inferred from the vendor manual)
FAULT_STATUS: frozenset[int] = frozenset({5, 6, 7})


def describe_error(bits: int) -> str:
    known = [m for b, m in ERROR_BITS.items() if bits >> b & 1]
    unknown = bits & ~sum(1 << b for b in ERROR_BITS)
    return ", ".join(known + ([f"undocumented bits {unknown:#x}"] if unknown else [])) or "ok"


def describe_fault(error: int, status: int) -> str:
    """'' when the actuator is fine, else what its ERROR byte and STATUS code say."""
    parts = []
    if error:
        parts.append(f"error {error:#04x} ({describe_error(error)})")
    if status in FAULT_STATUS:
        parts.append(f"status {status} ({STATUS_CODES[status]})")
    return "; ".join(parts)


class InspireDriver(HandDriver):
    """RS485 register access with matched, windowed retries; set-points and read-back in profile order."""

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
        self.last_on_retry = False  # the last exchange was answered on a retry: maybe an earlier attempt's late answer
        self._buf = bytearray()
        self._t_chunk = 0  # time.time_ns() when the last chunk arrived

    @property
    def simulated(self) -> bool:  # only ever when asked for by name
        return is_simulated(self.config.port)

    def describe(self) -> str:
        sim = " (SIMULATED)" if self.simulated else ""
        return f"inspire hand id {self.config.hand_id} on {self.config.port}{sim}"

    # ---- transport -------------------------------------------------------------------
    def _read_some(self, deadline: float) -> bytes:
        """Bytes that arrive before `deadline` (b'' when none); OSError when the port is gone."""
        left = deadline - time.monotonic()
        if left <= 0:
            return b""
        try:
            fd = self.port.fileno()
        except (AttributeError, OSError, ValueError):
            fd = None
        if fd is not None:
            r, _, _ = select.select([fd], [], [], left)
            if not r:
                return b""
        n = self.port.in_waiting
        return self.port.read(n or 1)

    def _frames(self):
        """Complete, checksum-valid response frames in the buffer; garbage before them is dropped and counted."""
        buf = self._buf
        while True:
            i = buf.find(RESPONSE_HEADER)
            if i < 0:
                keep = 1 if buf.endswith(RESPONSE_HEADER[:1]) else 0
                if len(buf) - keep:
                    self.counters["garbage bytes"] += len(buf) - keep
                del buf[:len(buf) - keep]
                return
            if i:
                self.counters["garbage bytes"] += i
                del buf[:i]
            if len(buf) < 4:
                return
            n = 4 + buf[3] + 1
            if len(buf) < n:
                return
            raw = bytes(buf[:n])
            if checksum(raw[2:-1]) != raw[-1]:
                self.counters["bad checksum"] += 1
                del buf[:1]  # resync at the next header
                continue
            del buf[:n]
            yield raw

    def _await(self, cmd: int, addr: int, deadline: float) -> tuple[bytes, int] | None:
        """The matching response's data and arrival time (ns), or None when the window closed without one."""
        while True:
            for raw in self._frames():
                try:
                    data = parse_response(raw, self.config.hand_id, cmd, addr)
                except DriverError:
                    self.counters["unmatched replies"] += 1  # a late answer to another request: discarded
                    continue
                return data, self._t_chunk
            chunk = self._read_some(deadline)
            if not chunk:
                return None
            self._t_chunk = time.time_ns()
            self._buf += chunk

    def _discard_until(self, deadline: float) -> None:
        while chunk := self._read_some(deadline):
            self._buf += chunk
        for _ in self._frames():
            self.counters["late replies"] += 1
        self._buf.clear()

    def _transact(self, request: bytes, cmd: int, addr: int) -> tuple[bytes, int]:
        cfg = self.config
        t0 = time.monotonic()
        for attempt in range(cfg.retries + 1):
            try:
                if self.port.in_waiting:  # whatever came in between requests is late: discard, count
                    self._discard_until(time.monotonic())
                self._buf.clear()
                self.port.write(request)
                t_req = time.monotonic()
                got = self._await(cmd, addr, t_req + cfg.timeout_s)
                if got is not None:
                    self.last_on_retry = attempt > 0
                    if attempt:
                        self.retried += 1
                        self.counters["retried"] += 1
                    return got
                self.counters["timeouts"] += 1
                log.debug("inspire: attempt %d/%d: no matching answer within %.0f ms", attempt + 1,
                          cfg.retries + 1, cfg.timeout_s * 1e3)
                self._discard_until(t_req + 2 * cfg.timeout_s)  # a late answer must not pass for the retry's
                if attempt == cfg.retries or t_req - t0 + 3 * cfg.timeout_s > cfg.exchange_budget_s:
                    break  # no retry fits the budget: the retry's window would end after it
            except PORT_ERRORS as e:  # serial.SerialException is an OSError: the port is gone
                raise DriverError(f"inspire: port {cfg.port}: {e}") from None
        c = self.counters
        raise DriverError(f"inspire: hand id {cfg.hand_id} on {cfg.port}: no valid answer within "
                          f"{cfg.timeout_s * 1e3:.0f} ms, {attempt + 1} attempts in "
                          f"{(time.monotonic() - t0) * 1e3:.0f} ms (late {c['late replies']}, "
                          f"unmatched {c['unmatched replies']}, bad checksum {c['bad checksum']}, "
                          f"garbage bytes {c['garbage bytes']} so far)")

    def read_register(self, name: str, nbytes: int) -> bytes:
        return self._read_register(name, nbytes)[0]

    def _read_register(self, name: str, nbytes: int) -> tuple[bytes, int]:
        addr = REGISTERS[name]
        data, t = self._transact(read_request(self.config.hand_id, addr, nbytes), CMD_READ, addr)
        if len(data) != nbytes:
            raise DriverError(f"inspire: {name}: asked {nbytes} bytes, got {len(data)}")
        return data, t

    def write_register(self, name: str, data: bytes) -> None:
        addr = REGISTERS[name]
        ack, _ = self._transact(write_request(self.config.hand_id, addr, data), CMD_WRITE, addr)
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
        self.port, self.sim = open_serial(self.config.port, self.config.baudrate, self.config.timeout_s)
        if self.sim is not None:
            self.sim.start_faults(self.config.sim_faults, self.profile)
        if self.config.options.get("probe"):  # a probe writes nothing: it reports the errors, it does not clear them
            return
        self.write_register("CLEAR_ERROR", b"\x01")
        speed = int(self.config.options.get("speed", FULL_SCALE))
        self.write_register("SPEED_SET", pack_i16(self._slots_of(np.full(len(self.slots), speed), UNCHANGED)))

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except OSError:
                pass
            self.port = None
        if self.sim is not None:
            self.sim.stop()

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        sp, fl = self.checked(setpoint, force_limit_n)
        raw_force = np.rint(fl / self.profile.force_max_n * FULL_SCALE).clip(0, FULL_SCALE)
        if self.last_force_raw is None or not np.array_equal(raw_force, self.last_force_raw):
            self.write_register("FORCE_SET", pack_i16(self._slots_of(raw_force, UNCHANGED)))
            self.last_force_raw = raw_force
        self.write_register("ANGLE_SET", pack_i16(self._slots_of(np.rint(sp), UNCHANGED)))

    def read(self) -> DriverState:
        raw_angle, t_read = self._read_register("ANGLE_ACT", 2 * N_SLOTS)
        maybe_late = self.last_on_retry
        angle = unpack_i16(raw_angle)  # (6,) slot order
        force = unpack_i16(self.read_register("FORCE_ACT", 2 * N_SLOTS))  # (6,) signed raw
        maybe_late |= self.last_on_retry
        err_status = self.read_register("ERROR", 2 * N_SLOTS)  # ERROR (6 × u8) then STATUS (6 × u8)
        maybe_late |= self.last_on_retry
        errors, status = err_status[:N_SLOTS], err_status[N_SLOTS:]
        s = self.slots
        c = len(s)
        force_n = force[s] / FULL_SCALE * self.profile.force_max_n
        faults = tuple(describe_fault(int(errors[i]), int(status[i])) for i in s)
        return DriverState(t_read, angle[s].astype(np.float64), force_n.astype(np.float64),
                           tuple(int(status[i]) for i in s), tuple(int(errors[i]) for i in s),
                           position_measured=(True,) * c, force_measured=(True,) * c, stale=(maybe_late,) * c,
                           fault=faults)

    def probe(self) -> list[tuple[str, str]]:
        hid = self.read_register("HAND_ID", 1)[0]
        angle = unpack_i16(self.read_register("ANGLE_ACT", 2 * N_SLOTS))
        force = unpack_i16(self.read_register("FORCE_ACT", 2 * N_SLOTS))
        es = self.read_register("ERROR", 2 * N_SLOTS)
        temp = self.read_register("TEMP", N_SLOTS)
        slot_names = ("pinky", "ring", "middle", "index", "thumb_bend", "thumb_rotation")
        return [("device", self.describe()), ("identity", f"Inspire RH56, HAND_ID register = {hid}"),
                ("firmware", "not in the documented register map"),
                ("actuators", f"{N_SLOTS} ({', '.join(slot_names)})"),
                ("angle (1000 = open)", " ".join(str(int(v)) for v in angle)),
                ("force (raw)", " ".join(str(int(v)) for v in force)),
                ("status", " ".join(f"{v}:{STATUS_CODES.get(v, '?')}" for v in es[N_SLOTS:])),
                ("errors", " ".join(f"{v:#04x}" for v in es[:N_SLOTS]) + "  "
                 + "; ".join(f"{slot_names[i]}: {describe_error(v)}" for i, v in enumerate(es[:N_SLOTS]) if v)),
                ("temperature (C)", " ".join(str(v) for v in temp))]
