"""`glh bench grasp`: one attempt per approach kind, determinism, and a tiny end-to-end run from recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from inference.grasp_bench import presets as P
from inference.grasp_bench.cli import build_parser, main
from inference.grasp_bench.runner import AttemptSpec, run_attempt


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An untrained tk-stgn checkpoint (the bench only needs something that loads)."""
    import torch

    from inference.checkpoint import make_checkpoint, save_checkpoint
    from inference.model import TKSTGNConfig, build_model

    torch.manual_seed(0)
    m = build_model(TKSTGNConfig(model="tk-stgn"))
    path = tmp_path_factory.mktemp("ck") / "tk-stgn.pt"
    save_checkpoint(make_checkpoint(m, {"argv": [], "seed": 0}), path)
    return str(path)


def test_help_has_examples(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    out = capsys.readouterr().out
    assert "glh bench grasp --preset table3" in out and "--quick" in out


def test_presets_cover_the_paper():
    assert [c.approach for c in P.preset("table3").cells] == ["human", "tk-stgn", "act", "admittance"]
    assert len(P.preset("table3").objects) == 20
    r = P.preset("robustness")
    assert len(r.cells) == 10 and r.objects == P.TEN
    assert {c.hand for c in P.preset("hands").cells} == set(P.HANDS)
    assert [len(c.train_objects) for c in P.preset("dataset-growth").cells] == [1, 2, 3, 4, 5]
    q = P.preset("table3", quick=True)
    assert q.attempts == 2 and len(q.objects) == 2
    with pytest.raises(ValueError):
        P.resolve_objects("nosuchobject")


def test_robot_attempt_is_deterministic():
    a = run_attempt(AttemptSpec("admittance", "bottleS", attempt=1, setting="invalid-pads"))
    b = run_attempt(AttemptSpec("admittance", "bottleS", attempt=1, setting="invalid-pads"))
    glove = lambda r: [p for k, p, _t in r.encoded if k.endswith("glove/sample")]  # noqa: E731
    assert a.success == b.success and glove(a) == glove(b) and len(glove(a)) == 150


def test_learned_attempt_records_targets_and_commands(checkpoint):
    r = run_attempt(AttemptSpec("tk-stgn", "bottleP", checkpoint=checkpoint, hand="sim"))
    keys = {k.rsplit("/", 1)[-1] for k, _p, _t in r.encoded}
    assert {"sample", "target", "command", "state", "event"} <= keys and not r.error


def test_end_to_end_from_recordings(tmp_path, checkpoint, capsys):
    out = tmp_path / "rep"
    rc = main(["--approach", "human,tk-stgn,admittance", "--objects", "bottleS", "--attempts", "1",
               "--checkpoint", checkpoint, "--jobs", "1", "--out", str(out), "--no-progress", "--max-attempts", "1",
               "--json", str(tmp_path / "g.json")])
    assert rc == 0
    text = capsys.readouterr().out
    assert "FEM-AT" in text and "P-Time" in text and "admittance" in text
    fig = json.loads((tmp_path / "g.json").read_text())
    assert fig["grasp.custom.human.attempts"] == 1.0 and fig["grasp.custom.human.p_time_ms"] is None
    assert fig["grasp.custom.tk-stgn.p_time_ms"] > 0
    assert {p.name for p in out.iterdir()} >= {"report.md", "metrics.json", "per_object_sr.csv", "recordings"}
    assert (out / "recordings" / "tk-stgn.mcap").stat().st_size > 0
    assert (out / "sr_per_object.png").exists() and (out / "key_forces_bottleS.png").exists()


def test_extra_attempts_until_s_successes_serve_the_fems_not_the_sr(tmp_path, capsys):
    """--select 2 with 1 attempt: extra attempts (labelled extra) until 2 successes or --max-attempts in all;
    SR counts the base attempt only, the FEMs take the extra successes; the SR carries a Wilson interval."""
    from recorder import metrics as M

    out = tmp_path / "rep"
    rc = main(["--approach", "human", "--objects", "bottleS", "--attempts", "1", "--select", "2",
               "--max-attempts", "3", "--jobs", "1", "--out", str(out), "--no-progress",
               "--json", str(tmp_path / "g.json")])
    assert rc == 0
    fig = json.loads((tmp_path / "g.json").read_text())
    a = M.attempts_from_recording(out / "recordings" / "human.mcap")
    extra = [x for x in a if x.extra]
    assert fig["grasp.custom.human.attempts"] == 1.0 and fig["grasp.custom.human.extra_attempts"] == len(extra)
    ok = sum(x.success for x in a)
    assert 1 <= len(extra) <= 2 and (ok >= 2 or len(a) == 3)  # stopped at 2 successes, or at the cap
    assert fig["grasp.custom.human.selected_attempts"] == min(ok, 2)
    assert fig["grasp.custom.human.sr_lo_pct"] < fig["grasp.custom.human.sr_pct"] or ok == 0
    assert "[" in capsys.readouterr().out  # the interval is printed


def test_cache_keys_hold_code_version_model_config_and_recipe(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "a.py").write_text("x = 1\n")
    d1 = P.code_digest((str(src),))
    (src / "a.py").write_text("x = 2\n")
    assert P.code_digest((str(src),)) != d1  # an edited source is a new key
    base = P.TrainSpec()
    k = P.checkpoint_path("tk-stgn", tmp_path, P.SEEN, base)
    assert f"-c{P.code_digest(P.DEMO_SOURCES + P.MODEL_SOURCES)}" in k.name and "-m" in k.name
    assert P.checkpoint_path("tk-stgn", tmp_path, P.SEEN, P.TrainSpec(lr=1e-3)) != k  # recipe
    assert P.checkpoint_path("act", tmp_path, P.SEEN, base) != k  # model (and its config)
    assert P.code_digest(P.DEMO_SOURCES) in P.demos_dir(tmp_path, P.SEEN, base).name
    assert build_parser().parse_args(["--no-cache"]).no_cache


def test_preset_quick_trains_what_it_needs_then_reuses_it(tmp_path, capsys):
    """table3 --quick: demonstrations of the seen objects, tk-stgn and act trained on them (the presets'
    recipe), every cell run; a second run finds the checkpoints in the cache and trains nothing."""
    cache = tmp_path / "cache"
    argv = ["--preset", "table3", "--quick", "--jobs", "2", "--out", str(tmp_path / "rep"), "--cache-dir", str(cache),
            "--no-progress", "--json", str(tmp_path / "t3.json")]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "training tk-stgn" in err and "training act" in err
    cks = sorted(p.name for p in cache.glob("*.pt"))
    assert len(cks) == 2 and all("closing-fw3-l1-lr0.0003-aug1" in n for n in cks), cks
    from inference.checkpoint import load_checkpoint

    info = load_checkpoint(cache / cks[0])["train"]
    assert info["config"]["from_phase"] == "closing" and info["config"]["augment"] == 1.0
    fig = json.loads((tmp_path / "t3.json").read_text())
    assert {f"grasp.table3.{a}.attempts" for a in ("human", "tk-stgn", "act", "admittance")} <= set(fig)
    assert main(argv) == 0
    assert "training" not in capsys.readouterr().err


def test_sigterm_stops_the_workers_and_finalises_the_recordings(tmp_path, checkpoint):
    """A run stopped with SIGTERM exits 130, leaves no worker process behind, and its MCAP files are readable."""
    import signal
    import subprocess
    import sys
    import time

    from recorder.read import Recording

    out = tmp_path / "rep"
    p = subprocess.Popen([sys.executable, "-m", "deploy.cli", "bench", "grasp", "--approach", "admittance",
                          "--objects", "all", "--attempts", "15", "--jobs", "2", "--out", str(out), "--no-progress"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rec = out / "recordings" / "admittance.mcap"
    deadline = time.monotonic() + 120
    while not (rec.exists() and rec.stat().st_size > 100_000):  # bounded wait until some attempts are written
        assert p.poll() is None, p.stderr.read()[-2000:]
        assert time.monotonic() < deadline, "no attempt recorded within 120 s"
        time.sleep(0.2)

    def workers(pids=None) -> list[str]:  # the pool's processes (spawn_main), not the resource tracker
        ps = subprocess.run(["ps", "-ww", "-eo", "pid=,ppid=,args="], capture_output=True,
                            text=True).stdout.splitlines()
        rows = [ln.split(None, 2) for ln in ps]
        return [r[0] for r in rows if len(r) == 3 and "spawn_main" in r[2]
                and (r[1] == str(p.pid) if pids is None else r[0] in pids)]

    before = workers()
    try:
        assert len(before) == 2, before
    finally:
        p.send_signal(signal.SIGTERM)
    _out, err = p.communicate(timeout=60)
    assert p.returncode == 130 and "interrupted" in err, err[-2000:]
    assert not workers(before), "workers left running"
    assert Recording(rec).episodes()  # finalised: the index is readable


def test_attempts_vary_deterministically_per_seed_and_attempt():
    """Every attempt draws its own object mass / friction and pad gains from (seed, object, attempt): the
    same attempt twice is the same bytes, the next attempt differs, and the draw stays in the documented
    ranges; --no-variation is the nominal object."""
    from edge.sim.world import AttemptVariation
    from inference.grasp_bench.runner import attempt_variation

    a0, a0b = attempt_variation(AttemptSpec("admittance", "citrus", 0)), attempt_variation(AttemptSpec("admittance",
                                                                                                       "citrus", 0))
    a1 = attempt_variation(AttemptSpec("admittance", "citrus", 1))
    assert a0 == a0b and a0 != a1
    draws = [attempt_variation(AttemptSpec("human", "bottleS", k)) for k in range(50)]
    assert all(abs(d.mass - 1) <= AttemptVariation.MASS_TOL and abs(d.friction - 1) <= AttemptVariation.FRICTION_TOL
               and max(abs(g - 1) for g in d.pad_gain) <= AttemptVariation.GAIN_TOL for d in draws)
    assert np.std([d.mass for d in draws]) > 0.03  # spread over the range, not one value
    assert attempt_variation(AttemptSpec("human", "bottleS", 3, variation=False)) == AttemptVariation()
    r0 = run_attempt(AttemptSpec("admittance", "peach", 0))
    r0b = run_attempt(AttemptSpec("admittance", "peach", 0))
    r1 = run_attempt(AttemptSpec("admittance", "peach", 0, variation=False))  # the same attempt, nominal
    glove = lambda r: [p for k, p, _t in r.encoded if k.endswith("glove/sample")]  # noqa: E731
    assert glove(r0) == glove(r0b) and glove(r0) != glove(r1)
