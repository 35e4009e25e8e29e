"""Tactile calibration: model, TOML file format and validation, least-squares fit.

    .venv/bin/pytest -q tests/edge/glove/test_calibration.py
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from edge.glove.calibration import Calibration, PadCalibration, fit, load
from protocol.errors import ConfigError
from protocol.messages import FORCE_MAX_N
from protocol.topology import NODE_NAMES, NUM_NODES

FS = 65535.0
WEIGHTS_N = [0.49, 0.98, 1.96, 4.9, 9.8]


def linear_cal(a: float = 50.0, baseline: float = 1000.0, glove_id: int = 3) -> Calibration:
    pads = [PadCalibration(baseline, (a, 0.0)) for _ in range(NUM_NODES)]
    return Calibration(glove_id, "2025-03-04T05:06:07+00:00", "linear", pads)


# ---- model ------------------------------------------------------------------------------

def test_nominal_is_20_newtons_at_full_scale() -> None:
    cal = Calibration.nominal(42)
    assert cal.glove_id == 42 and cal.model == "linear"
    np.testing.assert_allclose(cal.apply(np.full(NUM_NODES, 65535)), 20.0, rtol=1e-6)
    np.testing.assert_allclose(cal.apply(np.full(NUM_NODES, 32768)), 20.0 * 32768 / FS, rtol=1e-6)
    assert not cal.apply(np.zeros(NUM_NODES)).any()


def test_apply_uses_conductance_above_baseline_and_clips() -> None:
    cal = linear_cal(a=50.0, baseline=1000.0)
    raw = np.full(NUM_NODES, 1000.0)
    raw[0] = 1000 + 0.1 * FS  # G - G0 = 0.1 -> 5 N
    raw[1] = 500  # below the baseline: negative force clips to 0
    raw[2] = 65535  # 50 * 0.98 = 49 N -> clipped to FORCE_MAX_N
    f = cal.apply(raw)
    assert f.dtype == np.float32 and f.shape == (NUM_NODES,)
    assert f[0] == pytest.approx(5.0, rel=1e-5)
    assert f[1] == 0.0 and f[2] == FORCE_MAX_N and f[3] == 0.0
    np.testing.assert_allclose(cal.conductance(raw)[0], (1000 + 0.1 * FS) / FS)


def test_poly2_and_disabled_pads() -> None:
    pads = [PadCalibration(0.0, (100.0, 10.0, 0.0)) for _ in range(NUM_NODES)]
    pads[5] = PadCalibration(0.0, (100.0, 10.0, 0.0), enabled=False)
    cal = Calibration(1, "2025-01-01T00:00:00+00:00", "poly2", pads)
    f = cal.apply(np.full(NUM_NODES, 0.2 * FS))
    assert f[0] == pytest.approx(100 * 0.04 + 10 * 0.2, rel=1e-5)
    assert f[5] == 0.0
    assert cal.enabled_mask().sum() == NUM_NODES - 1


def test_wrong_coefficient_count_in_memory_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"pads\[0\]\.coefficients"):
        Calibration(1, "2025-01-01T00:00:00+00:00", "poly2", [PadCalibration(0.0, (1.0, 0.0))] * NUM_NODES)


# ---- file -------------------------------------------------------------------------------

def test_save_load_round_trip(tmp_path: Path) -> None:
    pads = [PadCalibration(1000.0 + i, (40.0 + i / 7, 0.01 * i), enabled=i % 5 != 0, r2=0.99 if i % 5 else None)
            for i in range(NUM_NODES)]
    cal = Calibration(0xBEEF, "2025-03-04T05:06:07+00:00", "linear", pads, notes='bench "A"\nline 2\t\\')
    path = tmp_path / "calib.toml"
    cal.save(path)
    text = path.read_text()
    assert 'name = "Thumb3"' in text and text.count("[[pads]]") == NUM_NODES
    back = load(path)
    assert back == cal
    raw = np.linspace(900, 30000, NUM_NODES)
    np.testing.assert_array_equal(back.apply(raw), cal.apply(raw))
    assert Calibration.load(path) == cal
    assert not list(tmp_path.glob(".*tmp"))  # the atomic write left no temp file


def _write_bad(tmp_path: Path, edit) -> Path:
    """Save a good file, apply `edit` (text -> text), return the path."""
    path = tmp_path / "calib.toml"
    linear_cal().save(path)
    path.write_text(edit(path.read_text()))
    return path


def _pad_block(text: str, i: int) -> tuple[str, str, str]:
    parts = text.split("[[pads]]")
    return "[[pads]]".join(parts[: i + 1]), parts[i + 1], "[[pads]]".join([""] + parts[i + 2:])


def _edit_pad(i: int, old: str, new: str):
    def edit(text: str) -> str:
        head, block, tail = _pad_block(text, i)
        assert old in block
        return head + "[[pads]]" + block.replace(old, new) + tail
    return edit


@pytest.mark.parametrize("edit, expected", [
    (_edit_pad(7, "coefficients = [50.0, 0.0]", "coefficients = [50.0]"),
     "calib.toml: pads[7].coefficients: expected 2 numbers for model 'linear'"),
    (lambda t: t.replace('model = "linear"', 'model = "poly2"'),
     "calib.toml: pads[0].coefficients: expected 3 numbers for model 'poly2'"),
    (lambda t: t.replace('model = "linear"', 'model = "cubic"'), "calib.toml: model: unknown model 'cubic'"),
    (_edit_pad(3, "baseline_counts = 1000.0", "baseline_counts = nan"), "calib.toml: pads[3].baseline_counts"),
    (_edit_pad(2, "coefficients = [50.0, 0.0]", "coefficients = [nan, 0.0]"),
     "calib.toml: pads[2].coefficients: contains NaN"),
    (_edit_pad(4, "coefficients = [50.0, 0.0]", 'coefficients = [50.0, "x"]'), "calib.toml: pads[4].coefficients"),
    (_edit_pad(6, "enabled = true", "enabled = 1"), "calib.toml: pads[6].enabled"),
    (_edit_pad(1, 'name = "Thumb2"', 'name = "Index3"'), "calib.toml: pads[1].name: expected 'Thumb2'"),
    (_edit_pad(9, "enabled = true", "enabled = true\ngain = 2.0"), "calib.toml: pads[9].gain: unknown key"),
    (lambda t: t.rsplit("[[pads]]", 1)[0], "calib.toml: pads: expected 25 pads, got 24"),
    (lambda t: t.replace("glove_id = 3\n", ""), "calib.toml: glove_id: missing"),
    (lambda t: t.replace("glove_id = 3", "glove_id = 70000"), "calib.toml: glove_id"),
    (lambda t: t.replace("glove_id = 3", "glove_id = 3\nglove = 4"), "calib.toml: glove: unknown key"),
    (lambda t: t.replace('created = "', 'created = "yesterday'), "calib.toml: created: not an ISO 8601 time"),
    (lambda t: t.replace("full_scale_counts = 65535.0", "full_scale_counts = -1"), "calib.toml: full_scale_counts"),
    (lambda t: t.replace("model =", "model"), "calib.toml: not valid TOML"),
])
def test_load_errors_name_the_file_and_the_field(tmp_path: Path, edit, expected: str) -> None:
    path = _write_bad(tmp_path, edit)
    with pytest.raises(ConfigError) as e:
        load(path)
    assert str(path).endswith("calib.toml") and expected in str(e.value), str(e.value)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such calibration file"):
        load(tmp_path / "nope.toml")


# ---- fit --------------------------------------------------------------------------------

def _counts_for(forces_by_pad, baseline: np.ndarray) -> np.ndarray:
    """(W, 25) counts from per-pad conductance rises x(F): counts = baseline + FS * x."""
    return baseline + FS * np.stack([forces_by_pad(w) for w in WEIGHTS_N])


def test_fit_recovers_linear_coefficients() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(30.0, 80.0, NUM_NODES)
    baseline = rng.uniform(500.0, 3000.0, NUM_NODES)
    counts = _counts_for(lambda w: w / a, baseline)
    cal = fit(WEIGHTS_N, counts, baseline, "linear", glove_id=11)
    assert cal.glove_id == 11 and cal.model == "linear" and cal.enabled_mask().all()
    got = np.array([p.coefficients for p in cal.pads])
    np.testing.assert_allclose(got[:, 0], a, rtol=1e-9)
    np.testing.assert_allclose(got[:, 1], 0.0, atol=1e-9)
    assert all(p.r2 == pytest.approx(1.0) for p in cal.pads)
    np.testing.assert_allclose([p.baseline_counts for p in cal.pads], baseline)
    np.testing.assert_allclose(cal.apply(counts[2]), WEIGHTS_N[2], rtol=1e-5)


def test_fit_recovers_quadratic_coefficients() -> None:
    rng = np.random.default_rng(1)
    c2 = rng.uniform(20.0, 200.0, NUM_NODES)
    c1 = rng.uniform(30.0, 60.0, NUM_NODES)
    baseline = rng.uniform(500.0, 3000.0, NUM_NODES)
    # invert F = c2 x^2 + c1 x for x >= 0
    counts = _counts_for(lambda w: (-c1 + np.sqrt(c1 ** 2 + 4 * c2 * w)) / (2 * c2), baseline)
    cal = fit(WEIGHTS_N, counts, baseline, "poly2")
    got = np.array([p.coefficients for p in cal.pads])
    np.testing.assert_allclose(got[:, 0], c2, rtol=1e-6)
    np.testing.assert_allclose(got[:, 1], c1, rtol=1e-6)
    np.testing.assert_allclose(got[:, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(cal.apply(counts[4]), WEIGHTS_N[4], rtol=1e-5)


def test_fit_with_noise_is_within_a_few_percent() -> None:
    rng = np.random.default_rng(2)
    a = rng.uniform(30.0, 80.0, NUM_NODES)
    baseline = np.full(NUM_NODES, 1300.0)
    counts = _counts_for(lambda w: w / a, baseline) + rng.normal(0, 2.0, (len(WEIGHTS_N), NUM_NODES))
    cal = fit(WEIGHTS_N, counts, baseline + rng.normal(0, 1.0, NUM_NODES), "linear")
    np.testing.assert_allclose(cal.apply(baseline + FS * 3.0 / a), 3.0, rtol=0.03)
    assert min(p.r2 for p in cal.pads) > 0.999


def test_degenerate_and_unmeasured_pads_are_disabled_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="edge.glove.calibration")
    a = np.full(NUM_NODES, 50.0)
    baseline = np.full(NUM_NODES, 1000.0)
    counts = _counts_for(lambda w: w / a, baseline)
    counts[:, 3] = baseline[3] + np.array([1, 0, 2, 1, 0])  # a dead pad: no response
    counts[:, 4] = baseline[4] - FS * np.array(WEIGHTS_N) / 50  # wired backwards: conductance falls
    counts[:, 5] = np.nan  # not measured
    cal = fit(WEIGHTS_N, counts, baseline, "linear")
    mask = cal.enabled_mask()
    assert mask.tolist() == [i not in (3, 4, 5) for i in range(NUM_NODES)]
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(NODE_NAMES[3] in w and "no response" in w for w in warnings)
    assert any(NODE_NAMES[4] in w for w in warnings)
    assert cal.apply(counts[-1])[[3, 4, 5]].tolist() == [0.0, 0.0, 0.0]
    assert cal.pads[3].r2 is None and not math.isnan(cal.pads[3].baseline_counts)


def test_fit_input_errors() -> None:
    base = np.zeros(NUM_NODES)
    with pytest.raises(ValueError, match="mean_counts"):
        fit([1.0, 2.0], np.zeros((3, NUM_NODES)), base)
    with pytest.raises(ValueError, match="unknown model"):
        fit([1.0], np.zeros((1, NUM_NODES)), base, "cubic")
    with pytest.raises(ValueError, match="at least 2 distinct weights"):
        fit([1.0], np.zeros((1, NUM_NODES)), base, "poly2")
    with pytest.raises(ValueError, match="positive"):
        fit([-1.0], np.zeros((1, NUM_NODES)), base)
