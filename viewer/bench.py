"""`glh bench view`: converting a long recorded session to .rrd, against reading the MCAP alone.

    glh bench view --json view.json

A synthetic session (`viewer.synth`: 15 Hz samples, 200 Hz raw tactile, 70 Hz
raw mocap, targets, commands, events) of --minutes is written with the
recorder's SessionWriter, then timed in the same run: `read_raw` (every
payload out of the MCAP: the floor), `convert` (MCAP -> .rrd through
viewer.convert, send_columns batches) and, with --verify, `rerun rrd verify` of the result.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rerun as rr

from recorder.read import Recording
from recorder.rrd import APPLICATION_ID
from viewer.blueprint import blueprint
from viewer.cli import _rerun_exe
from viewer.convert import convert
from viewer.synth import write_session


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="glh bench view", description=__doc__.split("\n\n")[2],
                                epilog="example:\n  glh bench view --minutes 10 --json view.json",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=10.0, help="session length (default: %(default)s)")
    p.add_argument("--verify", action="store_true",
                   help="also run `rerun rrd verify` on the result (~2 min for 10 min)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the figures as flat JSON")
    a = p.parse_args(argv)
    if not a.minutes > 0:
        print(f"glh bench view: --minutes {a.minutes:g}: must be positive", file=sys.stderr)
        return 2
    tag = f"{a.minutes:g}min"
    out: dict[str, float | int | bool] = {}
    with tempfile.TemporaryDirectory(prefix="glh-bench-view-") as d:
        mcap, rrd = Path(d) / "bench.mcap", Path(d) / "bench.rrd"
        t = time.perf_counter()
        counts = write_session(mcap, duration_s=a.minutes * 60.0, rig="bench")
        out[f"view.write_{tag}.s"] = time.perf_counter() - t
        out[f"view.messages_{tag}.count"] = sum(counts.values())
        t = time.perf_counter()
        n = sum(1 for _ in Recording(mcap).raw_messages("**"))
        out[f"view.read_raw_{tag}.s"] = time.perf_counter() - t
        t = time.perf_counter()
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.save(str(rrd))
        conv = convert(Recording(mcap), rec)
        rec.send_blueprint(blueprint(sorted(conv.stats.rigs)))
        rec.flush()
        rec.disconnect()
        out[f"view.convert_{tag}.s"] = time.perf_counter() - t
        out[f"view.convert_{tag}.msg_per_s"] = n / out[f"view.convert_{tag}.s"]
        out[f"view.rrd_{tag}.mb"] = rrd.stat().st_size / 1e6
        if a.verify:
            verify = subprocess.run([_rerun_exe(), "rrd", "verify", str(rrd)], capture_output=True, text=True)
            out[f"view.rrd_{tag}.verified"] = verify.returncode == 0
    width = max(map(len, out))
    for k, v in out.items():
        print(f"{k:{width}}  {v:.3f}" if isinstance(v, float) else f"{k:{width}}  {v}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0 if out.get(f"view.rrd_{tag}.verified", True) else 1


if __name__ == "__main__":
    raise SystemExit(main())
