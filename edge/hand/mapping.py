"""Force-position hybrid mapping (paper §III-D): c = Γθ (θ̂ - θ) + Γh (ĥ - h).

    python -c "from edge.hand.mapping import demo; demo()"

Pure, vectorised functions; any leading batch dimensions broadcast. Γθ and Γh
are the profile's (C, 25) sparse matrices (set-point units per rad and per N).
For position-controlled actuators c is an increment on the set-point; it is
limited to ±max_step per control period and the set-point to [lo, hi].
Pads flagged invalid contribute no force error; a sample without kinematics
contributes no angle error (a dead sensor never moves the hand).
"""

from __future__ import annotations

import numpy as np

from protocol.topology import NUM_NODES


def hybrid_increment(gamma_theta: np.ndarray, gamma_h: np.ndarray,
                     theta_hat: np.ndarray, theta: np.ndarray, h_hat: np.ndarray, h: np.ndarray,
                     pad_valid: np.ndarray | None = None, kinematics_valid: bool | np.ndarray = True) -> np.ndarray:
    """(C,25),(C,25),(...,25)x4 -> (...,C): c = Γθ (θ̂ - θ) + Γh (ĥ - h)."""
    d_theta = np.asarray(theta_hat, np.float64) - np.asarray(theta, np.float64)  # (..., 25)
    d_h = np.asarray(h_hat, np.float64) - np.asarray(h, np.float64)  # (..., 25)
    if d_theta.shape[-1] != NUM_NODES or d_h.shape[-1] != NUM_NODES:
        raise ValueError(f"expected (..., {NUM_NODES}) node arrays, got {d_theta.shape} and {d_h.shape}")
    if pad_valid is not None:
        d_h = np.where(pad_valid, d_h, 0.0)
    d_theta = d_theta * np.asarray(kinematics_valid, np.float64)[..., None]
    return d_theta @ np.asarray(gamma_theta).T + d_h @ np.asarray(gamma_h).T  # (..., C)


def limit_step(increment: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """(...,C) -> (...,C) each increment within ±max_step."""
    return np.clip(increment, -max_step, max_step)


def apply_increment(setpoint: np.ndarray, increment: np.ndarray, max_step: np.ndarray,
                    lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(...,C) set-point + step-limited increment, clamped to [lo, hi] -> (...,C)."""
    return np.clip(setpoint + limit_step(increment, max_step), lo, hi)


def closing_part(increment: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(...,C): the part of each increment that closes the hand (0 where it opens)."""
    return np.where(increment * direction > 0, increment, 0.0)


def node_force(gamma_h: np.ndarray, h: np.ndarray, pad_valid: np.ndarray | None = None) -> np.ndarray:
    """(C,25),(...,25) -> (...,C): the largest valid pad force among each actuator's Γh nodes (N)."""
    h = np.asarray(h, np.float64)
    if pad_valid is not None:
        h = np.where(pad_valid, h, 0.0)
    support = np.asarray(gamma_h) != 0  # (C, 25)
    return np.max(np.where(support, h[..., None, :], 0.0), axis=-1, initial=0.0)


def demo() -> None:
    from edge.hand.profile import load_profile

    p = load_profile("inspire-right")
    theta = np.zeros(NUM_NODES)
    theta_hat = np.full(NUM_NODES, 0.05)  # every joint predicted 0.05 rad more flexed
    h = np.zeros(NUM_NODES)
    c = hybrid_increment(p.gamma_theta, p.gamma_h, theta_hat, theta, h + 0.5, h)
    sp = apply_increment(p.open_position, c, p.max_step, p.lo, p.hi)
    for name, ci, si in zip(p.actuator_names, c, sp, strict=True):
        print(f"{name:<16} c = {ci:+8.2f}  set-point -> {si:7.1f}")
