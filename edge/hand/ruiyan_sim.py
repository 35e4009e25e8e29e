"""A simulated Ruiyan RY-H1 motor set on python-can's `virtual` interface, with fault injection.

    python -c "from edge.hand.ruiyan_sim import demo; demo()"
    glh hand --rig demo --profile ry-h1-left --driver ruiyan --can-interface virtual --simulated

`SimRuiyanHand(motor_ids, channel)` opens its own bus on `channel` and, from a
thread, answers every 0xAA / 0xA0 / 0xA5 frame addressed to one of its motors
(or broadcast, id 0) with a reply on 0x100 + id, exactly as the real motors
would. Positions move toward the commanded one by at most `step` per frame;
`contact` (motor id -> position) stops a finger at an object and raises its
force field with `stiffness`, up to the commanded current limit.
Faults (set directly, or scheduled with `--sim-fault`, edge/hand/sim_device.py):
`delay_s` (every reply that late, in order), `silent` (motor ids that stop
answering: a mute motor), `status_error` (motor id -> status bits OR'd into
its replies while set; 0xA5 does not clear a live condition), `garbage`
(motor ids whose replies are corrupted: wrong command byte, short frames),
`unplug()` (the whole set goes silent and leaves the bus).
Buses on one virtual channel see each other's frames within one process.
"""

from __future__ import annotations

import heapq
import logging
import struct
import threading
import time
from typing import Any

import numpy as np

from edge.hand import ruiyan as ry

log = logging.getLogger("glh.hand.sim")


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
        self.status_error: dict[int, int] = {}
        self.garbage: set[int] = set()
        self.delay_s = 0.0
        self.unplugged = False
        self.frames: list[tuple[float, int, bytes]] = []  # every frame received: (monotonic time, id, payload)
        self.sent: list[tuple[float, int, bytes]] = []  # every reply put on the bus
        self._due: list[tuple[float, int, int, bytes]] = []  # (due, order, id, payload)
        self._n = 0
        self._last_due = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._schedule: Any = None
        self.bus: Any = None

    def start(self) -> SimRuiyanHand:
        import can

        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self._thread = threading.Thread(target=self._serve, name="sim-ruiyan", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._schedule is not None:
            self._schedule.stop()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        last = {}
        for t, mid, data in reversed(self.frames):
            if data[0] == ry.CMD_POSITION and mid not in last:
                last[mid] = (t, struct.unpack("<BHHHB", data)[1])
        if last:
            now = time.monotonic()
            log.info("simulated ruiyan: stopped; last 0xAA position per motor %s, the newest written %.3f s before "
                     "the bus closed; %d frames", " ".join(f"{m}:{p}" for m, (_, p) in sorted(last.items())),
                     now - max(t for t, _ in last.values()), len(self.frames))

    def unplug(self) -> None:
        self.unplugged = True

    def __enter__(self) -> SimRuiyanHand:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- fault injection -------------------------------------------------------------
    def start_faults(self, specs, profile) -> None:
        from edge.hand.sim_device import FaultSchedule, resolve_actuator

        self._schedule = FaultSchedule(tuple(specs), lambda a: resolve_actuator(profile, a))
        self._schedule.start(self)

    def inject(self, fault: Any, motor: Any) -> None:
        k = fault.kind
        if k == "delay":
            self.delay_s = float(fault.value)
        elif k == "mute":
            self.silent.add(motor)
        elif k == "status":
            self.status_error[motor] = int(fault.value)
        elif k == "garbage":
            self.garbage |= set(self.ids) if motor is None else {motor}
        elif k == "unplug":
            self.unplug()
        elif k == "clear":
            self.silent.clear()
            self.status_error.clear()
            self.garbage.clear()
            self.delay_s = 0.0

    # ---- the device ------------------------------------------------------------------
    def _serve(self) -> None:
        import can

        while not self._stop.is_set():
            now = time.monotonic()
            wait = 0.02 if not self._due else max(0.0, min(0.02, self._due[0][0] - now))
            msg = self.bus.recv(wait)
            if msg is not None and msg.arbitration_id < ry.REPLY_BASE and len(msg.data) == 8 \
                    and not self.unplugged:
                data = bytes(msg.data)
                t = time.monotonic()
                self.frames.append((t, msg.arbitration_id, data))
                targets = self.ids if msg.arbitration_id == 0 else [msg.arbitration_id]
                for m in targets:
                    if m not in self.position or m in self.silent:
                        continue
                    self._apply(m, data)
                    rid, payload = ry.encode_reply(ry.Reply(m, data[0], self.status[m] | self.status_error.get(m, 0),
                                                            self.position[m], 0, 0, self.force[m]))
                    if m in self.garbage:
                        payload = bytes((payload[0] ^ 0x5A,)) + payload[1:5]  # wrong command byte, 5 bytes
                    self._n += 1
                    due = self._last_due = max(t + self.delay_s, self._last_due)  # in order, as a slow device
                    heapq.heappush(self._due, (due, self._n, rid, payload))
            now = time.monotonic()
            while self._due and self._due[0][0] <= now:
                _, _, rid, payload = heapq.heappop(self._due)
                if self.unplugged:
                    continue
                self.sent.append((now, rid, payload))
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
        if msg is None:
            raise SystemExit("no reply from the simulated hand within 1 s")
        data = bytes(msg.data)
        print(hex(msg.arbitration_id), data.hex(" "), ry.decode_reply(msg.arbitration_id, data))
        del sim
