"""Training episodes straight from the synthetic glove (no recorder, no Zenoh), for the inference tests."""

from __future__ import annotations

import numpy as np

from edge.glove.source import GloveConfig, make_source
from inference.dataset import Episode
from protocol.messages import Event, GloveSample

PERIOD_NS = 66_666_667  # 15 Hz


def synthetic_samples(n_ticks: int, seed: int = 0, rig: str = "rig1", objects: str = "seen"):
    """Every message of n_ticks ticks of the synthetic source, in order."""
    src = make_source(GloveConfig(rig=rig, realtime=False, seed=seed, objects=objects, raw=False))
    t0 = 1_700_000_000_000_000_000
    for k in range(n_ticks):
        yield from src.step(t0 + k * PERIOD_NS)


def synthetic_episodes(n_episodes: int, seed: int = 0, objects: str = "seen") -> list[Episode]:
    """n_episodes grasp episodes (start .. stop event) as in-memory Episodes."""
    out: list[Episode] = []
    cur: list[GloveSample] | None = None
    labels: dict[str, str] = {}
    for msg in synthetic_samples(int(n_episodes * 11 * 15) + 2, seed, objects=objects):
        if isinstance(msg, Event):
            if msg.kind == "start":
                cur, labels = [], dict(msg.labels)
            elif msg.kind == "stop" and cur:
                out.append(Episode(
                    glove=np.stack([np.stack([s.bone_length_m, s.angle_rad, s.angular_velocity_rad_s, s.force_n], -1)
                                    for s in cur]),
                    pad_valid=np.stack([s.pad_valid for s in cur]),
                    kinematics_valid=np.array([s.kinematics_valid for s in cur]),
                    t_ns=np.array([s.t_capture_ns for s in cur]), labels=labels, key=f"synthetic-{seed}#{len(out)}"))
                cur = None
        elif isinstance(msg, GloveSample) and cur is not None:
            cur.append(msg)
    return out[:n_episodes]
