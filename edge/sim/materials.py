"""Object material -> MuJoCo contact parameters (solref, solimp, friction), documented in one place.

    python -m edge.sim.materials        # prints the mapping for the 20 objects of paper Table 1

The paper gives each object a Shore hardness (HA, or HC for the soft ones —
the paper measures below 10 HA with the C durometer, so its "HC" is the
softer, Asker-C-like scale) and an elastic modulus. MuJoCo contacts are soft
constraints; we map:

* **Hardness -> softness s in [0, 1]** (0 = rigid). HA values are used as they
  are; an HC value is first brought onto the A scale with A ≈ C − 20 (Asker C
  reads about 20 points above Shore A in the soft range). A range ("39-50HA")
  uses its mean; ">90HA" is rigid (paper: cannot be deformed). Then
  s = 1 − clip(A / 90, 0, 1).
* **Softness -> solref time constant** τ = 0.005 + 0.025·s s (dampratio 1):
  stiff contacts settle in 5 ms (two physics steps, MuJoCo's stability floor),
  the softest in 30 ms, which reads as a few millimetres of squish at grip forces.
* **Softness -> solimp**: (d0, dwidth, width) = (0.95 − 0.15·s, 0.99, 0.001 + 0.009·s)
  with midpoint 0.5, power 2: a soft object yields over up to 1 cm of
  penetration, a rigid one over 1 mm.
* **Modulus -> sliding friction** μ = clip(1.0 − 0.18·(log10 E[GPa] + 0.9), 0.4, 1.0):
  rubbery, low-modulus surfaces (TPE, kraft paper) grip (μ ≈ 0.95), plastics sit
  near 0.7–0.85, stainless steel is slippery (μ ≈ 0.42). Hand geoms use
  `HAND_FRICTION` (below every object's μ) and MuJoCo takes the max of the two
  geoms, so the object's μ governs each hand contact. Torsional and rolling
  friction: 0.005·μ and 0.0001.

A flex (deformable) body for the softest objects is not used: the soft
`solref`/`solimp` reproduces the grip-force behaviour and keeps the bench
faster than real time.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from protocol.objects import OBJECTS, GraspObject

HAND_FRICTION = 0.3
TABLE_FRICTION = 0.6


@dataclass(frozen=True)
class Contact:
    softness: float  # 0 rigid .. 1 softest
    solref: tuple[float, float]  # (timeconst s, dampratio)
    solimp: tuple[float, float, float, float, float]  # (d0, dwidth, width m, midpoint, power)
    friction: tuple[float, float, float]  # (sliding, torsional, rolling)

    def mjcf(self) -> str:
        """The geom attributes, for the scene builder."""
        f = " ".join(f"{v:.6g}" for v in self.friction)
        return (f'solref="{self.solref[0]:.6g} {self.solref[1]:.6g}" '
                f'solimp="{" ".join(f"{v:.6g}" for v in self.solimp)}" friction="{f}"')


def shore_a(hardness: str) -> float:
    """Equivalent Shore A of a Table 1 hardness string (">90HA" -> 90, "15HC" -> -5, "39-50HA" -> 44.5)."""
    m = re.fullmatch(r"\s*(>)?\s*(\d+(?:\.\d+)?)(?:\s*-\s*(\d+(?:\.\d+)?))?\s*H([AC])\s*", hardness)
    if not m:
        raise ValueError(f"hardness {hardness!r}: expected e.g. '>90HA', '15HC' or '39-50HA'")
    lo = float(m.group(2))
    value = (lo + float(m.group(3))) / 2 if m.group(3) else lo
    return value if m.group(4) == "A" else value - 20.0


def softness(obj: GraspObject) -> float:
    if obj.rigid:
        return 0.0
    return 1.0 - min(max(shore_a(obj.hardness) / 90.0, 0.0), 1.0)


def friction(modulus_gpa: float) -> float:
    return min(max(1.0 - 0.18 * (math.log10(modulus_gpa) + 0.9), 0.4), 1.0)


def contact_for(obj: GraspObject) -> Contact:
    s = softness(obj)
    mu = friction(obj.modulus_gpa)
    return Contact(
        softness=s,
        solref=(0.005 + 0.025 * s, 1.0),
        solimp=(0.95 - 0.15 * s, 0.99, 0.001 + 0.009 * s, 0.5, 2.0),
        friction=(mu, 0.005 * mu, 0.0001),
    )


if __name__ == "__main__":
    print(f"{'object':<12} {'hardness':>9} {'E GPa':>7} {'soft':>5} {'tau s':>6} {'width m':>8} {'mu':>5}")
    for o in OBJECTS.values():
        c = contact_for(o)
        print(f"{o.name:<12} {o.hardness:>9} {o.modulus_gpa:>7.3g} {c.softness:>5.2f} {c.solref[0]:>6.3f} "
              f"{c.solimp[2]:>8.4f} {c.friction[0]:>5.2f}")
