"""Grasp metrics (recorder/metrics.py) on small hand-computed examples, and read back from an MCAP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import codec
from protocol.messages import Command, Event, GloveSample
from recorder import metrics as M
from recorder.writer import SessionWriter


def att(obj, ok, force, p=()):
    f = np.asarray(force, np.float64)
    return M.Attempt(obj, ok, np.arange(len(f)) / 15.0, f, np.asarray(p, np.float64))


def test_success_rate():
    a = [att("x", True, [[0.0]]), att("x", False, [[0.0]]), att("y", True, [[0.0]]), att("y", True, [[0.0]])]
    assert M.success_rate(a) == 75.0
    assert M.per_object_sr(a) == {"x": (1, 2), "y": (2, 2)}


def test_fem_at_hand_computed():
    # object A: 2 successes, 2 pads, terminal forces [1, 3] and [3, 3]; a failure that must not count
    # object B: 1 success, terminal [2, 0]
    a = [att("A", True, [[9, 9], [1, 3]]), att("A", True, [[0, 0], [3, 3]]), att("A", False, [[50, 50], [50, 50]]),
         att("B", True, [[0, 0], [2, 0]])]
    sel = M.select_successful(a, s=5)
    aver, std = M.fem_at(sel)
    # A: means (2, 3), stds (1, 0) ; B: means (2, 0), stds (0, 0)
    assert aver == pytest.approx(2 + 3 + 2 + 0)
    assert std == pytest.approx(1.0)


def test_selection_caps_at_s():
    a = [att("A", True, [[float(k)]]) for k in range(7)]
    sel = M.select_successful(a, s=5)
    assert [float(x.terminal_n[0]) for x in sel["A"]] == [0, 1, 2, 3, 4]
    assert len(M.select_successful(a, s=5, seed=1)["A"]) == 5


def test_fem_ke_and_mae_hand_computed():
    # 6 pads, object A: pad means over (attempts, times): pad0 = 4, pad1 = 1, pads 2..5 = 2, 3, 0, 5
    f1 = np.array([[4, 1, 2, 3, 0, 5], [4, 1, 2, 3, 0, 5]], float)
    f2 = np.array([[4, 1, 2, 3, 0, 5], [4, 1, 2, 3, 0, 7]], float)  # pad 5 mean over both: (5+5+5+7)/4 = 5.5
    sel = M.select_successful([att("A", True, f1), att("A", True, f2)])
    assert list(M.key_pads(sel["A"])) == [5, 0, 3, 2, 1]
    assert M.fem_ke(sel) == pytest.approx((5.5 + 4 + 3 + 2 + 1) / 5)
    assert M.fem_mae(sel) == 7.0
    # two objects: the KE is the mean over objects of each rank
    g = np.full((3, 6), 1.0)
    sel2 = M.select_successful([att("A", True, f1), att("B", True, g)])
    assert M.fem_ke(sel2) == pytest.approx(((5 + 4 + 3 + 2 + 1) / 5 + 1.0) / 2)


def test_s_time_hand_computed():
    # 10 pads at 15 Hz: 9 pads ramp 0 -> 10 over samples 0..4 then hold; one pad oscillates until the end
    t = 12
    f = np.zeros((t, 10))
    f[:, :9] = np.minimum(np.arange(t), 5)[:, None] * 2.0  # range 10, end 10: steady (|f-10| <= 0.5) from n=5
    f[:, 9] = np.where(np.arange(t) % 2 == 0, 0.0, 1.0)  # never steady before its last sample
    # at n = 5: 9/10 = 90 % > 80 % steady, and stays so -> 5 / 15 s
    assert M.s_time_s(f) == pytest.approx(5 / 15)
    # 8 of 10 pads steady is not "more than 80 %"
    f2 = f.copy()
    f2[:, 8] = f[:, 9]
    assert M.s_time_s(f2) == pytest.approx((t - 1) / 15)
    # untouched pads count as steady from the start
    assert M.s_time_s(np.zeros((5, 25))) == 0.0


def test_s_time_agrees_with_training_labels():
    from inference.dataset import s_time_s as train_s_time

    rng = np.random.default_rng(0)
    f = np.cumsum(rng.normal(0, 1, (60, 25)), axis=0).clip(0)
    f[40:] = f[40]
    # training labels take the first steady sample; the metric the first after which it stays steady:
    # with a plateau at the end both agree
    assert M.s_time_s(f) == pytest.approx(train_s_time(f))


def test_summarize_and_p_time():
    a = [att("A", True, [[1.0, 0.0], [2.0, 0.0]], p=[1.0, 3.0]), att("A", False, [[0.0, 0.0]], p=[2.0])]
    s = M.summarize(a)
    assert s["sr_pct"] == 50.0 and s["p_time_ms"] == pytest.approx(2.0) and s["n_selected"] == 1
    assert s["fem_at_mean_n"] == 2.0 and s["fem_at_std_n"] == 0.0 and s["fem_mae_n"] == 2.0
    assert math.isnan(M.summarize([att("A", True, [[1.0]])])["p_time_ms"])


def test_from_recording(tmp_path):
    """Two episodes written through SessionWriter -> attempts with forces, success and P-Time."""
    path = tmp_path / "s.mcap"
    t0 = 1_000_000_000_000
    z = np.zeros(25, np.float32)
    with SessionWriter(path) as w:
        seq = {"s": 0, "c": 0, "e": 0}
        for ep, ok in ((0, True), (1, False)):
            base = t0 + ep * 10_000_000_000
            ev = Event("r", seq["e"], base, "start", ep, {"object": "bottleS", "approach": "x"})
            seq["e"] += 1
            w.write(codec.key_for(ev), codec.encode(ev), base)
            for n in range(3):
                t = base + n * 66_666_667
                h = z.copy()
                h[0] = n + 1.0
                valid = np.ones(25, bool)
                valid[1] = False
                h[1] = 7.0  # invalid pad: read as 0
                s = GloveSample("r", seq["s"], t, "right", "hand-18.5cm-right", z + 0.03, z, z, h, valid)
                seq["s"] += 1
                w.write(codec.key_for(s), codec.encode(s), t)
                c = Command("r", seq["c"], t, t + 2_000_000, "sim", ("a",), np.zeros(1, np.float32),
                            np.zeros(1, np.float32))
                seq["c"] += 1
                w.write(codec.key_for(c), codec.encode(c), t + 2_000_000)
            stop = base + 3 * 66_666_667
            ev = Event("r", seq["e"], stop, "stop", ep, {"success": str(ok).lower()})
            seq["e"] += 1
            w.write(codec.key_for(ev), codec.encode(ev), stop)
    a = M.attempts_from_recording(path)
    assert [x.success for x in a] == [True, False] and a[0].object == "bottleS"
    assert a[0].force_n.shape == (3, 25) and a[0].force_n[:, 0].tolist() == [1, 2, 3] and a[0].force_n[:, 1].max() == 0
    assert a[0].p_time_ms.tolist() == pytest.approx([2.0, 2.0, 2.0])
    assert a[0].t_s.tolist() == pytest.approx([0, 1 / 15, 2 / 15], abs=1e-6)
    s = M.summarize(a)
    assert s["sr_pct"] == 50.0 and s["fem_at_mean_n"] == 3.0 and s["fem_mae_n"] == 3.0
    assert len(M.attempts_from_recording(path, where={"approach": "y"})) == 0


def test_s_time_per_paper_from_takeover_to_lift_over_pads_in_contact():
    # 15 Hz, 10 s; 4 pads touched of 25. Takeover at 1.8 s, lift at 5 s. Pads 0-2 ramp 0 -> 6 N from 2 s to
    # 3 s and hold; pad 3 ramps to 4 N by 3.5 s. After the lift everything wobbles (must not count).
    t = np.arange(150) / 15.0
    f = np.zeros((150, 25))
    f[:, :3] = (np.clip((t - 2.0) / 1.0, 0, 1) * 6.0)[:, None]
    f[:, 3] = np.clip((t - 2.0) / 1.5, 0, 1) * 4.0
    f[t >= 5.0, :4] += np.sin(t[t >= 5.0] * 20)[:, None]
    # pads 0-2 steady from the first sample >= 2.95 s (within 0.3 N of 6); pad 3 from ~3.43 s; 3/4 = 75 % is
    # not "more than 80 %", so the grasp is steady when pad 3 is: the first sample with 4 - f <= 0.2
    k3 = int(np.flatnonzero(4.0 - f[:, 3] <= 0.2 + 1e-12)[0])
    assert M.s_time_grasp_s(f, t, 1.8, 5.0) == pytest.approx(t[k3] - 1.8)
    # the legacy rule: from t = 0 over all 25 pads, 21 untouched pads steady from the start -> 0 s here
    assert M.s_time_s(f, t) == 0.0  # 21 of 25 pads (84 %) untouched: "steady" before anything happened
    # nothing touched: no S-Time (not 0)
    assert math.isnan(M.s_time_grasp_s(np.zeros((150, 25)), t))


def test_wilson_interval_and_sr_over_base_attempts_only():
    lo, hi = M.wilson_interval(0, 15)
    assert lo == 0.0 and hi == pytest.approx(20.39, abs=0.01)
    lo, hi = M.wilson_interval(15, 15)
    assert lo == pytest.approx(79.61, abs=0.01) and hi == 100.0
    lo, hi = M.wilson_interval(12, 15)
    assert lo == pytest.approx(54.81, abs=0.01) and hi == pytest.approx(92.95, abs=0.01)
    ok, bad = [[1.0, 0.0], [2.0, 0.0]], [[0.0, 0.0]]
    a = [att("A", True, ok), att("A", False, bad), att("B", False, bad), att("B", False, bad)]
    extra = [att("A", True, ok), att("B", True, [[3.0, 0.0], [5.0, 0.0]])]
    for x in extra:
        x.labels["extra"] = "true"
    s = M.summarize(a + extra, s=2)
    assert s["sr_pct"] == 25.0 and s["attempts"] == 4 and s["extra_attempts"] == 2
    assert M.per_object_sr(a + extra) == {"A": (1, 2), "B": (0, 2)}
    # the FEMs take the extra successes: A 2 of 2, B 1 of 2 (short)
    assert s["n_selected"] == 3 and s["short_objects"] == 1 and M.short_objects(a + extra, 2) == {"B": 1}
    assert s["fem_at_mean_n"] == pytest.approx(2.0 + 5.0) and s["legacy_fem_at_mean_n"] == pytest.approx(2.0)


def test_fems_are_nan_without_successes():
    s = M.summarize([att("A", False, [[1.0]]), att("A", False, [[2.0]])])
    assert s["n_selected"] == 0 and s["sr_pct"] == 0.0
    for k in ("fem_at_mean_n", "fem_at_std_n", "fem_ke_n", "fem_mae_n", "s_time_s"):
        assert math.isnan(s[k]), k
    assert s["legacy_fem_at_mean_n"] == 0.0  # what the old definition printed
