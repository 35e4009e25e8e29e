"""The inference service: per-rig windows (unit) and two rigs over real Zenoh sessions on loopback."""

import threading
import time
from collections import defaultdict
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np
import zenoh
import pytest
import torch

from edge.glove.source import GloveConfig, make_source
from inference import serve
from inference.checkpoint import load_model
from inference.fast import TorchPredictor
from inference.model import TKSTGNConfig
from inference.serve import InferConfig, WindowBank, make_targets
from inference.train import TrainConfig, train
from protocol import codec, keys
from protocol.messages import GloveSample, Target
from protocol.zenoh_args import open_session, zenoh_args
from tests.helpers import free_port, unique_rig

M = 4


def _samples(rig, n, seed):
    src = make_source(GloveConfig(rig=rig, seed=seed, raw=False, realtime=False))
    out = []
    for k in range(n):
        s = [m for m in src.step(1_700_000_000_000_000_000 + k * 66_666_667) if isinstance(m, GloveSample)][0]
        s.seq = k
        out.append(s)
    return out


def test_window_bank_gaps_invalid_and_batching():
    bank = WindowBank(M)
    a, b = _samples("ra", 12, 1), _samples("rb", 12, 2)
    for s in a[:M]:
        bank.push(s)
    for s in b[:M - 1]:
        bank.push(s)
    rigs, x, ts, seqs = bank.take(256)
    assert rigs == ["ra"] and x.shape == (1, M, 25, 4) and ts == [a[M - 1].t_capture_ns] and seqs == [0]
    bank.push(b[M - 1])
    bank.push(a[M])
    rigs, x, _, _ = bank.take(256)
    assert sorted(rigs) == ["ra", "rb"] and x.shape[0] == 2  # both rigs in one batch
    assert not bank.ready.is_set() and bank.take(256)[0] == []
    bank.push(a[M + 2])  # seq gap: the window restarts
    assert bank.stats.gaps == 1 and len(bank.rigs["ra"].samples) == 1
    nan = _samples("rb", M + 1, 2)[M]
    nan.kinematics_valid = False
    bank.push(nan)
    assert bank.stats.rejected == 1 and len(bank.rigs["rb"].samples) == 0


def test_targets_are_valid_wire_messages():
    th = np.full((2, 3, 25), 9.0, np.float32)
    fo = np.full((2, 3, 25), -1.0, np.float32)
    t = make_targets(["ra", "rb"], [0, 5], [1, 2], "tk-stgn-abc", th, fo, np.zeros((2, 25), np.float32))
    assert t[1].seq == 5 and t[0].angle_rad.max() <= np.pi and t[0].force_n.min() == 0.0
    assert codec.decode(codec.encode(t[0]), keys.target("ra"), expect=Target).steady_prob == 0.5


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, episodes):
    out = tmp_path_factory.mktemp("ck") / "tiny.pt"
    train(episodes[:4], TKSTGNConfig(history=M, horizon=3, graph_dim=8, lstm_dim=16, mlp_dim=32),
          TrainConfig(out=str(out), epochs=1, threads=1, progress=False))
    return out


@contextmanager
def serving(checkpoint):
    """`serve.run` on a thread, peered with a listening session that collects every target by rig."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sv = SimpleNamespace(got=defaultdict(list), cond=threading.Condition(), stop=threading.Event(), result=[])

    def on_target(sample):
        t = codec.decode(sample.payload.to_bytes(), str(sample.key_expr), expect=Target)
        with sv.cond:
            sv.got[t.rig].append(t)
            sv.cond.notify_all()

    cfg = InferConfig(checkpoint=str(checkpoint), device="cpu", backend="torch", threads=1, status_every_s=0)
    with open_session(zenoh_args("peer", listen=[ep], no_multicast=True)) as s:
        sv.session = s
        sub = s.declare_subscriber(keys.target("*"), on_target)
        svc = threading.Thread(target=lambda: sv.result.append(
            serve.run(cfg, zenoh_args("peer", connect=[ep], no_multicast=True), sv.stop)), daemon=True)
        svc.start()
        try:
            yield sv
        finally:
            sv.stop.set()
            svc.join(10)
            sub.undeclare()


def test_two_rigs_over_zenoh(checkpoint):
    model, ck = load_model(checkpoint)
    ref = TorchPredictor(model, torch.device("cpu"))
    ra, rb = unique_rig("ia"), unique_rig("ib")
    sa, sb = _samples(ra, 40, 11), _samples(rb, 30, 12)
    with serving(checkpoint) as sv:
        s, got, cond, stop = sv.session, sv.got, sv.cond, sv.stop

        def wait_for(pred, timeout=10.0):
            deadline = time.monotonic() + timeout
            with cond:
                while not pred():
                    left = deadline - time.monotonic()
                    assert left > 0, f"timed out; targets so far: { {r: len(v) for r, v in got.items()} }"
                    cond.wait(left)

        # reliable like the glove's own sample publisher: a loaded machine must not drop the samples we check
        block = zenoh.CongestionControl.BLOCK
        pa = s.declare_publisher(keys.glove_sample(ra), congestion_control=block)
        pb = s.declare_publisher(keys.glove_sample(rb), congestion_control=block)
        # rig A alone until the service answers (its first samples may precede the service's subscription)
        sent_a = 0
        deadline = time.monotonic() + 15
        while not got[ra]:
            assert time.monotonic() < deadline, "service never answered"
            pa.put(codec.encode(sa[sent_a]))
            sent_a += 1
            assert sent_a < 25, "no target after 25 samples"
            stop.wait(1 / 15)
        # a second rig appears; both publish at 15 Hz; rig A skips one seq; rig B sends one bad payload
        gap_at = sent_a + 5
        j = 0
        # until both rigs have sent everything: how many warm-up samples rig A needed depends on the machine
        for i in range(sent_a, max(len(sa), sent_a + 1 + len(sb))):
            if i == gap_at:
                continue
            if i < len(sa):
                pa.put(codec.encode(sa[i]))
            if j < len(sb):
                if j == 20:
                    pb.put(b"\x81\xa6schema\xa3bad")  # does not decode: counted, window reset
                else:
                    pb.put(codec.encode(sb[j]))
                j += 1
            stop.wait(1 / 15)
        wait_for(lambda: any(t.t_capture_ns == sa[39].t_capture_ns for t in got[ra])
                 and any(t.t_capture_ns == sb[29].t_capture_ns for t in got[rb]))
        alive = {str(r.ok.key_expr) for r in s.liveliness().get(keys.alive("*", "infer"), timeout=5) if r.ok}
    assert {keys.alive(ra, "infer"), keys.alive(rb, "infer")} <= alive
    st = sv.result[0]
    assert st.bank.gaps == 1 and st.bank.rejected == 1
    for rig, samples in ((ra, sa), (rb, sb)):
        by_t = {s.t_capture_ns: i for i, s in enumerate(samples)}
        targets = got[rig]
        assert [t.seq for t in targets] == list(range(len(targets)))
        for t in targets:
            assert t.model == ck["model_id"] and t.angle_rad.shape == (3, 25)
            i = by_t[t.t_capture_ns]  # each target descends from one of this rig's own samples
            window = [samples[k] for k in range(i - M + 1, i + 1)]
            x = np.stack([np.stack([w.bone_length_m, w.angle_rad, w.angular_velocity_rad_s, w.force_n], -1)
                          for w in window])[None]
            th, fo, _ = ref(x)
            np.testing.assert_allclose(t.angle_rad, np.clip(th[0], -np.pi, np.pi), atol=1e-5)
            np.testing.assert_allclose(t.force_n, np.clip(fo[0], 0, 30), atol=1e-4)
    # after the gap (and after the bad payload) no target until M fresh samples
    ta = {by for by in (sa_i for sa_i, s in enumerate(sa) if any(t.t_capture_ns == s.t_capture_ns for t in got[ra]))}
    assert not ta & set(range(gap_at, gap_at + M)) and gap_at + M in ta
    tb = {i for i, s in enumerate(sb) if any(t.t_capture_ns == s.t_capture_ns for t in got[rb])}
    assert not tb & set(range(20, 20 + M)) and 20 + M in tb


def test_a_burst_gets_one_target_per_full_window(tmp_path):
    """Samples that arrive while a forward runs are batched into the next one, never coalesced away."""
    from deploy.bench_pipeline import _checkpoint

    ck = _checkpoint(tmp_path / "tk-stgn.pt")  # the default-sized TK-STGN: one eager forward outlasts the burst
    warm, rig = unique_rig("iw"), unique_rig("ib")
    burst = _samples(rig, 60, 5)
    with serving(ck) as sv:
        got, cond = sv.got, sv.cond
        block = zenoh.CongestionControl.BLOCK
        pw = sv.session.declare_publisher(keys.glove_sample(warm), congestion_control=block)
        pb = sv.session.declare_publisher(keys.glove_sample(rig), congestion_control=block)
        deadline = time.monotonic() + 60
        for w in _samples(warm, 200, 4):  # until the service answers: model loaded, routes up
            pw.put(codec.encode(w))
            with cond:
                if cond.wait_for(lambda: got[warm], timeout=0.1):
                    break
            assert time.monotonic() < deadline, "the service never answered"
        assert got[warm], "no target for 200 warm-up samples"
        for b in burst:  # back to back: far faster than one eager forward each
            pb.put(codec.encode(b))
        last = burst[-1].t_capture_ns
        with cond:
            assert cond.wait_for(lambda: any(t.t_capture_ns == last for t in got[rig]), timeout=30), \
                f"no target for the last sample; {len(got[rig])} targets"
    targets = got[rig]
    assert [t.t_capture_ns for t in targets] == [b.t_capture_ns for b in burst[M - 1:]]  # each window, in order
    assert [t.seq for t in targets] == list(range(len(burst) - M + 1))
    st = sv.result[0]
    assert st.bank.gaps == 0 and st.bank.rejected == 0


def test_help_has_examples(capsys):
    with pytest.raises(SystemExit):
        serve.main(["--help"])
    text = capsys.readouterr().out
    assert "example" in text and "glh infer" in text


def test_bad_checkpoint_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "x.pt").write_bytes(b"nope")
    assert serve.main(["--checkpoint", str(tmp_path / "x.pt"), "--no-multicast"]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
