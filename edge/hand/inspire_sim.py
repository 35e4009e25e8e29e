"""A simulated Inspire RH56 that answers register reads and writes, behind a pyserial-like port.

    glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire
    python -c "from edge.hand.inspire_sim import SimInspirePort as P; p = P(); p.write(bytes.fromhex('eb9001041 10a060c32'.replace(' ',''))); print(p.read(64).hex(' '))"

`SimInspireHand` keeps the register file (bytes, little-endian, the map of
edge/hand/inspire.py) and parses request frames byte by byte, resynchronising
on garbage. Fingers move toward ANGLE_SET by at most `step_per_request`
per answered request; `contact` (per slot, an angle or None) puts an object
there: closing past it is stopped and the finger's FORCE_ACT rises with
`stiffness` up to its FORCE_SET threshold, as on the real hand (status 3,
"force reached"). `faults` is a list of what the next answers do instead of
being right: "silent", "garbage", "bad_checksum" (tests of retries).
`SimInspirePort` is the pyserial face: write() feeds the hand, read(n) returns
what it answered (at once; an empty read stands for a timeout).
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import struct
import threading

import numpy as np

from edge.hand import inspire as ins

REGISTER_BYTES = 2048


class SimInspireHand:
    def __init__(self, hand_id: int = 1, step_per_request: int = 1000, stiffness: float = 20.0):
        self.hand_id = hand_id
        self.regs = bytearray(REGISTER_BYTES)
        self.step_per_request = step_per_request
        self.stiffness = stiffness  # FORCE_ACT units per angle unit past contact
        self.contact: list[int | None] = [None] * ins.N_SLOTS
        self.faults: list[str] = []
        self.requests: list[bytes] = []  # every complete request received
        self.bad_frames = 0
        self._buf = bytearray()
        self._set("ANGLE_SET", [1000] * 6)
        self._set("ANGLE_ACT", [1000] * 6)
        self._set("FORCE_SET", [1000] * 6)
        self._set("SPEED_SET", [1000] * 6)
        struct.pack_into("<H", self.regs, ins.REGISTERS["HAND_ID"], hand_id)

    # ---- registers -------------------------------------------------------------------
    def _set(self, name: str, values: list[int]) -> None:
        self.regs[ins.REGISTERS[name]:ins.REGISTERS[name] + 2 * len(values)] = ins.pack_i16(values)

    def get(self, name: str, n: int = ins.N_SLOTS, signed: bool = False) -> np.ndarray:
        a = ins.REGISTERS[name]
        return ins.unpack_i16(bytes(self.regs[a:a + 2 * n]), signed=signed)

    def set_error(self, slot: int, bits: int) -> None:
        self.regs[ins.REGISTERS["ERROR"] + slot] = bits

    def _physics(self) -> None:
        target, act = self.get("ANGLE_SET"), self.get("ANGLE_ACT")
        limit = self.get("FORCE_SET")
        new, force, status = act.copy(), np.zeros(ins.N_SLOTS, np.int64), np.zeros(ins.N_SLOTS, np.int64)
        for i in range(ins.N_SLOTS):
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
        if not self.faults:
            return reply
        fault = self.faults.pop(0)
        table = {
            "silent": b"",
            "garbage": bytes((reply[i] * 37 + 11) & 0xFF for i in range(len(reply))),
            "bad_checksum": reply[:-1] + bytes(((reply[-1] + 1) & 0xFF,)),
        }
        return table[fault]


class SimInspirePort:
    """The pyserial face of a SimInspireHand (read/write/reset_input_buffer/close/in_waiting)."""

    def __init__(self, hand: SimInspireHand | None = None, timeout: float = 0.05):
        self.hand = hand or SimInspireHand()
        self.timeout = timeout
        self.is_open = True
        self._out = bytearray()
        self._lock = threading.Lock()
        self.written = bytearray()  # every byte the host wrote

    def write(self, data: bytes) -> int:
        with self._lock:
            if not self.is_open:
                raise OSError("port is closed")
            self.written += data
            self._out += self.hand.feed(bytes(data))
            return len(data)

    def read(self, n: int = 1) -> bytes:
        with self._lock:
            chunk = bytes(self._out[:n])
            del self._out[:n]
            return chunk

    @property
    def in_waiting(self) -> int:
        return len(self._out)

    def reset_input_buffer(self) -> None:
        with self._lock:
            self._out.clear()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False

    def __repr__(self) -> str:
        return f"SimInspirePort(hand_id={self.hand.hand_id})"
