"""The HandDriver ABC, the driver table, and DriverState: one interface for every robotic hand.

    python -c "from edge.hand.driver import DRIVERS; print(DRIVERS)"
    glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire

A driver speaks to one hand in the profile's command order: `send(setpoint,
force_limit_n)` takes (C,) raw set-points (profile units) and (C,) force
limits in newtons; `read()` returns a DriverState in the same order; `safe()`
applies the profile's safe state (`open`: every actuator to its open position;
`hold`: stop where it is). A driver is a context manager: `with` opens it, and
leaving the block applies the safe state, then closes it, whatever happened.

Drivers are registered by name as "module:Class" and imported only when used
(STYLE.md 1), so a missing vendor package (python-can, pyserial, mujoco)
disables only its own driver:

    ideal     an in-memory hand that follows set-points (tests, demos)   edge.hand.ideal
    inspire   Inspire RH56 over RS485 (pyserial)                         edge.hand.inspire
    ruiyan    Ruiyan RY-H1 over CAN (python-can)                         edge.hand.ruiyan
    ti5       Ti5 hand over RS485 batch frames (pyserial)                edge.hand.ti5
    sim       the MuJoCo world of edge/sim                               edge.sim.driver
"""

from __future__ import annotations

import importlib
import logging
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar

import numpy as np

from edge.hand.profile import HandProfile
from protocol.errors import ConfigError, DriverError

log = logging.getLogger("glh.hand.driver")

#: name -> "module:Class"; imported lazily by driver_class()
DRIVERS: dict[str, str] = {
    "ideal": "edge.hand.ideal:IdealHandDriver",
    "inspire": "edge.hand.inspire:InspireDriver",
    "ruiyan": "edge.hand.ruiyan:RuiyanDriver",
    "ti5": "edge.hand.ti5:Ti5Driver",
    "sim": "edge.sim.driver:SimHandDriver",
}

STATUS_UNMEASURED = 0xFFFF  # status code of an actuator whose driver cannot read it back (open loop)


@dataclass
class DriverConfig:
    """How to reach the hand; each driver reads the fields it needs."""

    port: str | None = None  # serial device or URL; "sim://inspire", "sim://ti5" = the shipped simulated device
    baudrate: int = 115200
    hand_id: int = 1  # Inspire RS485 id
    can_interface: str = "virtual"  # python-can interface; "socketcan" for hardware
    can_channel: str = "glh-ruiyan"  # "can0" for hardware
    can_bitrate: int = 1_000_000
    timeout_s: float = 0.05  # per request
    retries: int = 3  # attempts after the first, before DriverError
    options: dict[str, Any] = field(default_factory=dict)  # driver-specific extras (e.g. the sim world)

    def __post_init__(self) -> None:
        if self.timeout_s <= 0 or self.retries < 0:
            raise ConfigError(f"driver config: timeout_s must be > 0 and retries >= 0 "
                              f"(got {self.timeout_s}, {self.retries})")


@dataclass(frozen=True)
class DriverState:
    """What the hand reports, in profile command order."""

    t_read_ns: int
    position: np.ndarray  # (C,) raw profile units
    force_n: np.ndarray  # (C,) N; 0 where the driver cannot measure force
    status: tuple[int, ...]  # (C,) driver status codes (STATUS_UNMEASURED: not read back)
    error: tuple[int, ...]  # (C,) driver error bits, 0 = fine

    @property
    def faulted(self) -> bool:
        return any(self.error)


class HandDriver(ABC):
    """One robotic hand. Subclasses implement open/close/send/read; safe() has a default."""

    name: ClassVar[str] = "?"
    #: True when read() measures force (False: the controller uses the glove's pad forces only)
    measures_force: bool = True  # a class default; the sim driver sets it per instance (remote hand)
    #: True when the glove is worn on this hand itself and read() cannot measure position (the remote sim
    #: hand): the controller starts its set-point from the glove's angles when it (re)activates
    position_from_glove: bool = False

    def __init__(self, profile: HandProfile, config: DriverConfig | None = None):
        self.profile = profile
        self.config = config or DriverConfig()
        self.last_setpoint: np.ndarray | None = None  # (C,) last set-point sent
        self.in_safe_state = False

    # ---- the interface ---------------------------------------------------------------
    @abstractmethod
    def open(self) -> None:
        """Connect to the hand (port, bus, world); raise DriverError naming what failed."""

    @abstractmethod
    def close(self) -> None:
        """Release the connection; safe to call twice."""

    @abstractmethod
    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        """Command (C,) set-points (profile units) with (C,) force limits (N)."""

    @abstractmethod
    def read(self) -> DriverState:
        """Read back the hand's state."""

    def safe(self) -> None:
        """Apply the profile's safe state: `open` -> open positions, `hold` -> where the hand is now."""
        p = self.profile
        if p.safe_state == "open":
            target = p.open_position
        else:
            try:
                target = self.read().position
            except DriverError:
                target = self.last_setpoint if self.last_setpoint is not None else p.open_position
        self.send(p.clamp(np.asarray(target, dtype=np.float64)), p.force_ceiling_n)
        self.in_safe_state = True

    # ---- helpers for subclasses -------------------------------------------------------
    def checked(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Validate shapes and clamp to the profile's range and ceilings (defence in depth)."""
        p = self.profile
        sp = np.asarray(setpoint, dtype=np.float64)
        fl = np.asarray(force_limit_n, dtype=np.float64)
        if sp.shape != (p.num_actuators,) or fl.shape != (p.num_actuators,):
            raise DriverError(f"{self.name}: expected ({p.num_actuators},) set-points and force limits, "
                              f"got {sp.shape} and {fl.shape}")
        if not (np.isfinite(sp).all() and np.isfinite(fl).all()):
            raise DriverError(f"{self.name}: set-point or force limit is not finite")
        sp, fl = p.clamp(sp), np.clip(fl, 0.0, p.force_ceiling_n)
        self.last_setpoint = sp
        self.in_safe_state = False
        return sp, fl

    @staticmethod
    def now_ns() -> int:
        return time.time_ns()

    # ---- context manager: leaving always applies the safe state ----------------------
    def __enter__(self) -> HandDriver:
        self.open()
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        try:
            self.safe()
        except Exception as err:  # noqa: BLE001 - the hand may be why we are leaving: report, still close
            log.error("%s: could not apply the safe state on exit: %s", self.name, err)
        finally:
            self.close()


def driver_class(name: str) -> type[HandDriver]:
    """Import and return the driver class registered as `name`; ConfigError lists the known ones."""
    if name not in DRIVERS:
        raise ConfigError(f"unknown hand driver {name!r}; known: {', '.join(sorted(DRIVERS))}")
    module, _, cls = DRIVERS[name].partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise ConfigError(f"hand driver {name!r} is not available: cannot import {module} ({e})") from None
    return getattr(mod, cls)


def make_driver(name: str, profile: HandProfile, config: DriverConfig | None = None) -> HandDriver:
    """Build (not open) the driver `name` for `profile`."""
    return driver_class(name)(profile, config)
