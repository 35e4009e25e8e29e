"""The shipped model's recipe stays alive: `glh sim demos`, then `glh train` with the flags recorded in the
shipped checkpoint (tiny: one epoch on two demonstrations), from a directory outside the repository."""

import subprocess
import sys
from pathlib import Path

import inference
from inference.checkpoint import load_model

SHIPPED = Path(inference.__file__).resolve().parent / "models" / "tk-stgn-sim.pt"
#: the flags that make it this run rather than the recipe; everything else is taken from the shipped argv
OWN = {"--data": 1, "--out": 1, "--epochs": 1, "--threads": 1, "--val-fraction": 1, "--no-progress": 0}


def glh(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def recipe(argv: list[str]) -> dict[str, str | None]:
    """`glh train` flags -> value (None for a switch), without the run-specific ones."""
    assert argv[:2] == ["glh", "train"], argv
    out: dict[str, str | None] = {}
    i = 2
    while i < len(argv):
        flag = argv[i]
        assert flag.startswith("--"), argv
        takes = OWN.get(flag, 0 if i + 1 == len(argv) or argv[i + 1].startswith("--") else 1)
        if flag not in OWN:
            out[flag] = argv[i + 1] if takes else None
        i += 1 + takes
    return out


def test_demos_then_train_with_the_shipped_recipe_rebuild_a_servable_model(tmp_path):
    shipped = recipe(load_model(SHIPPED)[1]["provenance"]["argv"])
    assert {"--from-phase", "--force-weight", "--force-loss", "--augment", "--lr"} <= set(shipped), shipped
    demos = tmp_path / "demos"
    r = glh("sim", "demos", "--objects", "carambola", "--grasps", "2", "--demonstrators", "hand-18.5cm-right",
            "--jobs", "1", "--no-progress", "--no-raw", "--out", str(demos), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    ck = tmp_path / "tk-stgn.pt"
    flags = [x for k, v in shipped.items() for x in ((k,) if v is None else (k, v))]
    r = glh("train", "--data", str(demos), *flags, "--epochs", "1", "--threads", "1", "--no-progress",
            "--val-fraction", "0.5", "--out", str(ck), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    model, meta = load_model(ck)
    assert meta["model_id"].startswith("tk-stgn-")
    assert recipe(meta["provenance"]["argv"]) == shipped  # the recipe is inside the checkpoint, as shipped
