"""How the simulated hand is driven: position actuators over (coupled) joints, from data.

    python -c "from edge.sim.actuation import actuation; print(actuation('inspire-right'))"

An `Actuation` lists actuators; each drives a *lead* joint with a position
servo, and its other joints follow the lead rigidly (MuJoCo joint equality
`q_j = ratio_j · q_lead`, the linkage of an underactuated hand). Joints of a
blocked finger are welded at 0 (extended). Built in:

* `human`: the demonstrator's own hand, one servo per sensed joint (20), with
  human-like stiffness; what `glh sim demos` and `glh glove --source sim` use.
* `sim`: a fully actuated robotic hand, one actuator per sensed finger joint (19).
* `inspire-left` / `inspire-right`: 6 actuators (pinky, ring, middle, index,
  thumb bend, thumb rotation), fingers coupled MCP:PIP:DIP, finger force ~10 N.
* `ti5-right`, `ti5-right-no-pinky`, `ti5-right-no-pinky-ring`: fully actuated
  fingers, with the named fingers blocked.

When `edge/hand/profile.py` is installed (it is, in this repository),
`actuation(name)` reads `load_profile(name)` instead of the table: actuator
names and command order, blocked fingers, force ratings, and the coupling from
its Γθ rows (the joints of the nodes an actuator gathers; the wrist is never
driven by the hand). Set-points: a profile in radians drives the lead joint
directly; any other unit maps linearly, the profile's `open` position to 0 rad
and its `closed` position to the lead joint's closed limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.errors import ConfigError
from protocol.topology import HAND_JOINTS, NODE_JOINT_INDEX

FINGER_JOINTS: dict[str, tuple[str, ...]] = {  # proximal -> distal
    "thumb": ("HandThumb1", "HandThumb2", "HandThumb3"),
    **{f.lower(): (f"InHand{f}", f"Hand{f}1", f"Hand{f}2", f"Hand{f}3") for f in ("Index", "Middle", "Ring", "Pinky")},
}
#: joint range (rad) by joint: thumb abduction, thumb flexion, metacarpal cupping, MCP, PIP, DIP, wrist
JOINT_RANGE: dict[str, tuple[float, float]] = {
    "Hand": (-0.6, 0.6), "HandThumb1": (0.0, 1.6), "HandThumb2": (0.0, 1.3), "HandThumb3": (0.0, 1.4),
    **{f"InHand{f}": (0.0, 0.35) for f in ("Index", "Middle", "Ring", "Pinky")},
    **{f"Hand{f}{k}": r for f in ("Index", "Middle", "Ring", "Pinky")
       for k, r in ((1, (-0.2, 1.6)), (2, (0.0, 1.9)), (3, (0.0, 1.5)))},
}
#: follower/lead ratio of a coupled finger joint, by its level (Inspire-like linkage)
COUPLING_RATIO: dict[str, float] = {"1": 1.0, "2": 1.15, "3": 0.8, "InHand": 0.12, "Thumb2": 1.0, "Thumb3": 1.1}


@dataclass(frozen=True)
class SimActuator:
    name: str
    joints: tuple[str, ...]  # lead first
    ratios: tuple[float, ...]  # q_joint = ratio * q_lead; ratios[0] == 1
    kp: float  # N·m/rad on the lead joint
    torque_max: float  # N·m at the lead joint (force ceiling × lever)
    lever_m: float = 0.05  # converts a force limit (N) into a torque ceiling
    index: int = -1  # position in the profile's command order (-1: the order of `actuators`)

    @property
    def range_rad(self) -> tuple[float, float]:
        lo, hi = JOINT_RANGE[self.joints[0]]
        # a coupled lead may only go as far as every follower allows
        for j, r in zip(self.joints[1:], self.ratios[1:], strict=True):
            hi = min(hi, JOINT_RANGE[j][1] / r) if r > 0 else hi
        return lo, hi


@dataclass(frozen=True)
class Actuation:
    name: str
    actuators: tuple[SimActuator, ...]
    blocked_fingers: tuple[str, ...] = ()
    command_names: tuple[str, ...] = ()  # (C,) the profile's command order; () = the actuators' names
    units_open: np.ndarray | None = field(default=None, compare=False)  # (C,) profile units at 0 rad (open)
    units_closed: np.ndarray | None = field(default=None, compare=False)  # (C,) profile units fully closed

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for a in self.actuators:
            for j in a.joints:
                if j not in JOINT_RANGE:
                    raise ConfigError(f"actuation {self.name}: actuator {a.name}: unknown joint {j!r}")
                if j in seen:
                    raise ConfigError(f"actuation {self.name}: joint {j} is driven by two actuators")
                seen.add(j)
        for f in self.blocked_fingers:
            if f not in FINGER_JOINTS:
                raise ConfigError(f"actuation {self.name}: unknown blocked finger {f!r}")

    @property
    def names(self) -> tuple[str, ...]:
        """(C,) actuator names in command order."""
        return self.command_names or tuple(a.name for a in self.actuators)

    def command_index(self) -> np.ndarray:
        """(A,) for each simulated actuator, its slot in the (C,) command."""
        return np.array([a.index if a.index >= 0 else k for k, a in enumerate(self.actuators)], dtype=int)

    def _closed_rad(self) -> np.ndarray:
        return np.array([a.range_rad[1] for a in self.actuators])

    def setpoint_to_rad(self, setpoint: np.ndarray) -> np.ndarray:
        """(C,) profile units -> (A,) lead-joint radians of the simulated actuators (open = 0 rad)."""
        s = np.asarray(setpoint, np.float64)[self.command_index()]
        if self.units_open is None or self.units_closed is None:
            return s
        o, c = self.units_open[self.command_index()], self.units_closed[self.command_index()]
        return (s - o) / (c - o) * self._closed_rad()

    def rad_to_setpoint(self, rad: np.ndarray, fill: np.ndarray | None = None) -> np.ndarray:
        """(A,) lead-joint radians -> (C,) profile units; actuators not simulated (blocked) read `fill` or open."""
        r = np.asarray(rad, np.float64)
        n = len(self.names)
        out = np.zeros(n) if fill is None else np.array(fill, np.float64)
        idx = self.command_index()
        if self.units_open is None or self.units_closed is None:
            out[idx] = r
            return out
        if fill is None:
            out[:] = self.units_open
        o, c = self.units_open[idx], self.units_closed[idx]
        out[idx] = o + r / self._closed_rad() * (c - o)
        return out


def _level(joint: str) -> str:
    if joint.startswith("InHand"):
        return "InHand"
    if joint.startswith("HandThumb"):
        return "Thumb" + joint[-1]
    return joint[-1]


def _human() -> Actuation:
    acts = []
    for j in HAND_JOINTS:
        if j == "Hand":
            acts.append(SimActuator(j, (j,), (1.0,), kp=30.0, torque_max=10.0))
        elif j.startswith("InHand"):
            acts.append(SimActuator(j, (j,), (1.0,), kp=3.0, torque_max=1.0))
        else:
            acts.append(SimActuator(j, (j,), (1.0,), kp=2.0, torque_max=0.9))
    return Actuation("human", tuple(acts))


def _fully_actuated(name: str, blocked: tuple[str, ...] = (), force_n: float = 15.0) -> Actuation:
    acts = [SimActuator(j, (j,), (1.0,), kp=2.5, torque_max=force_n * 0.05)
            for f, js in FINGER_JOINTS.items() if f not in blocked for j in js]
    return Actuation(name, tuple(acts), blocked)


def _inspire(name: str) -> Actuation:
    acts = []
    for finger, force in (("pinky", 6.0), ("ring", 8.0), ("middle", 10.0), ("index", 10.0)):
        js = FINGER_JOINTS[finger]
        lead = (js[1], js[2], js[3], js[0])  # MCP leads; PIP, DIP, metacarpal follow
        acts.append(SimActuator(finger, lead, tuple(COUPLING_RATIO[_level(j)] for j in lead), 4.0, force * 0.06))
    acts.append(SimActuator("thumb_bend", ("HandThumb2", "HandThumb3"), (1.0, 1.1), 4.0, 13.0 * 0.05))
    acts.append(SimActuator("thumb_rotate", ("HandThumb1",), (1.0,), 4.0, 1.0))
    return Actuation(name, tuple(acts))


BUILTIN: dict[str, Actuation] = {
    "human": _human(),
    "sim": _fully_actuated("sim"),
    "inspire-left": _inspire("inspire-left"),
    "inspire-right": _inspire("inspire-right"),
    "ti5-right": _fully_actuated("ti5-right"),
    "ti5-right-no-pinky": _fully_actuated("ti5-right-no-pinky", ("pinky",)),
    "ti5-right-no-pinky-ring": _fully_actuated("ti5-right-no-pinky-ring", ("pinky", "ring")),
}


def _from_profile(name: str) -> Actuation | None:
    """Build from edge/hand/profile.py (the hand-controller's profiles); None when that is not installed."""
    try:
        from edge.hand.profile import load_profile
    except ImportError:
        return None
    prof = load_profile(name)  # ConfigError for an unknown name, naming the known ones
    gamma = np.asarray(prof.gamma_theta, np.float64)  # (C, 25)
    order = {"1": 0, "Thumb1": 0, "Thumb2": 0, "2": 1, "Thumb3": 1, "3": 2, "InHand": 3}
    taken: set[str] = set()
    acts = []
    for c, a in enumerate(prof.actuators):
        if a.finger in prof.blocked_fingers:
            continue
        joints = []
        for i in np.flatnonzero(gamma[c]):
            j = HAND_JOINTS[NODE_JOINT_INDEX[i]]
            if j != "Hand" and j not in taken and j not in joints:
                joints.append(j)
        if not joints:
            continue
        joints.sort(key=lambda j: order[_level(j)])
        taken.update(joints)
        lead = COUPLING_RATIO.get(_level(joints[0]), 1.0)
        ratios = tuple(COUPLING_RATIO.get(_level(j), 1.0) / lead if k else 1.0 for k, j in enumerate(joints))
        kp = 2.5 if len(joints) == 1 else 4.0
        acts.append(SimActuator(a.name, tuple(joints), ratios, kp, float(a.force_max_n) * 0.05, index=c))
    radians = all(a.units == "rad" for a in prof.actuators)
    return Actuation(prof.name, tuple(acts), tuple(prof.blocked_fingers), prof.actuator_names,
                     None if radians else prof.open_position, None if radians else prof.closed_position)


def actuation(name: str) -> Actuation:
    """The actuation of a hand profile (see module docstring); ConfigError for an unknown name."""
    if name == "human":
        return BUILTIN[name]
    built = _from_profile(name)
    if built is not None:
        return built
    if name not in BUILTIN:
        raise ConfigError(f"unknown hand profile {name!r} for the simulator; known: {', '.join(BUILTIN)}")
    return BUILTIN[name]
