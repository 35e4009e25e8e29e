"""A simulated Ruiyan RY-H1 motor set on python-can's `virtual` interface.

    python -c "from edge.hand.ruiyan_sim import demo; demo()"

`SimRuiyanHand(motor_ids, channel)` opens its own bus on `channel` and, from a
thread, answers every 0xAA / 0xA0 / 0xA5 frame addressed to one of its motors
(or broadcast, id 0) with a reply on 0x100 + id, exactly as the real motors
would. Positions move toward the commanded one by at most `step` per frame;
`contact` (motor id -> position) stops a finger at an object and raises its
force field with `stiffness`, up to the commanded current limit. `silent`
(a set of motor ids) makes motors stop answering (tests of retries).
Buses on one virtual channel see each other's frames within one process.
"""

from __future__ import annotations

import struct
import threading

import numpy as np

from edge.hand import ruiyan as ry


class SimRuiyanHand:
    def __init__(self, motor_ids: list[int], channel: str = "glh-ruiyan", step: int = 4095,
                 stiffness: float = 4.0, contact: dict[int, int] | None = None):
        self.ids = list(motor_ids)
        self.channel = channel
        self.step, self.stiffness = step, stiffness
        self.contact = dict(contact or {})
        self.position = {m: 0 for m in self.ids}
        self.force = {m: 0 for m in self.ids}
        self.status = {m: 0 for m in self.ids}
        self.silent: set[int] = set()
        self.frames: list[tuple[int, bytes]] = []  # every frame received: (id, payload)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.bus = None

    def start(self) -> SimRuiyanHand:
        import can

        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self._thread = threading.Thread(target=self._serve, name="sim-ruiyan", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.bus is not None:
            self.bus.shutdown()

    def __enter__(self) -> SimRuiyanHand:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _serve(self) -> None:
        import can

        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None or msg.arbitration_id >= ry.REPLY_BASE or len(msg.data) != 8:
                continue
            data = bytes(msg.data)
            self.frames.append((msg.arbitration_id, data))
            targets = self.ids if msg.arbitration_id == 0 else [msg.arbitration_id]
            for m in targets:
                if m not in self.position or m in self.silent:
                    continue
                self._apply(m, data)
                rid, payload = ry.encode_reply(ry.Reply(m, data[0], self.status[m], self.position[m], 0,
                                                        0, self.force[m]))
                self.bus.send(can.Message(arbitration_id=rid, data=payload, is_extended_id=False))

    def _apply(self, m: int, data: bytes) -> None:
        if data[0] == ry.CMD_CLEAR_ERRORS:
            self.status[m] = 0
        if data[0] != ry.CMD_POSITION:
            return
        _, goal, _speed, current, _ = struct.unpack("<BHHHB", data)
        pos = self.position[m] + int(np.clip(goal - self.position[m], -self.step, self.step))
        c = self.contact.get(m)
        limit = int(current / 1500 * ry.FIELD_MAX)
        if c is not None and pos > c:  # closing raises the position: pressing into the object
            self.force[m] = min(int(self.stiffness * (pos - c)), limit, ry.FIELD_MAX)
            pos = min(pos, c + int(self.force[m] / self.stiffness))
        else:
            self.force[m] = 0
        self.position[m] = pos


def demo() -> None:
    import can

    with SimRuiyanHand([1, 2], channel="demo") as sim, can.Bus(interface="virtual", channel="demo") as bus:
        bus.send(can.Message(arbitration_id=1, data=ry.position_frame(2048, 1000, 1000), is_extended_id=False))
        msg = bus.recv(1.0)
        print(hex(msg.arbitration_id), bytes(msg.data).hex(" "), ry.decode_reply(msg.arbitration_id, msg.data))
        del sim
