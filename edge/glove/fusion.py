"""Fusion: tactile (>= 200 Hz) and mocap (~70 Hz) aligned to the model rate on the capture clock.

    python -c "from edge.glove.fusion import Fuser; print(Fuser.__doc__)"

At each model tick t (15 Hz by default):
- θ: the latest mocap frame captured at or before t (sample and hold); older than
  `mocap_stale_s` -> kinematics are flagged invalid (the angles hold their last value);
- θ̇: a filtered derivative computed at the mocap rate (finite difference through a
  first-order low-pass with time constant `velocity_tau_s`), sampled like θ;
- h: the mean of the calibrated tactile frames captured in (t - 1/rate, t] (an
  anti-alias box filter); with none in the window, the latest one if younger than
  `tactile_stale_s`; otherwise every pad is flagged invalid and reads 0;
- r: the demonstrator skeleton's bone lengths.
Each node takes the joint that protocol.topology binds it to.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from protocol.messages import ANGULAR_VELOCITY_MAX_RAD_S, FORCE_MAX_N
from protocol.topology import NODE_JOINT_INDEX, NUM_HAND_JOINTS, NUM_NODES


@dataclass
class Fused:
    angle_rad: np.ndarray  # (25,)
    angular_velocity_rad_s: np.ndarray  # (25,)
    force_n: np.ndarray  # (25,)
    kinematics_valid: bool
    tactile_valid: bool


class Fuser:
    """Pure fusion state; feed frames with their capture times, ask for a sample at a tick."""

    def __init__(self, rate_hz: float, mocap_stale_s: float = 0.25, tactile_stale_s: float = 0.1,
                 velocity_tau_s: float = 0.05):
        self.window_ns = int(1e9 / rate_hz)
        self.mocap_stale_ns = int(mocap_stale_s * 1e9)
        self.tactile_stale_ns = int(tactile_stale_s * 1e9)
        self.velocity_tau_s = velocity_tau_s
        self._theta = np.zeros(NUM_HAND_JOINTS, np.float32)  # (20,)
        self._theta_dot = np.zeros(NUM_HAND_JOINTS, np.float32)  # (20,)
        self._t_mocap_ns: int | None = None
        self._tactile: deque[tuple[int, np.ndarray]] = deque()  # (t_ns, (25,) force)

    def add_mocap(self, t_ns: int, joint_angle_rad: np.ndarray) -> None:
        """One mocap frame: (20,) joint angles in HAND_JOINTS order."""
        theta = np.asarray(joint_angle_rad, np.float32)
        if self._t_mocap_ns is not None:
            dt = (t_ns - self._t_mocap_ns) / 1e9
            if dt <= 0:
                return  # out of order or duplicate: keep the newer state
            raw = (theta - self._theta) / dt
            alpha = dt / (self.velocity_tau_s + dt)
            self._theta_dot = (self._theta_dot + alpha * (raw - self._theta_dot)).astype(np.float32)
        self._theta, self._t_mocap_ns = theta, t_ns

    def add_tactile(self, t_ns: int, force_n: np.ndarray) -> None:
        """One calibrated tactile frame: (25,) forces in N."""
        self._tactile.append((t_ns, np.clip(np.asarray(force_n, np.float32), 0.0, FORCE_MAX_N)))

    def sample(self, t_ns: int) -> Fused:
        kin_ok = self._t_mocap_ns is not None and t_ns - self._t_mocap_ns <= self.mocap_stale_ns
        while self._tactile and self._tactile[0][0] <= t_ns - self.window_ns and len(self._tactile) > 1:
            self._tactile.popleft()
        window = [f for t, f in self._tactile if t_ns - self.window_ns < t <= t_ns]
        if window:
            force, tac_ok = np.mean(window, axis=0), True
        elif self._tactile and t_ns - self._tactile[-1][0] <= self.tactile_stale_ns:
            force, tac_ok = self._tactile[-1][1], True
        else:
            force, tac_ok = np.zeros(NUM_NODES, np.float32), False
        theta_dot = self._theta_dot if kin_ok else np.zeros(NUM_HAND_JOINTS, np.float32)
        return Fused(
            angle_rad=np.clip(self._theta[NODE_JOINT_INDEX], -np.pi, np.pi).astype(np.float32),
            angular_velocity_rad_s=np.clip(theta_dot[NODE_JOINT_INDEX], -ANGULAR_VELOCITY_MAX_RAD_S,
                                           ANGULAR_VELOCITY_MAX_RAD_S).astype(np.float32),
            force_n=force.astype(np.float32), kinematics_valid=kin_ok, tactile_valid=tac_ok)
