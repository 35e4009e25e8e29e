"""The graph shift operator of the hand graph (paper §III-C eq. 2; the graph: protocol.topology).

    python -c "from inference.graph import shift_operator; S = shift_operator(); print(S.shape, S.sum(1).round(2))"

S = D^-1/2 A D^-1/2 over protocol.topology.adjacency(), symmetric normalised.

Self loops: **none by default**. Each graph layer is Σ_{k<K} S^k X W_k, and the
k = 0 term (S^0 = I) already carries every node's own features with a weight
of its own, so adding I to A would only blur the k ≥ 1 terms with a copy of
the node itself. The paper's formula has no self loops either. With
`self_loops=True` S is built from A + I instead (the Kipf & Welling GCN form),
for experiments; the choice is part of the model config, so a checkpoint
rebuilds with the operator it was trained with.

Properties (tested): S is symmetric, its spectrum lies in [-1, 1], and
sqrt(d) is an eigenvector with eigenvalue 1 (the graph is connected).
"""

from __future__ import annotations

import numpy as np

from protocol.topology import adjacency


def shift_operator(self_loops: bool = False) -> np.ndarray:
    """(25, 25) float32 S = D^-1/2 A D^-1/2, with A + I when self_loops."""
    a = adjacency().astype(np.float64)  # (N, N) 0/1, zero diagonal
    if self_loops:
        a = a + np.eye(a.shape[0])
    d = a.sum(axis=1)  # (N,) degrees; every node has at least one edge
    inv_sqrt = 1.0 / np.sqrt(d)
    return (inv_sqrt[:, None] * a * inv_sqrt[None, :]).astype(np.float32)


def shift_powers(k: int, self_loops: bool = False) -> np.ndarray:
    """(K, 25, 25) float32 stack [S^0 = I, S^1, ..., S^(K-1)]."""
    if k < 1:
        raise ValueError(f"K must be >= 1, got {k}")
    s = shift_operator(self_loops).astype(np.float64)
    out = [np.eye(s.shape[0])]
    for _ in range(1, k):
        out.append(out[-1] @ s)
    return np.stack(out).astype(np.float32)
