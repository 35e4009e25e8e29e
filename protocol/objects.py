"""The 20 grasped objects of the paper (Table 1), as data shared by every process.

    python -c "from protocol.objects import OBJECTS, seen; print([o.name for o in seen()])"

Mass, hardness, shape, size, material, elastic modulus and grasp mode are the
paper's Table 1. Hardness is given on the Shore scale the paper measured with
(HA or HC); `rigid` follows the paper (> 90 HA cannot be deformed). Five objects
are *seen* (demonstrations), fifteen *unseen* (evaluation), as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Shape = Literal["cylindrical", "subcylindrical", "spheroidal"]
GraspMode = Literal["side", "top-down"]


@dataclass(frozen=True)
class GraspObject:
    name: str
    mass_g: float
    hardness: str  # as in the paper, e.g. ">90HA", "15HC", "39-50HA"
    shape: Shape
    size_mm: tuple[float, ...]  # (diameter, height) or (diameter,)
    material: str
    modulus_gpa: float
    grasp_mode: GraspMode
    seen: bool

    @property
    def rigid(self) -> bool:
        return self.hardness.startswith(">90")

    @property
    def diameter_m(self) -> float:
        return self.size_mm[0] / 1000.0

    @property
    def mass_kg(self) -> float:
        return self.mass_g / 1000.0


_SEEN = {"bottleS", "nailong", "pitaya", "carambola", "football"}
_ROWS: list[tuple[str, float, str, Shape, tuple[float, ...], str, float, GraspMode]] = [
    ("bottleS", 201.1, ">90HA", "cylindrical", (65, 194), "stainless steel", 196.0, "side"),
    ("nailong", 48.6, "15HC", "subcylindrical", (70, 115), "TPE", 0.204, "side"),
    ("pitaya", 185.5, "32HC", "spheroidal", (83,), "TPE", 0.204, "top-down"),
    ("carambola", 18.7, "39-50HA", "subcylindrical", (66, 103), "MDPE", 0.648, "top-down"),
    ("football", 10.7, "16HC", "spheroidal", (58,), "TPE", 0.204, "top-down"),
    ("pineapple", 26.9, "75-93HA", "subcylindrical", (70, 133), "MDPE", 0.648, "side"),
    ("jar", 49.1, ">90HA", "cylindrical", (68, 118), "PET", 3.25, "side"),
    ("citrus", 167.4, "31HC", "spheroidal", (78,), "TPE", 0.204, "side"),
    ("pomegranate", 133.8, "32HC", "spheroidal", (74,), "TPE", 0.204, "top-down"),
    ("bottleP", 103.9, ">90HA", "cylindrical", (60, 228), "PC", 2.6, "side"),
    ("fishcan", 175.6, ">90HA", "cylindrical", (83, 33), "stainless steel", 196.0, "top-down"),
    ("mustard", 259.5, "66-87HA", "subcylindrical", (72, 155), "HDPE", 0.995, "side"),
    ("chipscan", 194.8, "73-87HA", "cylindrical", (78, 232), "kraft paper", 0.130, "side"),
    ("tennisball", 54.5, "65HA", "spheroidal", (66,), "butyl rubber", 7.77, "top-down"),
    ("frog", 76.0, "14-26HC", "subcylindrical", (109, 81), "TPE", 0.204, "top-down"),
    ("durian", 159.4, "13-20HC", "spheroidal", (97,), "TPE", 0.204, "top-down"),
    ("strawberry", 171.9, "20-23HC", "spheroidal", (69,), "TPE", 0.204, "top-down"),
    ("peach", 8.8, "16HA", "spheroidal", (84,), "MDPE", 0.648, "side"),
    ("star", 20.8, "84-96HA", "subcylindrical", (90, 30), "PLA", 5.92, "top-down"),
    ("psyduck", 56.9, ">90HA", "subcylindrical", (92, 88), "PLA", 5.92, "side"),
]

OBJECTS: dict[str, GraspObject] = {
    name: GraspObject(name, mass, hardness, shape, size, material, modulus, mode, seen=name in _SEEN)
    for name, mass, hardness, shape, size, material, modulus, mode in _ROWS
}


def seen() -> list[GraspObject]:
    return [o for o in OBJECTS.values() if o.seen]


def unseen() -> list[GraspObject]:
    return [o for o in OBJECTS.values() if not o.seen]


def select(spec: str) -> list[GraspObject]:
    """'seen', 'unseen', 'all' or comma-separated names; unknown names raise ValueError listing the known."""
    if spec in ("seen", "unseen", "all"):
        return {"seen": seen, "unseen": unseen, "all": lambda: list(OBJECTS.values())}[spec]()
    names = [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in OBJECTS]
    if unknown or not names:
        raise ValueError(f"unknown object(s) {', '.join(unknown) or spec!r}; known: seen, unseen, all, "
                         + ", ".join(OBJECTS))
    return [OBJECTS[n] for n in names]
