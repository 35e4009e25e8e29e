import numpy as np

from inference.graph import shift_operator, shift_powers
from protocol.topology import NODE_INDEX, adjacency


def test_shift_operator_is_symmetric_normalised_without_self_loops():
    s = shift_operator()
    a = adjacency()
    d = a.sum(1)
    assert np.allclose(s, s.T)
    assert np.allclose(np.diag(s), 0.0)  # no self loops by default: S^0 = I carries the node itself
    i, j = NODE_INDEX["Index3"], NODE_INDEX["Index2"]
    assert np.isclose(s[i, j], 1.0 / np.sqrt(d[i] * d[j]))
    assert s[NODE_INDEX["Index3"], NODE_INDEX["Thumb3"]] == 0.0
    eig = np.linalg.eigvalsh(s.astype(np.float64))
    assert eig.min() >= -1 - 1e-6 and eig.max() <= 1 + 1e-6
    v = np.sqrt(d)
    assert np.allclose(s @ v, v, atol=1e-5)  # eigenvalue 1: the graph is connected


def test_self_loops_variant():
    s = shift_operator(self_loops=True)
    d = adjacency().sum(1) + 1
    assert np.allclose(np.diag(s), 1.0 / d)
    assert np.allclose(s, s.T)


def test_powers():
    p = shift_powers(3)
    s = shift_operator()
    assert p.shape == (3, 25, 25)
    assert np.allclose(p[0], np.eye(25)) and np.allclose(p[1], s) and np.allclose(p[2], s @ s, atol=1e-6)
