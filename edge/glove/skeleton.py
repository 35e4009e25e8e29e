"""Demonstrator skeleton profiles: the bone length r of every node (TOML).

    python -c "from edge.glove.skeleton import load_skeleton; print(load_skeleton('hand-18.5cm-right'))"

A profile names its id, side and hand length and gives `bone_length_m` for
each of the 25 nodes: the phalanx or metacarpal the pad lies on, and for the
palm pads their distance to the wrist joint. Templates for a 15.5 cm and an
18.5 cm hand, left and right, ship in `edge/glove/skeletons/`; `--skeleton`
takes a template id or a path to a file of your own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.config import read_toml
from protocol.errors import ConfigError
from protocol.messages import BONE_LENGTH_MAX_M
from protocol.topology import NODE_NAMES, NUM_NODES, SIDES

TEMPLATE_DIR = Path(__file__).parent / "skeletons"


@dataclass(frozen=True)
class Skeleton:
    id: str
    side: str
    hand_length_m: float
    bone_length_m: np.ndarray  # (25,) in NODE_NAMES order

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ConfigError(f"skeleton {self.id}: side {self.side!r} is not one of {', '.join(SIDES)}")
        if self.bone_length_m.shape != (NUM_NODES,):
            raise ConfigError(f"skeleton {self.id}: bone_length_m needs {NUM_NODES} values")


def templates() -> list[str]:
    return sorted(p.stem for p in TEMPLATE_DIR.glob("*.toml"))


def default_skeleton_id(side: str = "right") -> str:
    return f"hand-18.5cm-{side}"


def load_skeleton(name_or_path: str | Path) -> Skeleton:
    """Load a template by id or a TOML file by path; ConfigError names the file and the field."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = TEMPLATE_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(f"unknown skeleton {name_or_path!r}; templates: {', '.join(templates())}, "
                              "or give a path to a .toml file")
    data = read_toml(path, "skeleton")

    def need(field: str, kind: type | tuple[type, ...]):
        if field not in data:
            raise ConfigError(f"{path}: missing field {field!r}")
        if not isinstance(data[field], kind) or isinstance(data[field], bool):
            raise ConfigError(f"{path}: {field}: wrong type {type(data[field]).__name__}")
        return data[field]

    sid, side = need("id", str), need("side", str)
    hand_length = float(need("hand_length_m", (int, float)))
    if side not in SIDES:
        raise ConfigError(f"{path}: side: {side!r} is not one of {', '.join(SIDES)}")
    if not 0.05 <= hand_length <= 0.3:
        raise ConfigError(f"{path}: hand_length_m: {hand_length} outside 0.05..0.3 m")
    bones = need("bone_length_m", dict)
    unknown = sorted(set(bones) - set(NODE_NAMES))
    if unknown:
        raise ConfigError(f"{path}: bone_length_m: unknown node(s) {', '.join(unknown)}")
    values = []
    for n in NODE_NAMES:
        if n not in bones:
            raise ConfigError(f"{path}: bone_length_m.{n}: missing")
        v = bones[n]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not 0 < v <= BONE_LENGTH_MAX_M:
            raise ConfigError(f"{path}: bone_length_m.{n}: {v!r} is not a length in (0, {BONE_LENGTH_MAX_M}] m")
        values.append(float(v))
    return Skeleton(sid, side, hand_length, np.array(values, dtype=np.float32))
