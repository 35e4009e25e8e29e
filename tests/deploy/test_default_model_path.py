"""The shipped model's recipe stays alive: `glh sim demos` then `glh train --from-phase closing … --augment 1`, tiny."""

import subprocess
import sys

from inference.checkpoint import load_model


def glh(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_demos_then_train_rebuild_a_servable_model(tmp_path):
    demos = tmp_path / "demos"
    r = glh("sim", "demos", "--objects", "carambola", "--grasps", "2", "--demonstrators", "hand-18.5cm-right",
            "--jobs", "1", "--no-progress", "--no-raw", "--out", str(demos))
    assert r.returncode == 0, r.stderr[-2000:]
    ck = tmp_path / "tk-stgn.pt"
    r = glh("train", "--data", str(demos), "--model", "tk-stgn", "--from-phase", "closing", "--force-weight", "3",
            "--force-loss", "l1", "--augment", "1", "--lr", "3e-4", "--epochs", "1", "--threads", "1",
            "--no-progress", "--val-fraction", "0.5", "--out", str(ck))
    assert r.returncode == 0, r.stderr[-2000:]
    model, meta = load_model(ck)
    assert meta["model_id"].startswith("tk-stgn-")
    argv = meta["provenance"]["argv"]
    assert "--from-phase" in argv and "--augment" in argv  # the recipe is inside the checkpoint
    shipped = load_model("inference/models/tk-stgn-sim.pt")[1]["provenance"]["argv"]
    for flag in ("--from-phase", "--force-weight", "--force-loss", "--augment", "--lr"):  # the same recipe as shipped
        assert argv[argv.index(flag) + 1] == shipped[shipped.index(flag) + 1], flag
