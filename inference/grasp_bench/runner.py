"""One grasp attempt on the simulated bench, in-process and lock-step, and a parallel run of many.

    python -c "from inference.grasp_bench.runner import AttemptSpec, run_attempt; r = run_attempt(AttemptSpec('admittance', 'bottleS')); print(r.success, len(r.encoded))"

Human operation is the scripted demonstrator (edge.sim.episode.run_episode)
on the human hand. Every other approach runs the robotic hand of `--hand`
(a SimWorld with that profile's actuation) through the same components as
over Zenoh: the glove on the robot hand (`SimWorld.glove_sample`) -> the last
M samples -> the model predictor (inference.fast) -> a `Target` ->
`HandController.step` (policy `model`, or `admittance`) -> `SimHandDriver`.
The arm follows the demonstrator's schedule (approach 1-1.8 s, lift 10 cm
from 5 s, 10 s episodes); the hand policy runs at 15 Hz from the grasp pose
(1.8 s) on, physics at 400 Hz, the arm at 200 Hz. Success is the
demonstrator's rule: the object rose >= 70 % of the lift and slipped <= 3 cm.
P-Time is measured per command on the wall clock (sample taken -> command
out: window, forward, mapping, safety) and stored as
Command.t_command_ns - t_capture_ns, so it is read back from the recording.

Each attempt is seeded by (seed, object, attempt): every approach meets the
same placements, angles, postures and invalid pads, and the same per-attempt
variation of the object and the glove (edge.sim.world.AttemptVariation: mass
±10 %, friction ±15 %, each pad's gain ±5 %; recorded as the start event's
mass_factor / friction_factor labels; `variation=False`, `--no-variation`: off).
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import os
import sys
import time
from collections import defaultdict, deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from protocol import objects as catalogue

if TYPE_CHECKING:
    from inference.fast import Backend

APPROACHES: tuple[str, ...] = ("human", "tk-stgn", "tk-gcn", "t-gcn", "k-gcn", "act", "admittance")
LEARNED: tuple[str, ...] = ("tk-stgn", "tk-gcn", "t-gcn", "k-gcn", "act")
SETTINGS: tuple[str, ...] = ("baseline", "invalid-pads", "approach-angle", "initial-posture", "placement")
HUMAN_SKELETON = "hand-18.5cm-right"
T0_NS = 1_735_689_600_000_000_000
ATTEMPT_SPACING_NS = 20_000_000_000  # each attempt its own 20 s of capture time in the recording
POLICY_FROM_S = 1.8  # the arm has brought the hand to the grasp pose
GLOVE_HZ = 15.0
#: the steady latch: Target.steady_prob is the mean per-node steady probability, and untouched pads are
#: steady, so an open hand already reads ~0.7; the S-Time rule calls a grasp steady above 0.8
STEADY_ON, STEADY_OFF = 0.85, 0.75
PLACEMENT_JITTER_M = 0.002  # robot attempts: the arm's positioning error (human attempts vary by Variation)


def randomization(setting: str):
    from edge.sim.world import Randomization

    return {"baseline": Randomization(), "invalid-pads": Randomization(invalid_pads=3),
            "approach-angle": Randomization(approach=True), "initial-posture": Randomization(initial_posture=True),
            "placement": Randomization(placement=True)}[setting]


def object_index(name: str) -> int:
    return list(catalogue.OBJECTS).index(name)


@dataclass(frozen=True)
class AttemptSpec:
    approach: str
    object: str
    attempt: int = 0
    seed: int = 0
    setting: str = "baseline"
    hand: str = "inspire-left"
    checkpoint: str = ""  # learned approaches
    cell: str = ""  # which table cell (recording) the attempt belongs to
    number: int = 0  # episode number inside the recording
    backend: Backend = "torch"
    extra: bool = False  # an extra attempt, run only to reach S successes for the FEMs (not counted in SR)
    variation: bool = True  # per-attempt object mass / friction and pad gain (edge.sim.world.AttemptVariation)

    @property
    def episode_seed(self) -> int:
        return object_index(self.object) * 1000 + self.attempt

    @property
    def t0_ns(self) -> int:
        return T0_NS + self.number * ATTEMPT_SPACING_NS

    @property
    def rig(self) -> str:
        return "bench"


@dataclass
class AttemptResult:
    spec: AttemptSpec
    success: bool
    lift_m: float
    slip_m: float
    encoded: list[tuple[str, bytes, int]] = field(default_factory=list)
    error: str = ""
    wall_s: float = 0.0


def _labels(spec: AttemptSpec) -> dict[str, str]:
    return {"approach": spec.approach, "hand": "human" if spec.approach == "human" else spec.hand,
            "setting": spec.setting, "attempt": str(spec.attempt), "seed": str(spec.seed), "cell": spec.cell,
            "extra": str(spec.extra).lower()}


# ---- predictors, cached per worker ------------------------------------------------------------

_PREDICTORS: dict[tuple[str, str], tuple[object, str, int]] = {}


def predictor(path: str, backend: Backend = "torch"):
    """(predictor, model_id, history) for a checkpoint, loaded once per process."""
    key = (path, backend)
    if key not in _PREDICTORS:
        from inference.checkpoint import load_model
        from inference.fast import make_predictor

        model, ck = load_model(path)
        _PREDICTORS[key] = (make_predictor(model, backend, "cpu", threads=1), ck["model_id"], model.cfg.history)
    return _PREDICTORS[key]


def jitter_placement(world, rng: np.random.Generator, jitter_m: float = PLACEMENT_JITTER_M) -> None:
    """The arm's positioning error of a real bench: the object moves ±jitter_m in x and y (uniform).

    A thin adapter over SimWorld's public model/data (SimWorld has no such API): without it every
    baseline attempt of a deterministic policy would be the same attempt."""
    import mujoco

    adr = world.model.jnt_qposadr[mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, "object")]
    world.data.qpos[adr:adr + 2] += rng.uniform(-jitter_m, jitter_m, 2)
    mujoco.mj_forward(world.model, world.data)


def pregrasp_q20(world, profile) -> np.ndarray:
    """(20,) the demonstrator's pre-grasp posture for world's object, within the hand's set-point range."""
    from edge.sim.demonstrator import hand_pregrasp_posture

    return hand_pregrasp_posture(world, profile)


def set_pregrasp_posture(world, profile) -> None:
    """The experimenter's fixed initial posture (paper: the gloved robot hand is "guided to a suitable
    grasping position with the hand's initial posture fixed"): before the policy takes over, the robotic
    hand is put in the demonstrator's pre-grasp posture (fingers extended, thumb opposed: the q_open every
    demonstration passes through at 1.8 s), so the policy starts where the demonstrations' closing starts.
    A posture, not a grasp: nothing closes until the model says so."""
    world.set_posture(pregrasp_q20(world, profile))


# ---- one attempt ------------------------------------------------------------------------------

def attempt_variation(spec: AttemptSpec):
    """The attempt's AttemptVariation: drawn from (seed, object, attempt), the same for every approach."""
    from edge.sim.world import AttemptVariation

    if not spec.variation:
        return AttemptVariation()
    return AttemptVariation.draw(np.random.default_rng([spec.seed, spec.episode_seed, 2]))


def _run_human(spec: AttemptSpec) -> AttemptResult:
    from edge.sim.episode import EpisodeSpec, run_episode
    from protocol import codec
    from protocol.messages import Event

    from edge.sim.world import SimWorld

    world = SimWorld(HUMAN_SKELETON, spec.object)
    var = attempt_variation(spec)
    world.vary(var)
    r = run_episode(EpisodeSpec(spec.object, HUMAN_SKELETON, spec.seed, spec.episode_seed, rig=spec.rig,
                                randomization=randomization(spec.setting), raw=False, t0_ns=spec.t0_ns), world)
    if r.error:
        return AttemptResult(spec, False, 0.0, 0.0, [], r.error)
    out = []
    for m in r.messages:
        if isinstance(m, Event) and m.kind in ("start", "stop"):
            m.episode = spec.number
            m.labels = {**m.labels, **_labels(spec), **var.labels()}
        out.append((codec.key_for(m), codec.encode(m), m.t_capture_ns))
    return AttemptResult(spec, r.success, r.lift_m, r.slip_m, out)


def _run_robot(spec: AttemptSpec) -> AttemptResult:
    from edge.hand.controller import ControllerConfig, HandController
    from edge.hand.driver import DriverConfig
    from edge.hand.profile import load_profile
    from edge.sim.demonstrator import CONTROL_HZ, EPISODE_S, LIFT_DURATION_S, LIFT_START_S, minimum_jerk
    from edge.sim.driver import SimHandDriver
    from edge.sim.episode import DROP_M
    from edge.sim.world import LIFT_M, RETRACT_M, SimulationError, SimWorld
    from inference.dataset import model_input
    from protocol import codec
    from protocol.errors import DriverError
    from protocol.messages import ANGLE_MAX_RAD, FORCE_MAX_N, Command, Event, HandState, Target

    profile = load_profile(spec.hand)
    world = SimWorld(f"hand-18.5cm-{profile.side}", spec.object, spec.hand)
    rng = np.random.default_rng([spec.seed, spec.episode_seed])
    world.reset(rng, randomization(spec.setting))
    var = attempt_variation(spec)
    world.vary(var)
    jitter_placement(world, np.random.default_rng([spec.seed, spec.episode_seed, 1]))
    if not randomization(spec.setting).initial_posture:
        set_pregrasp_posture(world, profile)
    driver = SimHandDriver(profile, DriverConfig(options={"world": world, "lockstep": False}))
    driver.open()
    learned = spec.approach in LEARNED
    ctl = HandController(profile, ControllerConfig(rig=spec.rig, policy="model" if learned else "admittance",
                                                   steady_on=STEADY_ON, steady_off=STEADY_OFF))
    ctl.reset_to(driver.read().position)
    pred, model_id, history = predictor(spec.checkpoint, spec.backend) if learned else (None, "", 1)
    window: deque = deque(maxlen=history)
    seqs: dict[str, int] = defaultdict(int)
    out: list[tuple[str, bytes, int]] = []

    def emit(msg) -> None:
        key = codec.key_for(msg)
        msg.seq = seqs[key]
        seqs[key] += 1
        out.append((key, codec.encode(msg), msg.t_capture_ns))

    def t_ns(t: float) -> int:
        return spec.t0_ns + int(round(t * 1e9))

    obj = world.obj
    emit(Event(spec.rig, 0, t_ns(0.0), "start", spec.number,
               {"object": obj.name, "grasp_mode": obj.grasp_mode, "source": "sim", **_labels(spec), **var.labels()}))
    steps = int(round(1.0 / CONTROL_HZ / world.dt))
    n_control = int(round(EPISODE_S * CONTROL_HZ))
    glove_every = CONTROL_HZ / GLOVE_HZ
    next_glove = 0.0
    z0 = float(world.object_pos()[2])
    in_hand_at_lift = None
    state = None
    took_over = False
    try:
        for k in range(n_control):
            t = k / CONTROL_HZ
            if in_hand_at_lift is None and t >= LIFT_START_S:
                in_hand_at_lift = world.object_in_palm()
                emit(Event(spec.rig, 0, t_ns(t), "phase", spec.number, {"phase": "lift", "object": obj.name}))
            world.set_mount(RETRACT_M * (1.0 - minimum_jerk((t - 1.0) / 0.8)),
                            LIFT_M * minimum_jerk((t - LIFT_START_S) / LIFT_DURATION_S))
            if k >= next_glove:
                next_glove += glove_every
                sample = world.glove_sample(spec.rig, t_ns(t))
                emit(sample)
                t_wall0 = time.perf_counter_ns()
                x = np.stack([sample.bone_length_m, sample.angle_rad, sample.angular_velocity_rad_s,
                              sample.force_n], axis=-1)
                window.append(model_input(x, sample.pad_valid))
                if t >= POLICY_FROM_S and not took_over:  # the grasp stage of the metrics starts here
                    took_over = True
                    emit(Event(spec.rig, 0, t_ns(t), "phase", spec.number, {"phase": "closing", "takeover": "true",
                                                                           "object": obj.name}))
                if t >= POLICY_FROM_S and len(window) == history:
                    target = None
                    if pred is not None:  # a learned approach
                        th, f, b = pred(np.stack(window)[None])
                        prob = float(np.mean(1.0 / (1.0 + np.exp(-b[0].astype(np.float64)))))
                        target = Target(spec.rig, 0, sample.t_capture_ns, 0, model_id,
                                        np.clip(th[0], -ANGLE_MAX_RAD, ANGLE_MAX_RAD).astype(np.float32),
                                        np.clip(f[0], 0.0, FORCE_MAX_N).astype(np.float32), prob)
                    sp, limit, reason = ctl.step(target, sample, state)
                    driver.send(sp, limit)
                    dt_ns = time.perf_counter_ns() - t_wall0
                    if target is not None:
                        target.t_infer_ns = sample.t_capture_ns + dt_ns
                        emit(target)
                    emit(Command(spec.rig, 0, sample.t_capture_ns, sample.t_capture_ns + dt_ns, profile.name,
                                 profile.actuator_names, sp.astype(np.float32), limit.astype(np.float32),
                                 reason=reason[:200]))
                    state = driver.read()
                    emit(HandState(spec.rig, 0, sample.t_capture_ns, sample.t_capture_ns + dt_ns, profile.name,
                                   profile.actuator_names, state.position, state.force_n, state.status,
                                   state.error))
            world.step(steps)
    except (SimulationError, DriverError) as e:
        return AttemptResult(spec, False, 0.0, 0.0, [], str(e))
    lift = float(world.object_pos()[2]) - z0
    slip = float(np.linalg.norm(world.object_in_palm() - in_hand_at_lift))
    success = lift >= 0.7 * LIFT_M and slip <= DROP_M
    emit(Event(spec.rig, 0, t_ns(EPISODE_S), "stop", spec.number,
               {"object": obj.name, "success": str(success).lower(), **_labels(spec)}))
    return AttemptResult(spec, success, lift, slip, out)


def run_attempt(spec: AttemptSpec) -> AttemptResult:
    t0 = time.perf_counter()
    if spec.approach not in APPROACHES:
        raise ValueError(f"approach {spec.approach!r}: use one of {', '.join(APPROACHES)}")
    r = _run_human(spec) if spec.approach == "human" else _run_robot(spec)
    r.wall_s = time.perf_counter() - t0
    return r


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def run_all(todo: Sequence[AttemptSpec], jobs: int, progress: bool = True,
            desc: str = "grasp") -> Iterator[AttemptResult]:
    """Results in spec order; `jobs` > 1 runs worker processes (spawned: torch and MuJoCo start clean)."""
    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="att", desc=desc, disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        if jobs <= 1:
            _init_worker()
            for s in todo:
                r = run_attempt(s)
                bar.update()
                yield r
        else:
            import multiprocessing as mp

            pool = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker)
            try:
                for r in pool.map(run_attempt, todo, chunksize=1):
                    bar.update()
                    yield r
            except BaseException:  # Ctrl-C, SIGTERM, a consumer that stops early: no orphaned workers
                workers = list(getattr(pool, "_processes", {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for w in workers:
                    w.terminate()
                for w in workers:
                    w.join(5)
                raise
            pool.shutdown()
    finally:
        bar.close()


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)))
