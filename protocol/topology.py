"""The 25-node hand graph of the glove (paper §III-B), as data.

    python -c "from protocol.topology import NODE_NAMES, EDGES; print(len(NODE_NAMES), len(EDGES))"

One node per tactile pad. Every node carries the kinematics of one joint of
the Noitom hand hierarchy (`BVH_JOINT`): the 19 finger nodes their own joint,
`Hand` the wrist/carpometacarpal joint, and `Palm1-4` + `InHandThumb` (which
have no joint of their own) the same carpometacarpal joint as `Hand`.

Edges: finger nodes connect only to their neighbours along the finger; the
proximal node of each finger (Thumb1 and the four InHand* nodes) connects to
every palm node; the six palm nodes are fully connected among themselves.
There are no self loops here: the shift operator (inference/graph.py) decides.

Left and right hands share the topology; `pad_position_m` mirrors x for the
left hand (display only).
"""

from __future__ import annotations

from itertools import pairwise
from typing import Literal

import numpy as np

Side = Literal["left", "right"]
SIDES: tuple[Side, ...] = ("left", "right")


def as_side(value: object) -> Side:
    """`value` as a Side (a decoded message's side is a validated str); ValueError for anything else."""
    for s in SIDES:
        if value == s:
            return s
    raise ValueError(f"side {value!r}: expected one of {', '.join(SIDES)}")

#: finger name -> its nodes, distal -> proximal (the palm is a "finger" of its own)
FINGERS: dict[str, tuple[str, ...]] = {
    "thumb": ("Thumb3", "Thumb2", "Thumb1"),
    "index": ("Index3", "Index2", "Index1", "InHandIndex"),
    "middle": ("Middle3", "Middle2", "Middle1", "InHandMiddle"),
    "ring": ("Ring3", "Ring2", "Ring1", "InHandRing"),
    "pinky": ("Pinky3", "Pinky2", "Pinky1", "InHandPinky"),
    "palm": ("Palm1", "Palm2", "Palm3", "Palm4", "InHandThumb", "Hand"),
}

#: the canonical node order of every (25,) array on the wire
NODE_NAMES: tuple[str, ...] = tuple(n for nodes in FINGERS.values() for n in nodes)
NUM_NODES = len(NODE_NAMES)  # 25
NODE_INDEX: dict[str, int] = {n: i for i, n in enumerate(NODE_NAMES)}
FINGER_OF: dict[str, str] = {n: f for f, nodes in FINGERS.items() for n in nodes}

PALM_NODES: tuple[str, ...] = FINGERS["palm"]
#: the proximal node of each finger, the one that joins the palm
PROXIMAL_NODES: tuple[str, ...] = tuple(FINGERS[f][-1] for f in ("thumb", "index", "middle", "ring", "pinky"))


def _edges() -> tuple[tuple[int, int], ...]:
    pairs: set[tuple[int, int]] = set()

    def add(a: str, b: str) -> None:
        i, j = sorted((NODE_INDEX[a], NODE_INDEX[b]))
        pairs.add((i, j))

    for finger, nodes in FINGERS.items():
        if finger == "palm":
            continue
        for a, b in pairwise(nodes):
            add(a, b)
    for i, a in enumerate(PALM_NODES):
        for b in PALM_NODES[i + 1:]:
            add(a, b)
    for proximal in PROXIMAL_NODES:
        for p in PALM_NODES:
            add(proximal, p)
    return tuple(sorted(pairs))


#: undirected edges (i < j) over NODE_NAMES indices
EDGES: tuple[tuple[int, int], ...] = _edges()


def adjacency() -> np.ndarray:
    """(25, 25) symmetric 0/1 adjacency, zero diagonal."""
    a = np.zeros((NUM_NODES, NUM_NODES), dtype=np.float32)
    for i, j in EDGES:
        a[i, j] = a[j, i] = 1.0
    return a


#: the 20 hand joints of the Noitom hierarchy, in broadcast order (wrist first),
#: without the Right/Left prefix of the wrist (`RightHand` -> `Hand`)
HAND_JOINTS: tuple[str, ...] = (
    "Hand",
    "HandThumb1", "HandThumb2", "HandThumb3",
    "InHandIndex", "HandIndex1", "HandIndex2", "HandIndex3",
    "InHandMiddle", "HandMiddle1", "HandMiddle2", "HandMiddle3",
    "InHandRing", "HandRing1", "HandRing2", "HandRing3",
    "InHandPinky", "HandPinky1", "HandPinky2", "HandPinky3",
)
NUM_HAND_JOINTS = len(HAND_JOINTS)  # 20

#: node -> the hand joint whose kinematics it carries
BVH_JOINT: dict[str, str] = {
    **{f"Thumb{k}": f"HandThumb{k}" for k in (1, 2, 3)},
    **{f"{f}{k}": f"Hand{f}{k}" for f in ("Index", "Middle", "Ring", "Pinky") for k in (1, 2, 3)},
    **{f"InHand{f}": f"InHand{f}" for f in ("Index", "Middle", "Ring", "Pinky")},
    **{n: "Hand" for n in PALM_NODES},
}
#: (25,) index into HAND_JOINTS for each node
NODE_JOINT_INDEX: np.ndarray = np.array([HAND_JOINTS.index(BVH_JOINT[n]) for n in NODE_NAMES])
#: nodes bound to a joint of their own (the 19 finger pads + Hand)
JOINT_BOUND_NODES: tuple[str, ...] = tuple(n for n in NODE_NAMES if n not in PALM_NODES[:5])

#: the joint angle of Thumb1 is abduction; every other one is flexion/extension
ABDUCTION_NODES: frozenset[str] = frozenset({"Thumb1"})

# Pad centres for display, right hand, palm side, metres: x toward the thumb,
# y from the wrist toward the fingertips, z out of the palm. An 18.5 cm hand.
_PAD_XY_RIGHT: dict[str, tuple[float, float]] = {
    "Thumb3": (0.082, 0.102), "Thumb2": (0.068, 0.078), "Thumb1": (0.048, 0.050),
    "Index3": (0.030, 0.168), "Index2": (0.029, 0.142), "Index1": (0.027, 0.113), "InHandIndex": (0.025, 0.080),
    "Middle3": (0.008, 0.176), "Middle2": (0.008, 0.149), "Middle1": (0.007, 0.118), "InHandMiddle": (0.006, 0.083),
    "Ring3": (-0.013, 0.168), "Ring2": (-0.012, 0.142), "Ring1": (-0.011, 0.113), "InHandRing": (-0.012, 0.080),
    "Pinky3": (-0.033, 0.148), "Pinky2": (-0.031, 0.127), "Pinky1": (-0.030, 0.104), "InHandPinky": (-0.030, 0.072),
    "Palm1": (0.022, 0.050), "Palm2": (0.004, 0.050), "Palm3": (-0.014, 0.050), "Palm4": (-0.030, 0.035),
    "InHandThumb": (0.035, 0.022), "Hand": (0.000, 0.018),
}


def pad_position_m(side: Side = "right") -> np.ndarray:
    """(25, 3) pad centres in the hand frame for display; the left hand mirrors x."""
    xy = np.array([_PAD_XY_RIGHT[n] for n in NODE_NAMES], dtype=np.float32)
    if side == "left":
        xy[:, 0] *= -1.0
    return np.column_stack([xy, np.zeros(NUM_NODES, dtype=np.float32)])


def finger_slices() -> dict[str, np.ndarray]:
    """finger -> index array into NODE_NAMES (for per-finger summaries)."""
    return {f: np.array([NODE_INDEX[n] for n in nodes]) for f, nodes in FINGERS.items()}
