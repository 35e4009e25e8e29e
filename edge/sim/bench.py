"""`glh bench sim`: the simulator's real-time factor, against the bare physics in the same run.

    glh bench sim --episodes 4 --json sim.json

Measures, on one core: the bare MuJoCo step rate of the scene (baseline: no
controller, no sensors), and full demonstration episodes (demonstrator at
200 Hz, glove sampling, raw tactile frames, encoding). Real-time factor =
simulated seconds / wall seconds. Bounded by --episodes.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from edge.sim.episode import EpisodeSpec, run_episode
from edge.sim.world import SimWorld


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="glh bench sim", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example:\n  glh bench sim --episodes 4 --json sim.json")
    p.add_argument("--episodes", type=int, default=4, help="episodes to time (default: 4)")
    p.add_argument("--object", default="bottleS")
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    n = max(1, min(a.episodes, 100))
    w = SimWorld("hand-18.5cm-right", a.object)
    w.reset()
    steps = 4000
    t = time.perf_counter()
    w.step(steps)
    bare = steps * w.dt / (time.perf_counter() - t)
    rtfs, walls = [], []
    for i in range(n):
        t = time.perf_counter()
        run_episode(EpisodeSpec(a.object, episode=i), world=w)
        wall = time.perf_counter() - t
        walls.append(wall)
        rtfs.append(10.0 / wall)
    fig = {"sim.rtf.median": statistics.median(rtfs), "sim.rtf.min": min(rtfs),
           "sim.baseline.bare_physics_rtf": bare, "sim.episode_wall_s.median": statistics.median(walls),
           "sim.episodes": n}
    print(f"{'figure':<34} {'value':>10}")
    for k, v in fig.items():
        print(f"{k:<34} {v:>10.2f}")
    if a.json:
        a.json.write_text(json.dumps(fig, indent=1))
    return 0
