"""Training from real recordings: synthetic glove -> recorder.writer.SessionWriter MCAP -> glh train / eval."""

import numpy as np
import pytest

from edge.glove.publisher import Stamper, publish_order
from edge.glove.source import GloveConfig, make_source
from inference import evaluate, train as train_mod
from inference.checkpoint import load_checkpoint
from inference.dataset import DatasetError, load_episodes
from recorder import writer



def _record(path, rig, seed, episodes):
    src = make_source(GloveConfig(rig=rig, seed=seed, raw=False, realtime=False))
    stamp = Stamper()
    t0 = 1_700_000_000_000_000_000
    with writer.SessionWriter(path, metadata={"test": "inference"}) as w:
        for k in range(int(episodes * 11 * 15) + 2):
            t = t0 + k * 66_666_667
            for msg in publish_order(src.step(t)):
                key, payload = stamp(msg)
                w.write(key, payload, t + 1_000_000)
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    _record(d / "a.mcap", "reca", 1, 3)
    _record(d / "b.mcap", "recb", 2, 2)
    return d


def test_episodes_from_recordings(recordings):
    eps = load_episodes([recordings], min_len=7)  # the open episode at each file end has 2 samples
    assert len(eps) >= 5
    assert all(e.glove.shape[1:] == (25, 4) and len(e) >= 140 for e in eps)
    assert len({e.key for e in eps}) == len(eps)
    assert np.isfinite(eps[0].glove).all()


def test_train_and_eval_from_recording_dir(recordings, tmp_path, capsys):
    out = tmp_path / "r.pt"
    rc = train_mod.main(["--data", str(recordings), "--out", str(out), "--epochs", "1", "--graph-dim", "8",
                         "--lstm-dim", "16", "--mlp-dim", "32", "--horizon", "2", "--no-progress", "--threads", "1"])
    assert rc == 0, capsys.readouterr().err
    ck = load_checkpoint(out)
    assert {p["path"].rsplit("/", 1)[-1] for p in ck["provenance"]["data"]} == {"a.mcap", "b.mcap"}
    assert evaluate.main(["--checkpoint", str(out), "--data", str(recordings), "--threads", "1"]) == 0
    assert "repeat-last" in capsys.readouterr().out


def test_recording_without_episodes(tmp_path):
    with writer.SessionWriter(tmp_path / "empty.mcap"):
        pass
    with pytest.raises(DatasetError):
        load_episodes([tmp_path])
