"""A simulated Inspire RH56 that answers register reads and writes, served on a pseudo-terminal.

    glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire --simulated
    python -c "from edge.hand.inspire_sim import SimInspireHand as H; print(H().feed(bytes.fromhex('eb9001041 10a060c32'.replace(' ',''))).hex(' '))"

`SimInspireHand` keeps the register file (bytes, little-endian, the map of
edge/hand/inspire.py) and parses request frames byte by byte, resynchronising
on garbage. Fingers move toward ANGLE_SET by at most `step_per_request`
per answered request; `contact` (per slot, an angle or None) puts an object
there: closing past it is stopped and the finger's FORCE_ACT rises with
`stiffness` up to its FORCE_SET threshold, as on the real hand (status 3,
"force reached"). `faults` is a list of what the next answers do instead of
being right: "silent", "garbage", "bad_checksum" (tests of retries).
Injected faults (edge/hand/sim_device.py, `--sim-fault`): `delay` (every
answer late), `mute` (the finger freezes and its ERROR byte shows bit 4,
"communication fault": our reading of what the hand reports, inferred),
`status` (the ERROR byte of that finger holds VALUE while the fault lasts),
`garbage` (every answer corrupted), `unplug` (the pty closes), `clear`.
`serial_port.open_serial("sim://inspire")` serves it on a pty (`.pty`).
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import logging
import struct
import time
from typing import Any

import numpy as np

from edge.hand import inspire as ins

log = logging.getLogger("glh.hand.sim")

REGISTER_BYTES = 2048


class SimInspireHand:
    def __init__(self, hand_id: int = 1, step_per_request: int = 1000, stiffness: float = 20.0):
        self.hand_id = hand_id
        self.regs = bytearray(REGISTER_BYTES)
        self.step_per_request = step_per_request
        self.stiffness = stiffness  # FORCE_ACT units per angle unit past contact
        self.contact: list[int | None] = [None] * ins.N_SLOTS
        self.faults: list[str] = []
        self.mute: set[int] = set()  # frozen slots (flagged in ERROR bit 4)
        self.error_hold: dict[int, int] = {}  # slot -> ERROR bits held while the injected fault lasts
        self.garbage_all = False
        self.pty: Any = None  # the PtyDevice serving this hand (serial_port.open_serial)
        self._schedule: Any = None
        self.requests: list[bytes] = []  # every complete request received
        self.last_write: tuple[float, list[int]] | None = None  # (wall time, ANGLE_SET values) of the last write
        self.bad_frames = 0
        self._buf = bytearray()
        self._set("ANGLE_SET", [1000] * 6)
        self._set("ANGLE_ACT", [1000] * 6)
        self._set("FORCE_SET", [1000] * 6)
        self._set("SPEED_SET", [1000] * 6)
        struct.pack_into("<H", self.regs, ins.REGISTERS["HAND_ID"], hand_id)
        a = ins.REGISTERS["TEMP"]
        self.regs[a:a + ins.N_SLOTS] = bytes([31] * ins.N_SLOTS)  # deg C, a hand at rest

    # ---- registers -------------------------------------------------------------------
    def _set(self, name: str, values: list[int]) -> None:
        self.regs[ins.REGISTERS[name]:ins.REGISTERS[name] + 2 * len(values)] = ins.pack_i16(values)

    def get(self, name: str, n: int = ins.N_SLOTS, signed: bool = False) -> np.ndarray:
        a = ins.REGISTERS[name]
        return ins.unpack_i16(bytes(self.regs[a:a + 2 * n]), signed=signed)

    def set_error(self, slot: int, bits: int) -> None:
        self.regs[ins.REGISTERS["ERROR"] + slot] = bits

    # ---- fault injection -------------------------------------------------------------
    def start_faults(self, specs, profile) -> None:
        from edge.hand.sim_device import FaultSchedule, resolve_actuator

        self._schedule = FaultSchedule(tuple(specs), lambda a: resolve_actuator(profile, a))
        self._schedule.start(self)

    def inject(self, fault: Any, slot: Any) -> None:
        k = fault.kind
        if k == "delay":
            self.pty.delay_s = float(fault.value)
        elif k == "mute":
            self.mute.add(slot)
        elif k == "status":
            self.error_hold[slot] = int(fault.value)
        elif k == "garbage":
            self.garbage_all = True
        elif k == "unplug":
            self.pty.unplug()
        elif k == "clear":
            self.mute.clear()
            self.error_hold.clear()
            self.garbage_all = False
            if self.pty is not None:
                self.pty.delay_s = 0.0

    def stop(self) -> None:
        if self._schedule is not None:
            self._schedule.stop()
        if self.pty is not None:
            self.pty.stop()
        if self.last_write is not None:
            t, v = self.last_write
            log.info("simulated inspire: stopped; last ANGLE_SET %s (slot order, 1000 = open), written %.3f s "
                     "before the port closed; %d requests", " ".join(map(str, v)), time.time() - t, len(self.requests))

    def _physics(self) -> None:
        target, act = self.get("ANGLE_SET"), self.get("ANGLE_ACT")
        limit = self.get("FORCE_SET")
        new, force, status = act.copy(), np.zeros(ins.N_SLOTS, np.int64), np.zeros(ins.N_SLOTS, np.int64)
        for i in range(ins.N_SLOTS):
            if i in self.mute:  # a silent finger: it does not move, the hand flags it
                new[i] = act[i]
                continue
            goal = act[i] if target[i] == ins.UNCHANGED else target[i]
            step = int(np.clip(goal - act[i], -self.step_per_request, self.step_per_request))
            pos = act[i] + step
            c = self.contact[i]
            if c is not None and pos < c:  # closing lowers the angle: pressing into the object
                force[i] = min(int(self.stiffness * (c - pos)), int(limit[i]))
                pos = max(pos, c - int(force[i] / self.stiffness))  # the force threshold stops the finger
                status[i] = 3 if force[i] >= limit[i] else 1
            else:
                status[i] = 2 if pos == goal else (0 if step > 0 else 1)
            new[i] = pos
        self._set("ANGLE_ACT", [int(v) for v in new])
        self._set("FORCE_ACT", [int(v) for v in force])
        a = ins.REGISTERS["STATUS"]
        self.regs[a:a + ins.N_SLOTS] = bytes(int(s) for s in status)
        e = ins.REGISTERS["ERROR"]
        for i in self.mute:
            self.regs[e + i] |= 0x10
        for i, bits in self.error_hold.items():
            self.regs[e + i] |= bits & 0xFF

    # ---- framing ---------------------------------------------------------------------
    def feed(self, data: bytes) -> bytes:
        """Bytes from the host -> bytes the hand answers (possibly none)."""
        self._buf += data
        out = bytearray()
        while True:
            start = self._buf.find(ins.REQUEST_HEADER)
            if start < 0:
                self.bad_frames += bool(self._buf.strip(b"\xeb"))
                del self._buf[:max(0, len(self._buf) - 1)]
                return bytes(out)
            if start:
                self.bad_frames += 1
                del self._buf[:start]
            if len(self._buf) < 4 or len(self._buf) < 4 + self._buf[3] + 1:
                return bytes(out)
            n = 4 + self._buf[3] + 1
            req = bytes(self._buf[:n])
            del self._buf[:n]
            if ins.checksum(req[2:-1]) != req[-1] or req[2] != self.hand_id:
                self.bad_frames += 1
                continue
            self.requests.append(req)
            out += self._answer(req)

    def _answer(self, req: bytes) -> bytes:
        cmd = req[4]
        (addr,) = struct.unpack("<H", req[5:7])
        data = req[7:-1]
        if cmd == ins.CMD_WRITE:
            if addr == ins.REGISTERS["ANGLE_SET"]:
                self.last_write = (time.time(), list(ins.unpack_i16(data, signed=False)))
            if addr == ins.REGISTERS["CLEAR_ERROR"]:
                a = ins.REGISTERS["ERROR"]
                self.regs[a:a + ins.N_SLOTS] = bytes(ins.N_SLOTS)
            elif addr + len(data) <= REGISTER_BYTES:
                for k in range(0, len(data) - 1, 2):  # 0xFFFF leaves a set-point unchanged
                    if data[k:k + 2] != b"\xff\xff" or addr not in (ins.REGISTERS["ANGLE_SET"],
                                                                   ins.REGISTERS["FORCE_SET"],
                                                                   ins.REGISTERS["SPEED_SET"]):
                        self.regs[addr + k:addr + k + 2] = data[k:k + 2]
            self._physics()
            reply = ins.response_frame(self.hand_id, cmd, addr, b"\x01")
        elif cmd == ins.CMD_READ and len(data) == 1:
            self._physics()
            reply = ins.response_frame(self.hand_id, cmd, addr, bytes(self.regs[addr:addr + data[0]]))
        else:
            return b""
        return self._fault(reply)

    def _fault(self, reply: bytes) -> bytes:
        if not self.faults and not self.garbage_all:
            return reply
        fault = self.faults.pop(0) if self.faults else "garbage"
        table = {
            "silent": b"",
            "garbage": bytes((reply[i] * 37 + 11) & 0xFF for i in range(len(reply))),
            "bad_checksum": reply[:-1] + bytes(((reply[-1] + 1) & 0xFF,)),
        }
        return table[fault]
