"""The shipped checkpoint is better than repeating the last sample, on the validation split it records.

The figures are the ones training measured on its held-out episodes (the checkpoint carries them with
the repeat-last baseline on the same windows), so a re-trained checkpoint that ships worse fails here.
"""

from pathlib import Path

import pytest

import inference
from inference.checkpoint import load_model

SHIPPED = Path(inference.__file__).resolve().parent / "models" / "tk-stgn-sim.pt"


@pytest.fixture(scope="module")
def figures() -> tuple[dict, dict]:
    """(the best epoch's validation metrics, repeat-last's on the same windows)."""
    train = load_model(SHIPPED)[1]["train"]
    assert train["val_episodes"], "the checkpoint records no validation split"
    return train["history"][train["best_epoch"] - 1], train["baseline_val"]


@pytest.mark.parametrize("metric", ["theta_mae_rad.p1", "theta_mae_rad.all"])
def test_angle_beats_repeat_last(figures, metric):
    best, base = figures
    assert best[metric] < 0.8 * base[metric], (metric, best[metric], base[metric])  # shipped: 0.64x, 0.61x


def test_force_on_touching_pads_beats_repeat_last(figures):
    best, base = figures
    assert best["force_mae_n.p1.contact"] < base["force_mae_n.p1.contact"]  # shipped: 0.98x


@pytest.mark.xfail(strict=True, reason="the shipped model's force MAE over all pads is 1.07x repeat-last at the "
                                       "first step (1.04x over the horizon): it does not beat repeat-last on force")
@pytest.mark.parametrize("metric", ["force_mae_n.p1", "force_mae_n.all"])
def test_force_over_all_pads_beats_repeat_last(figures, metric):
    best, base = figures
    assert best[metric] < base[metric], (metric, best[metric], base[metric])
