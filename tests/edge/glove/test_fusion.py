import numpy as np
import pytest

from edge.glove.fusion import Fuser
from protocol.topology import HAND_JOINTS, NODE_INDEX

MS = 1_000_000


def joints(value: float, joint: str = "HandIndex2") -> np.ndarray:
    a = np.zeros(20, np.float32)
    a[HAND_JOINTS.index(joint)] = value
    return a


def test_tactile_is_averaged_over_the_tick_window():
    f = Fuser(rate_hz=10)  # 100 ms window
    for i, level in enumerate([1.0, 2.0, 3.0, 4.0]):  # at 20, 40, 60, 80 ms
        f.add_tactile((i + 1) * 20 * MS, np.full(25, level))
    f.add_tactile(5 * MS, np.full(25, 100.0 / 4))  # older than the window at t=110 ms: ignored
    s = f.sample(110 * MS)
    assert s.tactile_valid and s.force_n[0] == pytest.approx(2.5)


def test_stale_tactile_flags_every_pad_and_reads_zero():
    f = Fuser(rate_hz=15, tactile_stale_s=0.1)
    f.add_tactile(0, np.full(25, 5.0))
    assert f.sample(90 * MS).tactile_valid  # outside the 66 ms window but still fresh: hold
    s = f.sample(200 * MS)
    assert not s.tactile_valid and s.force_n.max() == 0.0


def test_forces_are_clipped_into_the_contract_range():
    f = Fuser(rate_hz=15)
    f.add_tactile(0, np.full(25, -2.0))
    f.add_tactile(1 * MS, np.full(25, 80.0))
    s = f.sample(2 * MS)
    assert 0.0 <= s.force_n.min() and s.force_n.max() <= 30.0


def test_angles_hold_the_latest_frame_and_map_to_nodes():
    f = Fuser(rate_hz=15, mocap_stale_s=0.25)
    assert not f.sample(0).kinematics_valid  # nothing yet
    f.add_mocap(10 * MS, joints(0.4) + joints(0.2, "Hand"))
    s = f.sample(50 * MS)
    assert s.kinematics_valid
    assert s.angle_rad[NODE_INDEX["Index2"]] == pytest.approx(0.4)
    assert s.angle_rad[NODE_INDEX["Palm3"]] == pytest.approx(0.2) == s.angle_rad[NODE_INDEX["Hand"]]
    stale = f.sample(400 * MS)
    assert not stale.kinematics_valid and stale.angular_velocity_rad_s.max() == 0.0


def test_velocity_is_a_filtered_derivative():
    f = Fuser(rate_hz=15, velocity_tau_s=0.05)
    dt = 1 / 70
    for k in range(200):  # a ramp at 2 rad/s sampled at 70 Hz
        f.add_mocap(int(k * dt * 1e9), joints(2.0 * k * dt))
    s = f.sample(int(199 * dt * 1e9))
    assert s.angular_velocity_rad_s[NODE_INDEX["Index2"]] == pytest.approx(2.0, rel=1e-3)
    f.add_mocap(int(199 * dt * 1e9), joints(9.0))  # a duplicate timestamp is ignored, not a spike
    assert f.sample(int(199 * dt * 1e9)).angular_velocity_rad_s[NODE_INDEX["Index2"]] == pytest.approx(2.0, 1e-3)
    f2 = Fuser(rate_hz=15, velocity_tau_s=0.05)
    f2.add_mocap(0, joints(0.0))
    f2.add_mocap(int(dt * 1e9), joints(0.1))  # one step of 7 rad/s: the filter only lets part through
    assert 0 < f2.sample(int(dt * 1e9)).angular_velocity_rad_s[NODE_INDEX["Index2"]] < 7.0 * 0.5
