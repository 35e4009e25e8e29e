"""The simulated test bench: scene generation, determinism, bad input (small, fast episodes)."""

from __future__ import annotations

import hashlib
import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from edge.glove.skeleton import load_skeleton
from edge.sim.episode import EpisodeSpec, run_episode
from edge.sim.materials import contact_for, shore_a
from edge.sim.scene import build_mjcf, check_skeleton
from edge.sim.world import Randomization, SimulationError, SimWorld
from protocol import codec
from protocol.errors import ConfigError
from protocol.objects import OBJECTS
from protocol.topology import NODE_NAMES


@pytest.mark.parametrize("profile", ["human", "sim", "inspire-right", "ti5-right-no-pinky"])
@pytest.mark.parametrize("skeleton", ["hand-15.5cm-left", "hand-18.5cm-right"])
def test_scene_compiles_with_every_pad(profile, skeleton):
    m = mujoco.MjModel.from_xml_string(build_mjcf(skeleton, "bottleS", profile))
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(m.ngeom)}
    assert sum(n.startswith("pad:") for n in names if n) == 25
    assert m.njnt == 22  # 20 sensed joints + the object's and the arm's free joints


def test_material_mapping_is_monotonic():
    assert shore_a(">90HA") == 90 and shore_a("39-50HA") == 44.5 and shore_a("15HC") == -5
    steel, tpe = contact_for(OBJECTS["bottleS"]), contact_for(OBJECTS["nailong"])
    assert steel.solref[0] < tpe.solref[0] and steel.solimp[2] < tpe.solimp[2]
    assert steel.friction[0] < tpe.friction[0]


def test_same_seed_same_episode_bytes():
    spec = EpisodeSpec("football", seed=3, episode=1, raw=False)
    digests = []
    for _ in range(2):
        r = run_episode(spec)
        digests.append(hashlib.sha256(b"".join(p for _, p, _ in r.encoded())).hexdigest())
    assert digests[0] == digests[1]
    other = run_episode(replace(spec, seed=4))
    assert hashlib.sha256(b"".join(p for _, p, _ in other.encoded())).hexdigest() != digests[0]


def test_episode_messages_decode_and_forces_in_range():
    r = run_episode(EpisodeSpec("bottleS", raw=True, randomization=Randomization(invalid_pads=3)))
    kinds = [m.kind for m in r.messages if type(m).__name__ == "Event"]
    assert kinds[0] == "start" and kinds[-1] == "stop"
    samples = [m for m in r.messages if type(m).__name__ == "GloveSample"]
    assert len(samples) == 150  # 10 s at 15 Hz
    for key, payload, _ in r.encoded()[:50]:
        codec.decode(payload, key)
    forces = np.stack([s.force_n for s in samples])
    assert forces.min() >= 0 and forces.max() <= 25
    assert (~samples[0].pad_valid).sum() == 3 and forces[:, ~samples[0].pad_valid].max() == 0


def test_unknown_object_and_profile_name_the_culprit():
    with pytest.raises(ConfigError, match="unknown object 'teapot'"):
        build_mjcf("hand-18.5cm-right", "teapot")
    with pytest.raises(ConfigError, match="nohand"):
        build_mjcf("hand-18.5cm-right", "bottleS", "nohand")


def test_impossible_skeleton_is_refused(tmp_path):
    sk = load_skeleton("hand-18.5cm-right")
    bones = sk.bone_length_m.copy()
    bones[3] = 0.2  # a 20 cm distal phalanx
    text = "\n".join(['id = "giant"', 'side = "right"', "hand_length_m = 0.185", "[bone_length_m]"] +
                     [f"{n} = {v}" for n, v in zip(NODE_NAMES, bones, strict=True)])
    (tmp_path / "giant.toml").write_text(text)
    with pytest.raises(ConfigError, match="Index3"):
        check_skeleton(load_skeleton(tmp_path / "giant.toml"))


def test_nan_state_raises_and_episode_is_marked_failed():
    w = SimWorld("hand-18.5cm-right", "football")
    w.reset()
    w.data.qvel[:] = math.nan
    with pytest.raises(SimulationError, match="football"):
        w.step(1)

    class Broken(SimWorld):
        def step(self, n: int = 1) -> None:
            raise SimulationError("scene football: physics blew up at t=0.1 s")

    r = run_episode(EpisodeSpec("football", raw=False), world=Broken("hand-18.5cm-right", "football"))
    assert not r.success and r.error and r.messages == []


def test_glh_sim_help_has_examples():
    from edge.sim.cli import build_parser
    text = build_parser().format_help()
    assert "example" in text and "glh sim" in text


def test_glove_sim_source_and_driver():
    from edge.glove.source import GloveConfig, make_source
    from edge.hand.profile import load_profile
    from edge.sim.driver import SimHandDriver
    from protocol.messages import GloveSample

    src = make_source(GloveConfig(source="sim", objects="football", raw=False))
    msgs = [m for i in range(3) for m in src.step(10**18 + i * 66_666_667)]
    assert sum(isinstance(m, GloveSample) for m in msgs) == 3 and msgs[0].kind == "start"
    p = load_profile("inspire-right")
    with SimHandDriver(p) as d:
        d.send(p.closed_position, p.force_ceiling_n)
        state = d.read()
        assert state.position.shape == (6,) and np.isfinite(state.position).all()


@pytest.mark.parametrize("obj", ["bottleS", "carambola"])  # one side grasp, one top-down grasp
def test_scripted_demonstrator_holds_through_the_lift(obj):
    r = run_episode(EpisodeSpec(obj, "hand-18.5cm-right", raw=False))
    assert r.error == "" and r.success, (r.lift_m, r.slip_m)
    assert r.lift_m >= 0.07 and r.slip_m <= 0.03
    assert 0.0 <= r.max_pad_force_n <= 20.0


def test_hand_moves_dynamically_with_the_arm():
    """The hand rides a free body welded to the mocap mount: it has a real velocity on the lift
    (a hand parented to the mocap body is teleported, and friction never drags the object up)."""
    w = SimWorld("hand-18.5cm-right", "bottleS")
    w.reset(retract_m=0.0)
    w.set_mount(0.0, 0.01)
    w.step(20)
    palm = mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_BODY, "palm")
    assert w.data.cvel[palm][3:].any()  # the palm's linear velocity is not identically zero
