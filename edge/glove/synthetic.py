"""The `synthetic` glove: plausible grasp episodes from numpy alone, deterministic per seed.

    glh glove --source synthetic --rig demo --duration 30

A scripted demonstrator grasps the objects of paper Table 1 one episode after
another (10 s each, as in the paper's demonstrations, then 1 s with the hand
relaxed). Each episode goes through the paper's phases:

    preparing 0-1 s   relaxed hand
    expanding 1-1.8   fingers extend
    closing   1.8-3   fingers close to the contact posture (depends on object size, grasp mode)
    clutching 3-4.2   angles settle, contact forces rise to the holding level
    holding   4.2-5   steady
    lift      5-10    the object is lifted: forces rise to a new equilibrium and stay there

Force levels follow the object (mass, friction from hardness, softness) and
only the pads that touch in the grasp mode (side: whole hand wraps; top-down:
finger tips and thumb) carry force. Episode events: `start` (object,
grasp_mode, demonstrator, side), `phase`, `stop` (success). Raw tactile (200
Hz, nominal calibration inverted to counts) and raw mocap (70 Hz) frames are
emitted too, so recordings of this source look like recordings of a real glove.
Content depends only on (seed, tick index), never on the wall clock, so
`prepare()` can compute the next tick's content ahead, in the publisher's idle
time: `step(t)` then only stamps it with its capture time (the same messages
as without prepare()).
"""

from __future__ import annotations

import math

import numpy as np

from edge.glove.skeleton import Skeleton, default_skeleton_id, load_skeleton
from edge.glove.source import GloveConfig, GloveSource
from protocol import objects as catalogue
from protocol.messages import Event, GloveSample, Message, RawMocapFrame, RawTactileFrame
from protocol.topology import FINGER_OF, HAND_JOINTS, NODE_INDEX, NODE_JOINT_INDEX, NODE_NAMES, NUM_NODES

EPISODE_S = 10.0
GAP_S = 1.0
PHASES: tuple[tuple[str, float], ...] = (  # (name, start time in the episode, s)
    ("preparing", 0.0), ("expanding", 1.0), ("closing", 1.8), ("clutching", 3.0), ("holding", 4.2), ("lift", 5.0),
)
TACTILE_RATE_HZ = 200.0
MOCAP_RATE_HZ = 70.0
NOMINAL_FULL_SCALE_N = 20.0  # the tactile calibration's nominal default: 20 N at full scale, linear
G = 9.81

# joint angle (rad) of each node kind at contact with a 35 mm radius object
_CONTACT_ANGLE = {
    "side": {"3": 0.45, "2": 0.85, "1": 0.75, "InHand": 0.08, "Thumb1": 0.70, "Thumb2": 0.40, "Thumb3": 0.35},
    "top-down": {"3": 0.55, "2": 0.75, "1": 0.55, "InHand": 0.05, "Thumb1": 0.90, "Thumb2": 0.50, "Thumb3": 0.40},
}
_REST_ANGLE = 0.25
_OPEN_ANGLE = 0.02
# which pads touch, and their share of the grip force
_CONTACT_WEIGHT = {
    "side": {"Thumb3": 1.3, "Thumb2": 1.0, "Thumb1": 0.6, "InHandThumb": 0.4,
             **{f"{f}{k}": w for f in ("Index", "Middle", "Ring", "Pinky") for k, w in (("3", 1.0), ("2", 0.8),
                                                                                      ("1", 0.7))},
             **{f"InHand{f}": 0.5 for f in ("Index", "Middle", "Ring", "Pinky")},
             "Palm1": 0.4, "Palm2": 0.4, "Palm3": 0.35, "Palm4": 0.3},
    "top-down": {"Thumb3": 1.6, "Thumb2": 0.8, "Index3": 1.2, "Index2": 0.6, "Middle3": 1.2, "Middle2": 0.6,
                 "Ring3": 1.0, "Ring2": 0.5, "Pinky3": 0.7},
}


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _node_kind(node: str) -> str:
    if node.startswith("Thumb"):
        return node
    if node.startswith("InHand"):
        return "InHand"
    return node[-1]


class Episode:
    """One scripted grasp: the object, and the per-node postures and forces it implies."""

    def __init__(self, index: int, obj: catalogue.GraspObject, rng: np.random.Generator):
        self.index, self.obj = index, obj
        mode = obj.grasp_mode
        scale = float(np.clip((0.035 / (obj.diameter_m / 2)) ** 0.6, 0.6, 1.4))
        contact = np.full(NUM_NODES, 0.10, np.float32)  # palm nodes: a slight wrist flexion
        for node in NODE_NAMES:
            kind = _node_kind(node)
            if FINGER_OF[node] != "palm":
                contact[NODE_INDEX[node]] = _CONTACT_ANGLE[mode][kind] * (scale if kind != "InHand" else 1.0)
        self.contact_rad = contact * rng.uniform(0.92, 1.08, NUM_NODES).astype(np.float32)  # (25,)
        friction = 0.45 if obj.rigid else 0.8
        softness = 0.8 if obj.modulus_gpa < 0.5 else 1.0  # demonstrators squeeze soft objects less
        grip_n = 4.0 * obj.mass_kg * G / friction * softness + 12.0  # total normal force, N
        w = np.zeros(NUM_NODES, np.float32)
        for node, weight in _CONTACT_WEIGHT[mode].items():
            w[NODE_INDEX[node]] = weight
        if mode == "top-down" and obj.diameter_m < 0.06:
            w[NODE_INDEX["Pinky3"]] = 0.0  # a small object leaves the pinky out
        w *= rng.uniform(0.8, 1.2, NUM_NODES).astype(np.float32)
        self.hold_n = np.minimum(grip_n * w / w.sum(), 18.0).astype(np.float32)  # (25,)
        self.lift_gain = float(rng.uniform(0.15, 0.35))  # new equilibrium once lifted
        self.contact_time_s = 3.0 + rng.uniform(-0.15, 0.15, NUM_NODES).astype(np.float32)  # (25,)

    def angle(self, tau: float) -> np.ndarray:
        """(25,) noiseless joint angles at episode time tau (s); tau >= EPISODE_S relaxes the hand."""
        rest = np.full(NUM_NODES, _REST_ANGLE, np.float32)
        if tau < 1.0:
            return rest
        if tau < 1.8:
            return rest + (_OPEN_ANGLE - rest) * _smoothstep((tau - 1.0) / 0.8)
        if tau < EPISODE_S:
            close = _smoothstep((tau - 1.8) / 1.2)
            squeeze = 0.03 * _smoothstep((tau - 3.0) / 1.2)
            return _OPEN_ANGLE + (self.contact_rad - _OPEN_ANGLE) * close + squeeze * (self.hold_n > 0)
        return self.contact_rad + (rest - self.contact_rad) * _smoothstep((tau - EPISODE_S) / GAP_S)

    def force(self, tau: float) -> np.ndarray:
        """(25,) noiseless contact forces (N) at episode time tau."""
        if tau >= EPISODE_S:
            return np.zeros(NUM_NODES, np.float32)
        ramp = np.clip((tau - self.contact_time_s) / 1.2, 0.0, 1.0)
        ramp = ramp * ramp * (3.0 - 2.0 * ramp)
        lift = 1.0 + self.lift_gain * _smoothstep((tau - 5.0) / 0.8)
        return (self.hold_n * ramp * lift).astype(np.float32)


class SyntheticSource(GloveSource):
    """A deterministic scripted demonstrator; see the module docstring."""

    def __init__(self, cfg: GloveConfig):
        super().__init__(cfg)
        self.skeleton: Skeleton = load_skeleton(cfg.skeleton or default_skeleton_id(cfg.side))
        self.side = self.skeleton.side
        self.objects = catalogue.select(cfg.objects)
        self.tick = 0
        self._episode: Episode | None = None
        self._phase: str | None = None
        self._t_prev_ns: int | None = None
        self._tactile_acc = 0.0
        self._mocap_acc = 0.0
        self._frame_index = 0
        self._board_seq = 0
        self._prepared: tuple | None = None  # (tick, state, raw content, sample) from prepare()

    # -- the script ------------------------------------------------------------------
    def episode_at(self, t_s: float) -> tuple[int, float]:
        """(episode index, time within it) for synthetic time t_s."""
        period = EPISODE_S + GAP_S
        return int(t_s // period), t_s % period

    def _make_episode(self, index: int) -> Episode:
        rng = np.random.default_rng([self.cfg.seed, index])
        obj = self.objects[int(rng.integers(len(self.objects)))] if index else self.objects[0]
        return Episode(index, obj, rng)

    def state(self, t_s: float) -> tuple[Episode, float, np.ndarray, np.ndarray, np.ndarray]:
        """(episode, tau, θ (25,), θ̇ (25,), h (25,)) at synthetic time t_s, with deterministic noise."""
        index, tau = self.episode_at(t_s)
        if self._episode is None or self._episode.index != index:
            self._episode = self._make_episode(index)
        ep = self._episode
        eps = 1e-3
        theta = ep.angle(tau)
        theta_dot = (ep.angle(tau + eps) - ep.angle(max(tau - eps, 0.0))) / (tau + eps - max(tau - eps, 0.0))
        rng = np.random.default_rng([self.cfg.seed, index, int(round(tau * 1e4))])
        theta = theta + rng.normal(0.0, 0.004, NUM_NODES).astype(np.float32)
        h = ep.force(tau)
        h = np.where(h > 0, h + rng.normal(0.0, 0.03, NUM_NODES) * np.sqrt(h), 0.0)
        return ep, tau, theta.astype(np.float32), theta_dot.astype(np.float32), np.clip(h, 0.0, 25.0).astype(np.float32)

    def _events(self, ep: Episode, tau: float, t_ns: int) -> list[Message]:
        out: list[Message] = []
        phase = next((name for name, start in reversed(PHASES) if tau >= start), "preparing") \
            if tau < EPISODE_S else "released"
        if phase == self._phase:
            return out
        rig = self.cfg.rig
        if phase == "preparing" or self._phase is None:
            out.append(Event(rig, 0, t_ns, "start", ep.index, {
                "object": ep.obj.name, "grasp_mode": ep.obj.grasp_mode, "demonstrator": self.skeleton.id,
                "side": self.side, "source": "synthetic"}))
        if phase == "released":
            out.append(Event(rig, 0, t_ns, "stop", ep.index, {"object": ep.obj.name, "success": "true"}))
        else:
            out.append(Event(rig, 0, t_ns, "phase", ep.index, {"phase": phase, "object": ep.obj.name}))
        self._phase = phase
        return out

    # -- raw frames between two ticks ------------------------------------------------
    def _raw(self, t0_s: float, t1_s: float, t0_ns: int, t1_ns: int,
             content: list[tuple[float, Message]] | None = None) -> list[Message]:
        """The raw frames of (t0_s, t1_s], their capture times interpolated between t0_ns and t1_ns."""
        span_s = max(t1_s - t0_s, 1e-9)
        out: list[Message] = []
        for ts, msg in (self._raw_content(t0_s, t1_s) if content is None else content):
            msg.t_capture_ns = int(t0_ns + (ts - t0_s) / span_s * (t1_ns - t0_ns))
            out.append(msg)
        out.sort(key=lambda m: m.t_capture_ns)
        return out

    def _raw_content(self, t0_s: float, t1_s: float) -> list[tuple[float, Message]]:
        """(synthetic time, frame with t_capture_ns 0) of every raw frame in (t0_s, t1_s], in generation order."""
        out: list[tuple[float, Message]] = []
        rig = self.cfg.rig
        rng = np.random.default_rng([self.cfg.seed, self.tick, 1])  # one generator for this tick's raw frames
        sign = 1.0 if self.side == "right" else -1.0
        thumb1 = HAND_JOINTS.index("HandThumb1")
        for rate, kind in ((TACTILE_RATE_HZ, "tactile"), (MOCAP_RATE_HZ, "mocap")):
            k = math.floor(t0_s * rate) + 1
            while k / rate <= t1_s:
                ts = k / rate
                index, tau = self.episode_at(ts)
                ep = self._episode if self._episode and self._episode.index == index else self._make_episode(index)
                if kind == "tactile":
                    h = ep.force(tau)
                    h = np.where(h > 0, h + rng.normal(0.0, 0.03, NUM_NODES) * np.sqrt(h), 0.0).clip(0.0, 25.0)
                    counts = np.round(h / NOMINAL_FULL_SCALE_N * 65535.0).clip(0, 65535).astype(np.float32)
                    out.append((ts, RawTactileFrame(rig, 0, 0, 0x0001, self._board_seq, counts,
                                                    np.minimum(counts / 65535.0 * NOMINAL_FULL_SCALE_N, 30.0))))
                    self._board_seq = (self._board_seq + 1) & 0xFFFF
                else:
                    theta = ep.angle(tau) + rng.normal(0.0, 0.004, NUM_NODES).astype(np.float32)
                    joint_theta = np.zeros(len(HAND_JOINTS), np.float32)  # (20,)
                    joint_theta[NODE_JOINT_INDEX] = theta
                    rot = np.zeros((len(HAND_JOINTS), 3), np.float32)  # (20, 3) Y X Z degrees
                    rot[:, 2] = sign * np.degrees(joint_theta)  # flexion about Z (edge/glove/bvh.py convention)
                    rot[thumb1] = (sign * np.degrees(joint_theta[thumb1]), 0.0, 0.0)  # abduction about Y
                    out.append((ts, RawMocapFrame(rig, 0, 0, self.side, self._frame_index, "synthetic", rot,
                                                  np.clip(joint_theta, -math.pi, math.pi))))
                    self._frame_index += 1
                k += 1
        return out

    def _wants_raw(self) -> bool:
        return self.cfg.raw and self.tick > 0 and self._t_prev_ns is not None

    def prepare(self) -> None:
        """Compute the next tick's sample and raw frames now (they do not depend on the wall clock)."""
        if self._prepared is not None and self._prepared[0] == self.tick:
            return
        t_s = self.tick / self.cfg.rate_hz
        state = self.state(t_s)
        raw = self._raw_content((self.tick - 1) / self.cfg.rate_hz, t_s) if self._wants_raw() else None
        self._prepared = (self.tick, state, raw, self._sample(0, *state[2:]))

    def _sample(self, t_capture_ns: int, theta: np.ndarray, theta_dot: np.ndarray, h: np.ndarray) -> GloveSample:
        return GloveSample(self.cfg.rig, 0, t_capture_ns, self.side, self.skeleton.id, self.skeleton.bone_length_m,
                           theta, np.clip(theta_dot, -100.0, 100.0), h, np.ones(NUM_NODES, bool))

    def step(self, t_capture_ns: int) -> list[Message]:
        t_s = self.tick / self.cfg.rate_hz
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared[0] == self.tick:
            _, (ep, tau, *_), raw, sample = prepared
            sample.t_capture_ns = t_capture_ns
        else:
            (ep, tau, theta, theta_dot, h), raw = self.state(t_s), None
            sample = self._sample(t_capture_ns, theta, theta_dot, h)
        out = self._events(ep, tau, t_capture_ns)
        if self._wants_raw() and self._t_prev_ns is not None:  # _wants_raw() checks it too; said for mypy
            out = self._raw((self.tick - 1) / self.cfg.rate_hz, t_s, self._t_prev_ns, t_capture_ns, raw) + out
        out.append(sample)
        self._t_prev_ns = t_capture_ns
        self.tick += 1
        return out
