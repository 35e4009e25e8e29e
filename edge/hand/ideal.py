"""An in-memory hand that follows set-points: the driver of tests, demos and benchmarks.

    glh hand --rig demo --profile inspire-right --driver ideal

Each `send()` moves every actuator to its set-point (no dynamics, no delay);
`read()` reports the positions, a force of 0 N and status 0. Every call is
recorded with its wall-clock time, and `sent` (a threading.Event) is set on
every send and `safe_applied` on every safe(), so tests wait on events.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from edge.hand.driver import DriverConfig, DriverState, HandDriver
from edge.hand.profile import HandProfile
from protocol.errors import DriverError


class IdealHandDriver(HandDriver):
    name = "ideal"
    measures_force = False
    simulation = True

    def __init__(self, profile: HandProfile, config: DriverConfig | None = None):
        super().__init__(profile, config)
        self.position = profile.open_position.copy()  # (C,)
        self.force_n = np.zeros(profile.num_actuators)  # (C,) settable by tests
        self.history: list[tuple[int, np.ndarray, np.ndarray]] = []  # (t_ns, setpoint, force_limit_n)
        self.safe_times_ns: list[int] = []
        self.sent = threading.Event()
        self.safe_applied = threading.Event()
        self.is_open = False
        self.fail_reads = False  # tests: make read() raise DriverError

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        if not self.is_open:
            raise DriverError("ideal: send() on a closed driver")
        sp, fl = self.checked(setpoint, force_limit_n)
        self.position = sp.copy()
        self.history.append((time.time_ns(), sp.copy(), fl.copy()))
        self.sent.set()

    def read(self) -> DriverState:
        if self.fail_reads:
            raise DriverError("ideal: read failure (test)")
        c = self.profile.num_actuators
        return DriverState(time.time_ns(), self.position.copy(), self.force_n.copy(), (0,) * c, (0,) * c)

    def safe(self) -> None:
        super().safe()
        self.safe_times_ns.append(time.time_ns())
        self.safe_applied.set()
