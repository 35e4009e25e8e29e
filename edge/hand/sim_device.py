"""Serving a simulated hand on a real pseudo-terminal, and the fault schedule of every simulated device.

    python -c "from edge.hand.sim_device import parse_fault; print(parse_fault('status:index=0x10@1.5'))"
    glh hand --rig demo --profile ry-h1-left --driver ruiyan --can-interface virtual --simulated --sim-fault mute:ring@2

`PtyDevice(device)` opens a pty pair and, from a thread, feeds every byte the
host writes on the slave side to `device.feed(data) -> bytes` and writes the
answer back on the master side, `delay_s` later (in order, as a slow device
would). The driver opens the slave path with pyserial like any serial port,
so the real transport code runs. `unplug()` closes the master: the host's next
read or write fails as when a USB adapter is pulled.

Fault specs (`--sim-fault`, `DriverConfig.sim_faults`): `KIND[:ACTUATOR][=VALUE][@SECONDS]`, SECONDS after
the device opened (default 0), ACTUATOR a profile actuator name or index:

    delay=0.08          every reply 80 ms late
    mute:ring           that actuator stops answering (Ruiyan: its motor; Inspire: its finger freezes and the
                        hand flags it; Ti5: it ignores its set-point, which the protocol cannot notice)
    status:index=0x10   the device reports that error/status value for the actuator (until `clear`)
    garbage[:ACTUATOR]  replies are corrupted
    unplug              the device disappears (port closed / bus silent)
    clear               every injected fault ends
"""

from __future__ import annotations

import heapq
import logging
import os
import re
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Protocol
from collections.abc import Callable

from protocol.errors import ConfigError

log = logging.getLogger("glh.hand.sim")

FAULT_KINDS = ("delay", "mute", "status", "garbage", "unplug", "clear")
_SPEC = re.compile(r"^(?P<kind>[a-z]+)(?::(?P<act>[A-Za-z0-9_]+))?(?:=(?P<val>[0-9.xXa-fA-F]+))?"
                   r"(?:@(?P<at>[0-9.]+))?$")


@dataclass(frozen=True)
class SimFault:
    kind: str
    actuator: str | None = None  # profile actuator name or index (as text)
    value: float | None = None
    at_s: float = 0.0


def parse_fault(spec: str) -> SimFault:
    """'status:index=0x10@1.5' -> SimFault; ConfigError names the bad part."""
    m = _SPEC.match(spec.strip())
    if not m or m["kind"] not in FAULT_KINDS:
        raise ConfigError(f"--sim-fault {spec!r}: expected KIND[:ACTUATOR][=VALUE][@SECONDS] with KIND one of "
                          f"{', '.join(FAULT_KINDS)} (e.g. status:index=0x10@1.5, delay=0.08, mute:ring@2)")
    val = m["val"]
    try:
        value = None if val is None else float(int(val, 16) if val.lower().startswith("0x") else float(val))
    except ValueError:
        raise ConfigError(f"--sim-fault {spec!r}: value {val!r} is not a number") from None
    if m["kind"] in ("status", "delay") and value is None:
        raise ConfigError(f"--sim-fault {spec!r}: {m['kind']} needs =VALUE")
    if m["kind"] in ("mute", "status") and m["act"] is None:
        raise ConfigError(f"--sim-fault {spec!r}: {m['kind']} needs :ACTUATOR (a profile actuator name)")
    return SimFault(m["kind"], m["act"], value, float(m["at"] or 0.0))


def resolve_actuator(profile, actuator: str) -> int:
    """A profile actuator name or index -> its driver_index (motor id, register slot); ConfigError lists names."""
    names = profile.actuator_names
    if actuator.isdigit() and int(actuator) < len(names):
        return profile.actuators[int(actuator)].driver_index
    if actuator not in names:
        raise ConfigError(f"--sim-fault: no actuator {actuator!r} in profile {profile.name} "
                          f"(known: {', '.join(names)})")
    return profile.actuators[names.index(actuator)].driver_index


class FaultTarget(Protocol):
    def inject(self, fault: SimFault, unit: int | None) -> None: ...


class FaultSchedule:
    """Applies parsed faults to a simulated device at their times (a daemon timer thread)."""

    def __init__(self, specs: tuple[str, ...] | list[str], resolve: Callable[[str], int]):
        self.faults = sorted((parse_fault(s) for s in specs), key=lambda f: f.at_s)
        self.resolve = resolve  # actuator name/index -> the device's unit (motor id, register slot)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        for f in self.faults:  # names are checked now, not when the fault fires
            if f.actuator is not None:
                resolve(f.actuator)

    def start(self, target: FaultTarget) -> None:
        if not self.faults:
            return
        t0 = time.monotonic()

        def run() -> None:
            for f in self.faults:
                if self._stop.wait(max(0.0, t0 + f.at_s - time.monotonic())):
                    return
                log.warning("simulated device: injecting fault %s%s%s", f.kind,
                            f":{f.actuator}" if f.actuator else "", f"={f.value:g}" if f.value is not None else "")
                target.inject(f, None if f.actuator is None else self.resolve(f.actuator))

        self._thread = threading.Thread(target=run, name="sim-faults", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()


class ByteDevice(Protocol):
    def feed(self, data: bytes) -> bytes: ...


class PtyDevice:
    """A simulated serial device on the master side of a pty; `path` is the slave to open with pyserial."""

    def __init__(self, device: ByteDevice, name: str = "sim"):
        self.device = device
        self.name = name
        self.delay_s = 0.0
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.plugged = True
        self.received = bytearray()  # every byte the host wrote
        self._due: list[tuple[float, int, bytes]] = []  # heap of (monotonic time, order, bytes)
        self._n = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"sim-pty-{name}", daemon=True)

    def start(self) -> PtyDevice:
        self._thread.start()
        return self

    def unplug(self) -> None:
        """Close the master; returns once the host side sees the hangup. (The kernel releases the master only
        when the serving thread's select() on it returns, up to 20 ms later: until then the slave still works.)"""
        with self._lock:
            if self.plugged:
                self.plugged = False
                os.close(self.master)
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.unplug()
        try:
            os.close(self._slave)
        except OSError:
            pass

    def _serve(self) -> None:
        last_due = 0.0
        while not self._stop.is_set() and self.plugged:
            now = time.monotonic()
            wait = 0.02 if not self._due else max(0.0, min(0.02, self._due[0][0] - now))
            try:
                r, _, _ = select.select([self.master], [], [], wait)
                if r:
                    data = os.read(self.master, 4096)
                    self.received += data
                    out = self.device.feed(data)
                    if out:
                        last_due = max(last_due, time.monotonic() + self.delay_s)  # in order, like a slow device
                        self._n += 1
                        heapq.heappush(self._due, (last_due, self._n, out))
                now = time.monotonic()
                while self._due and self._due[0][0] <= now:
                    _, _, out = heapq.heappop(self._due)
                    with self._lock:
                        if self.plugged:
                            os.write(self.master, out)
            except OSError:  # unplugged under us
                return
        self._drain()

    def _drain(self) -> None:
        """On stop: take what the host wrote last (the safe state on close), so it is not lost in the pty."""
        try:
            while self.plugged and select.select([self.master], [], [], 0.0)[0]:
                data = os.read(self.master, 4096)
                if not data:
                    return
                self.received += data
                self.device.feed(data)
        except OSError:
            return
