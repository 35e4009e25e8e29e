"""The 3D hand of the recorder's .rrd and the viewer: forward kinematics from topology, bones and angles.

    python -c "from recorder.hand3d import example; pads, strips = example(); print(pads.shape, [s.shape for s in strips])"

Frame (as `protocol.topology.pad_position_m`): metres, right hand, x toward
the thumb, y from the wrist toward the fingertips, z out of the palm; the
left hand mirrors x. Each finger is a chain rooted near the wrist: the
metacarpal (`InHand*`, or `Thumb1` for the thumb), then the phalanges
proximal -> distal (`*1 *2 *3`, `Thumb2 Thumb3`). Bone k has the length r of
the node whose pad lies on it and bends by the node's θ (flexion toward the
palm, +z; angles accumulate along the chain). `Thumb1` is abduction: it tilts
the whole thumb out of the palm plane toward the fingers. Pads sit at the
middle of their bone; the palm pads and `Hand` carry the wrist kinematics,
so they stay at their layout positions in the hand frame.

Everything is vectorised over a leading batch axis: (N, 25) in, (N, 25, 3)
pads and one (N, L, 3) polyline per finger out, ready for `send_columns`.
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import numpy as np

from protocol.topology import FINGERS, NODE_INDEX, NUM_NODES, PALM_NODES, Side, pad_position_m

#: finger -> its bone chain, proximal -> distal (node names; the pad of each lies on that bone)
CHAINS: dict[str, tuple[str, ...]] = {f: tuple(reversed(n)) for f, n in FINGERS.items() if f != "palm"}
#: where each chain starts (right hand, m): near the wrist, spread like the carpometacarpal joints
ROOTS_M: dict[str, tuple[float, float, float]] = {
    "thumb": (0.020, 0.012, 0.0), "index": (0.016, 0.012, 0.0), "middle": (0.004, 0.012, 0.0),
    "ring": (-0.008, 0.012, 0.0), "pinky": (-0.018, 0.010, 0.0),
}
#: the direction a chain points when every angle is 0: from its root toward its first phalanx pad (layout)
_AIM = {"thumb": "Thumb2", "index": "Index1", "middle": "Middle1", "ring": "Ring1", "pinky": "Pinky1"}
#: thumb abduction tilts the thumb toward this direction (out of the palm, toward the fingers)
_THUMB_TILT = np.array([-0.45, 0.0, 0.89])
WRIST_M = np.zeros(3)
_PALM_IDX = np.array([NODE_INDEX[n] for n in PALM_NODES])
_Z = np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _chain(root: np.ndarray, aim: np.ndarray, bend: np.ndarray, lengths: np.ndarray,
           angles: np.ndarray) -> np.ndarray:
    """Joint positions (N, K+1, 3) of a planar chain: bones along cos φ·aim + sin φ·bend, φ = cumulative θ."""
    phi = np.cumsum(angles, axis=1)  # (N, K)
    seg = lengths[..., None] * (np.cos(phi)[..., None] * aim[:, None, :] + np.sin(phi)[..., None] * bend[:, None, :])
    return np.concatenate([np.broadcast_to(root, (len(angles), 1, 3)), root + np.cumsum(seg, axis=1)], axis=1)


def forward(bone_length_m: np.ndarray, angle_rad: np.ndarray, side: Side = "right"
            ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Pads (N, 25, 3) and one polyline per finger (N, L, 3): wrist -> root -> joints -> tip.

    `bone_length_m` is (25,) or (N, 25); `angle_rad` (N, 25) (or (25,) for one pose).
    """
    angles = np.atleast_2d(np.asarray(angle_rad, np.float64))  # (N, 25)
    n = len(angles)
    lengths = np.broadcast_to(np.asarray(bone_length_m, np.float64), (n, NUM_NODES))  # (N, 25)
    layout = pad_position_m("right").astype(np.float64)  # (25, 3)
    pads = np.broadcast_to(layout, (n, NUM_NODES, 3)).copy()
    strips: list[np.ndarray] = []
    for finger, chain in CHAINS.items():
        idx = np.array([NODE_INDEX[c] for c in chain])
        root = np.array(ROOTS_M[finger])
        aim = _unit(layout[NODE_INDEX[_AIM[finger]]] - root)
        bend_ang = angles[:, idx].copy()
        if finger == "thumb":  # Thumb1: abduction of the whole thumb; only Thumb2/3 flex
            a = angles[:, idx[0]][:, None]
            aim_n = _unit(np.cos(a) * aim + np.sin(a) * _THUMB_TILT)  # (N, 3)
            bend_ang[:, 0] = 0.0
            bend = _unit(np.cross(np.cross(aim_n, _THUMB_TILT), aim_n) + 1e-9)  # in the tilt plane, ⊥ aim
        else:
            aim_n = np.broadcast_to(aim, (n, 3))
            bend = np.broadcast_to(_Z, (n, 3))
        joints = _chain(root, aim_n, bend, lengths[:, idx], bend_ang)  # (N, K+1, 3)
        pads[:, idx] = 0.5 * (joints[:, :-1] + joints[:, 1:])
        strips.append(np.concatenate([np.broadcast_to(WRIST_M, (n, 1, 3)), joints], axis=1))
    pads[:, _PALM_IDX] = layout[_PALM_IDX]
    palm = pads[:, [NODE_INDEX["Hand"], NODE_INDEX["InHandThumb"], NODE_INDEX["Palm1"], NODE_INDEX["Palm2"],
                    NODE_INDEX["Palm3"], NODE_INDEX["Palm4"], NODE_INDEX["Hand"]]]
    strips.append(palm)
    if side == "left":
        pads[..., 0] *= -1.0
        for s in strips:
            s[..., 0] *= -1.0
    return pads.astype(np.float32), [s.astype(np.float32) for s in strips]


def example() -> tuple[np.ndarray, list[np.ndarray]]:
    """One half-closed right hand with the 18.5 cm skeleton's proportions."""
    angles = np.full((1, NUM_NODES), 0.6)
    angles[0, NODE_INDEX["Thumb1"]] = 0.7
    return forward(np.full(NUM_NODES, 0.035), angles)
