"""The scripted demonstrator ("Human Operation"): it knows the object and grasps it like a person.

    glh sim hold --objects seen --grasps 5          # how often it holds each object through the lift

One 10 s episode (paper §IV: 5 s to a stable grasp, 5 s lift and hold), in
the phases of the paper and of edge.glove.synthetic:

    preparing 0-1 s    hand relaxed (or at the randomised initial posture), 6 cm back from the grasp pose
    expanding 1-1.8    fingers open, thumb swings into opposition, the arm moves in
    closing   1.8-3    every finger closes toward a fist on a minimum-jerk profile, stopping at contact
    clutching 3-4.2    each finger's closure is servoed (integral control) to its share of the grip force
    holding   4.2-5    steady
    lift      5-10     the arm lifts the hand 10 cm in 1.5 s (minimum jerk), then holds

The grip force is what the object needs, not more: total finger normal force
F = 3·m·g/μ + 2 N (a safety factor of 3 on the friction the object's material
gives; clipped to 3..14 N; x LOW_SIDE_GRIP for low side grasps), split index 30 %, middle 30 %, ring 22 %, pinky
18 %, and the thumb opposes with 0.6·F. Attempts vary like a person's:
closing speed ±10 %, final posture ±5 %, force ±10 %, wrist ±0.05 rad about straight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.sim.world import LIFT_M, RETRACT_M, SimWorld
from protocol.topology import FINGERS, HAND_JOINTS, NODE_INDEX

EPISODE_S = 10.0
PHASES: tuple[tuple[str, float], ...] = (
    ("preparing", 0.0), ("expanding", 1.0), ("closing", 1.8), ("clutching", 3.0), ("holding", 4.2), ("lift", 5.0),
)
LIFT_START_S, LIFT_DURATION_S = 5.0, 1.5
CONTROL_HZ = 200.0
G = 9.81
FINGERS5 = ("Thumb", "Index", "Middle", "Ring", "Pinky")
FORCE_SHARE = {"Index": 0.30, "Middle": 0.30, "Ring": 0.22, "Pinky": 0.18}
THUMB_SHARE = 0.35
INTEGRAL_GAIN = 0.08  # closure per N per s
FORCE_FILTER_S = 0.02
#: the wrist's flexion, drawn per attempt, about the straight wrist: a wrist flexed 0.05-0.1 rad toward the
#: object moves the metacarpals ~8 mm into it, past the 4 mm approach gap, and knocked light tall objects over
WRIST_RANGE_RAD = (-0.05, 0.05)
#: grip force factor of a low side grasp (world.SimWorld.low_side_grasp = 1: grasped at 45 mm or lower, as
#: citrus, peach, psyduck): held only by the band around the equator, it slid out at the nominal force
#: (citrus 0/15; x2.5: 6/6)
LOW_SIDE_GRIP = 2.5
TOPDOWN_THUMB_OPEN = 0.3  # rad, thumb flexion while it swings into opposition over the table
#: (open, fist) joint angles per joint kind and grasp mode; thumb abduction is held once opposed
FIST = {
    "side": {"InHand": 0.25, "1": 1.5, "2": 1.75, "3": 1.3, "HandThumb1": 1.45, "HandThumb2": 1.2, "HandThumb3": 1.3},
    "top-down": {"InHand": 0.2, "1": 1.5, "2": 1.7, "3": 1.25, "HandThumb1": 1.45, "HandThumb2": 1.2,
                 "HandThumb3": 1.3},
}
OPEN = {"InHand": 0.0, "1": 0.0, "2": 0.05, "3": 0.05, "HandThumb2": 0.05, "HandThumb3": 0.05}
RELAXED = {"InHand": 0.05, "1": 0.25, "2": 0.3, "3": 0.2, "HandThumb1": 0.3, "HandThumb2": 0.2, "HandThumb3": 0.2}


def minimum_jerk(x: float) -> float:
    """0 -> 1 on [0, 1] with zero velocity and acceleration at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def phase_at(t_s: float) -> str:
    return next(name for name, start in reversed(PHASES) if t_s >= start)


def _kind(joint: str) -> str:
    if joint.startswith("HandThumb"):
        return joint
    if joint.startswith("InHand"):
        return "InHand"
    return joint[-1]


def _finger(joint: str) -> str:
    for f in FINGERS5:
        if f in joint:
            return f
    return "Hand"


def fist_posture(world: SimWorld, posture: float = 1.0) -> np.ndarray:
    """(20,) the fist the fingers close toward for world's object (thumb abduction capped over the table)."""
    mode = world.obj.grasp_mode
    q = np.array([FIST[mode].get(_kind(j), 0.0) for j in HAND_JOINTS]) * posture
    if mode == "top-down":  # keep the opposed thumb clear of the table
        thumb_len = sum(world.geometry.r(f"Thumb{k}") for k in (1, 2, 3))
        palm_height = world.grasp_pos[2] - world.grasp_rot[2, 2] * 0.0  # palm over the table, at the grasp pose
        reach = max(palm_height - 0.02, 0.02)
        i1 = HAND_JOINTS.index("HandThumb1")
        q[i1] = min(q[i1], float(np.arcsin(min(reach / thumb_len, 1.0))))
    return q


def pregrasp_posture(world: SimWorld, posture: float = 1.0) -> np.ndarray:
    """(20,) the pre-grasp posture `q_open` the demonstrator reaches at the grasp pose (1.8 s, end of
    expanding): fingers extended, thumb swung into opposition (top-down: thumb pre-curled).

    Added for the grasp bench: a robotic hand is put in this same fixed initial posture before its
    policy takes over (the experimenter's fixed initial posture of the paper), so it starts where
    every demonstration's closing starts. Needs world.reset() first (grasp pose); the demonstrator
    computes its own q_open with this function (unchanged arithmetic)."""
    q_fist = fist_posture(world, posture)
    q = np.array([OPEN.get(_kind(j), 0.0) for j in HAND_JOINTS])
    q[HAND_JOINTS.index("HandThumb1")] = q_fist[HAND_JOINTS.index("HandThumb1")]
    if world.obj.grasp_mode == "top-down":  # the thumb opens pre-curled, so its swing into opposition clears the table
        for j in ("HandThumb2", "HandThumb3"):
            q[HAND_JOINTS.index(j)] = TOPDOWN_THUMB_OPEN
    return q


def hand_pregrasp_posture(world: SimWorld, profile) -> np.ndarray:
    """(20,) pregrasp_posture(world) within the robotic hand's set-point range [lo, hi] of `profile` (followers
    at their coupling ratio, like the servos hold them): the posture a robotic hand is put in before its
    policy takes over (grasp bench, `glh sim world`)."""
    q = pregrasp_posture(world)
    act = world.actuation
    lead = np.array([q[HAND_JOINTS.index(a.joints[0])] for a in act.actuators])
    sp = act.rad_to_setpoint(lead, fill=profile.open_position)
    # (A,) lead-joint radians the hand can be commanded to
    rad = act.setpoint_to_rad(np.clip(sp, profile.lo, profile.hi))
    for a, r in zip(act.actuators, rad, strict=True):
        for j, ratio in zip(a.joints, a.ratios, strict=True):
            q[HAND_JOINTS.index(j)] = r * ratio
    return q


@dataclass
class Variation:
    speed: float = 1.0
    posture: float = 1.0
    force: float = 1.0
    wrist_rad: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Variation:
        return cls(float(rng.uniform(0.9, 1.1)), float(rng.uniform(0.95, 1.05)), float(rng.uniform(0.9, 1.1)),
                   float(rng.uniform(*WRIST_RANGE_RAD)))


class ScriptedDemonstrator:
    """Drives a SimWorld with the `human` actuation; call `control(t)` at CONTROL_HZ."""

    def __init__(self, world: SimWorld, variation: Variation | None = None):
        if world.actuation.name != "human":
            raise ValueError("the scripted demonstrator drives the demonstrator's own hand (actuation 'human')")
        self.world = world
        self.v = variation or Variation()
        obj = world.obj
        mu = float(world.model.geom_friction[self._object_geom()][0])
        # a low side grasp (scooped, the fingers partly above the equator) squeezes harder: LOW_SIDE_GRIP
        grip = 1.0 + (LOW_SIDE_GRIP - 1.0) * world.low_side_grasp
        self.finger_force_n = float(np.clip(3.0 * obj.mass_kg * G / mu + 2.0, 3.0, 14.0)) * self.v.force * grip
        self.target_n = {f: self.finger_force_n * s for f, s in FORCE_SHARE.items()}
        self.target_n["Thumb"] = self.finger_force_n * THUMB_SHARE
        n = len(HAND_JOINTS)
        self.q_fist = fist_posture(world, self.v.posture)
        self.q_open = pregrasp_posture(world, self.v.posture)
        self.q_relaxed = np.array([RELAXED.get(_kind(j), 0.0) for j in HAND_JOINTS])
        self.q_start = world.joint_angles()[0] if world.placement.initial_flexion_rad.any() else self.q_relaxed
        self.fingers = [np.array([i for i, j in enumerate(HAND_JOINTS) if _finger(j) == f
                                  and j != "HandThumb1"]) for f in FINGERS5]
        # the phalanx pads only: metacarpal pads carry the palm's reaction, not the finger's squeeze
        self._finger_pads = [np.array([NODE_INDEX[n] for n in FINGERS[f.lower()] if not n.startswith("InHand")])
                             for f in FINGERS5]
        self._finger_sum = np.zeros((5, 25))
        for i, idx in enumerate(self._finger_pads):
            self._finger_sum[i, idx] = 1.0
        self._targets = np.array([self.target_n[f] for f in FINGERS5])
        # per joint: which finger's closure drives it (-1 -> none: held open), and its open -> fist span
        self._finger_of_joint = np.full(n, 5)
        for i, idx in enumerate(self.fingers):
            self._finger_of_joint[idx] = i
        self._span = np.where(self._finger_of_joint < 5, self.q_fist - self.q_open, 0.0)
        self.alpha = np.zeros(5)  # closure per finger, 0 open .. 1 fist
        self.contact = np.zeros(5, bool)
        self.force_filtered = np.zeros(5)
        self._t_prev: float | None = None
        self.q_target = np.zeros(n)

    def _object_geom(self) -> int:
        import mujoco
        return mujoco.mj_name2id(self.world.model, mujoco.mjtObj.mjOBJ_GEOM, "object")

    def finger_forces(self) -> np.ndarray:
        """(5,) summed phalanx-pad force per finger (thumb Thumb1-3; fingers <F>1-3)."""
        h = self.world.pad_forces_n(object_only=True)  # the person feels the object, not the table
        return self._finger_sum @ h

    def control(self, t: float) -> None:
        """Set the arm pose and the 20 joint targets for episode time t (s)."""
        w = self.world
        dt = 0.0 if self._t_prev is None else t - self._t_prev
        self._t_prev = t
        # the arm: approach during expanding, lift at 5 s
        approach = minimum_jerk((t - 1.0) / 0.8)
        lift = minimum_jerk((t - LIFT_START_S) / LIFT_DURATION_S)
        w.set_mount(RETRACT_M * (1.0 - approach), LIFT_M * lift)
        k = 1.0 - np.exp(-dt / FORCE_FILTER_S) if dt > 0 else 1.0
        self.force_filtered += k * (self.finger_forces() - self.force_filtered)
        if t < 1.0:
            q = self.q_start.copy()
        elif t < 1.8:
            q = self.q_start + (self.q_open - self.q_start) * minimum_jerk((t - 1.0) / 0.8)
        else:
            sched = minimum_jerk((t - 1.8) / (1.2 / self.v.speed))
            free = ~self.contact
            err = self._targets - self.force_filtered
            self.alpha = np.where(free, sched, np.clip(self.alpha + INTEGRAL_GAIN * err * dt, 0.0, 1.0))
            if t > 2.0:
                self.contact |= free & (self.force_filtered > 0.3)
            q = self.q_open + np.append(self.alpha, 0.0)[self._finger_of_joint] * self._span
        q[0] = self.v.wrist_rad
        self.q_target = q
        w.set_joint_targets(q)
