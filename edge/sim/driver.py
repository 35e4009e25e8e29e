"""`SimHandDriver`: the hand-controller's `--driver sim`, commanding a simulated robotic hand in-process.

    python -c "from edge.hand.profile import load_profile; from edge.sim.driver import SimHandDriver; d = SimHandDriver(load_profile('inspire-right')); d.open(); print(d.read().position); d.close()"

The driver owns (or is handed, `DriverConfig.options["world"]`) a SimWorld
built for the profile's actuation (`options["object"]`, default bottleS;
`options["skeleton"]`, default the 18.5 cm hand of the profile's side). `send`
sets the actuators (profile units -> lead-joint radians, force limit ->
torque ceiling) and, unless `options["lockstep"]` is False, advances the
physics by one control period (`options["period_s"]`, 1/15 s): the world
moves when the command for the last sample arrives. `read` returns positions
in profile units and the summed pad force of each actuator's finger.
Over Zenoh (`glh sim world`) is not built yet; see edge/sim/README.md.
"""

from __future__ import annotations

import numpy as np

from edge.hand.driver import DriverState, HandDriver
from edge.sim.world import SimulationError, SimWorld
from protocol.errors import DriverError
from protocol.topology import FINGERS, NODE_INDEX


class SimHandDriver(HandDriver):
    name = "sim"
    measures_force = True

    def __init__(self, profile, config=None):
        super().__init__(profile, config)
        self.world: SimWorld | None = None

    def open(self) -> None:
        opts = self.config.options
        self.world = opts.get("world") or SimWorld(opts.get("skeleton", f"hand-18.5cm-{self.profile.side}"),
                                                   opts.get("object", "bottleS"), self.profile.name)
        if "world" not in opts:
            self.world.reset(retract_m=0.0)
        self._steps = max(1, int(round(float(opts.get("period_s", 1 / 15)) / self.world.dt)))
        self._lockstep = bool(opts.get("lockstep", True))

    def close(self) -> None:
        self.world = None if "world" not in self.config.options else self.world

    def send(self, setpoint: np.ndarray, force_limit_n: np.ndarray) -> None:
        if self.world is None:
            raise DriverError("sim: send() before open()")
        sp, fl = self.checked(setpoint, force_limit_n)
        self.world.set_command(sp, fl)
        if self._lockstep:
            try:
                self.world.step(self._steps)
            except SimulationError as e:
                raise DriverError(f"sim: {e}") from None

    def read(self) -> DriverState:
        if self.world is None:
            raise DriverError("sim: read() before open()")
        act = self.world.actuation
        pos = act.rad_to_setpoint(self.world.lead_angles(), fill=self.profile.open_position)
        h = self.world.pad_forces_n()
        force = np.array([h[[NODE_INDEX[n] for n in FINGERS.get(a.finger, ())]].sum() if a.finger in FINGERS else 0.0
                          for a in self.profile.actuators])
        n = self.profile.num_actuators
        return DriverState(self.now_ns(), pos, np.clip(force, 0.0, 200.0), (0,) * n, (0,) * n)
