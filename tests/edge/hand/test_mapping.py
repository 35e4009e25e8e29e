import numpy as np

from edge.hand.mapping import apply_increment, hybrid_increment, node_force
from protocol.topology import NODE_INDEX


def _g(entries: dict[tuple[int, str], float], c: int = 2) -> np.ndarray:
    g = np.zeros((c, 25))
    for (row, node), v in entries.items():
        g[row, NODE_INDEX[node]] = v
    return g


def test_hand_computed_increment():
    gt = _g({(0, "Index1"): 100.0, (0, "Index2"): 50.0, (1, "Thumb1"): 10.0})
    gh = _g({(0, "Index3"): 2.0, (1, "Thumb3"): 4.0})
    theta, theta_hat = np.zeros(25), np.zeros(25)
    theta_hat[NODE_INDEX["Index1"]] = 0.2  # 100 * 0.2 = 20
    theta[NODE_INDEX["Index2"]] = 0.1  # 50 * -0.1 = -5
    theta_hat[NODE_INDEX["Thumb1"]] = 0.5  # 10 * 0.5 = 5
    h, h_hat = np.zeros(25), np.zeros(25)
    h_hat[NODE_INDEX["Index3"]] = 3.0  # 2 * 3 = 6
    h[NODE_INDEX["Thumb3"]] = 1.0  # 4 * -1 = -4
    c = hybrid_increment(gt, gh, theta_hat, theta, h_hat, h)
    np.testing.assert_allclose(c, [20 - 5 + 6, 5 - 4])


def test_invalid_pads_and_missing_kinematics_contribute_nothing():
    gt = _g({(0, "Index1"): 100.0})
    gh = _g({(0, "Index3"): 2.0})
    th = np.full(25, 0.1)
    hh = np.full(25, 1.0)
    valid = np.ones(25, bool)
    valid[NODE_INDEX["Index3"]] = False
    c = hybrid_increment(gt, gh, th, np.zeros(25), hh, np.zeros(25), valid, kinematics_valid=False)
    np.testing.assert_allclose(c, [0.0, 0.0])


def test_batched_matches_single():
    rng = np.random.default_rng(0)
    gt, gh = rng.normal(size=(3, 25)), rng.normal(size=(3, 25))
    x = rng.normal(size=(4, 4, 25))
    c = hybrid_increment(gt, gh, x[0], x[1], x[2], x[3])
    for i in range(4):
        np.testing.assert_allclose(c[i], hybrid_increment(gt, gh, x[0, i], x[1, i], x[2, i], x[3, i]))


def test_increment_is_step_limited_and_clamped():
    sp = apply_increment(np.array([10.0, 95.0, 50.0]), np.array([-30.0, 30.0, 2.0]), np.array([5.0, 5.0, 5.0]),
                         np.zeros(3), np.full(3, 100.0))
    np.testing.assert_allclose(sp, [5.0, 100.0, 52.0])


def test_node_force_is_the_largest_valid_pad_of_the_actuator():
    gh = _g({(0, "Index3"): 1.0, (0, "Index2"): 1.0, (1, "Thumb3"): 1.0})
    h = np.zeros(25)
    h[NODE_INDEX["Index3"]], h[NODE_INDEX["Index2"]], h[NODE_INDEX["Middle3"]] = 2.0, 3.0, 9.0
    np.testing.assert_allclose(node_force(gh, h), [3.0, 0.0])
