import numpy as np
import pytest

from inference.dataset import (DatasetError, Episode, grasp_steady, load_episodes, make_windows,
                               normalisation_stats, save_npz, split_episodes, steady_labels)


def test_steady_labels_follow_s_time_rule():
    t = np.arange(100)
    ramp = np.clip(t / 50.0, 0, 1) * 10.0  # rises to 10 N at t=50, then holds
    f = np.stack([ramp, np.zeros(100)], axis=1)  # (T, 2): an untouched pad is steady throughout
    b = steady_labels(f)
    first = np.argmax(b[:, 0])
    assert abs(ramp[first] - 10.0) <= 0.5 and abs(ramp[first - 1] - 10.0) > 0.5  # within ±5 % of the 10 N range
    assert b[first:, 0].all() and not b[:first, 0].any()
    assert b[:, 1].all()
    assert grasp_steady(np.array([[1] * 8 + [0] * 2, [1] * 9 + [0]])).tolist() == [False, True]


def test_event_marks_override(episodes):
    e = episodes[0]
    e2 = Episode(e.glove, e.pad_valid, e.kinematics_valid, e.t_ns, steady_marks=[(int(e.t_ns[10]), True)])
    b = e2.steady()
    assert b[10:].all() and not b[:10].all()


def test_windows_never_touch_unusable_samples(episodes):
    e = episodes[0]
    g = e.glove.copy()
    g[50, 3, 1] = np.nan
    kin = e.kinematics_valid.copy()
    kin[100] = False
    bad = Episode(g, e.pad_valid, kin, e.t_ns)
    w = make_windows([bad], 4, 3)
    assert np.isfinite(w.x).all() and np.isfinite(w.theta).all()
    full = make_windows([e], 4, 3)
    assert len(w) == len(full) - 7 - 7  # each bad sample removes the M+P windows that touch it


def test_invalid_pads_zeroed_and_masked(episodes):
    e = episodes[1]
    pv = e.pad_valid.copy()
    pv[:, 0] = False
    w = make_windows([Episode(e.glove, pv, e.kinematics_valid, e.t_ns)], 4, 2)
    assert (w.x[..., 0, 3] == 0).all() and not w.force_valid[..., 0].any() and w.force_valid[..., 1].all()


def test_split_by_episode_and_stats_from_train(episodes):
    tr, va = split_episodes(episodes, 0.25, seed=1)
    assert set(tr).isdisjoint(va) and sorted(tr + va) == list(range(len(episodes))) and len(va) == 3
    assert split_episodes(episodes, 0.25, seed=1) == (tr, va)
    w_tr = make_windows([episodes[i] for i in tr], 4, 3)
    stats = normalisation_stats(w_tr)
    assert stats["x_mean"].shape == (25, 4) and stats["dtheta_std"].shape == (3, 25)
    assert np.allclose(stats["x_mean"], w_tr.x.reshape(-1, 25, 4).mean(0), atol=1e-5)
    with pytest.raises(DatasetError, match="at least 2"):
        split_episodes(episodes[:1], 0.2, 0)


def test_npz_round_trip(tmp_path, episodes):
    save_npz(episodes[:2], tmp_path / "x.npz")
    back = load_episodes([tmp_path])
    assert len(back) == 2 and np.array_equal(back[1].glove, episodes[1].glove)
    assert back[0].labels == episodes[0].labels


def test_no_usable_episodes_is_a_clear_error(tmp_path, episodes):
    with pytest.raises(DatasetError, match="no .mcap or .npz"):
        load_episodes([tmp_path])
    e = episodes[0]
    save_npz([Episode(e.glove, e.pad_valid, np.zeros(len(e), bool), e.t_ns)], tmp_path / "nokin.npz")
    with pytest.raises(DatasetError, match="none with at least"):
        load_episodes([tmp_path], min_len=7)
    (tmp_path / "junk.npz").write_bytes(b"not an archive")
    with pytest.raises(DatasetError, match="junk.npz"):
        load_episodes([tmp_path / "junk.npz"])


def test_from_phase_crops_at_the_phase_event(tmp_path, episodes):
    from inference.dataset import crop_episode, phase_start_ns

    e = episodes[0]
    t_mid = int(e.t_ns[len(e) // 2])
    events = [{"kind": "phase", "labels": {"phase": "expanding"}, "t_capture_ns": int(e.t_ns[2])},
              {"kind": "phase", "labels": {"phase": "closing"}, "t_capture_ns": t_mid}]
    assert phase_start_ns(events, "closing") == t_mid
    assert phase_start_ns(events, "lift") is None
    c = crop_episode(e, t_mid)
    assert len(c) == int((e.t_ns >= t_mid).sum()) and c.t_ns[0] == t_mid
    np.testing.assert_array_equal(c.glove, e.glove[e.t_ns >= t_mid])
    with pytest.raises(DatasetError, match="phase"):
        load_episodes([save_npz(episodes, tmp_path / "e.npz")], from_phase="closing")
