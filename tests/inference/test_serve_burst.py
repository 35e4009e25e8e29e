"""`glh infer` under a burst: samples that arrive while a forward runs are batched, never coalesced away."""

import threading
import time

import zenoh

from deploy.bench_pipeline import _checkpoint
from inference import serve
from inference.serve import InferConfig
from protocol import codec, keys
from protocol.messages import Target
from protocol.zenoh_args import open_session, zenoh_args
from tests.helpers import free_port, unique_rig
from tests.inference.test_serve import _samples

M = 4  # the history of the default TK-STGN config (the checkpoint below)


def test_a_burst_gets_one_target_per_full_window(tmp_path):
    ck = _checkpoint(tmp_path / "tk-stgn.pt")
    ep = f"tcp/127.0.0.1:{free_port()}"
    warm, rig = unique_rig("iw"), unique_rig("ib")
    got: dict[str, list[Target]] = {warm: [], rig: []}
    cond = threading.Condition()

    def on_target(sample):
        t = codec.decode(sample.payload.to_bytes(), str(sample.key_expr), expect=Target)
        with cond:
            got[t.rig].append(t)
            cond.notify_all()

    burst = _samples(rig, 60, 5)
    stop, result = threading.Event(), []
    cfg = InferConfig(checkpoint=str(ck), device="cpu", backend="torch", threads=1, status_every_s=0)
    with open_session(zenoh_args("peer", listen=[ep], no_multicast=True)) as s:
        sub = s.declare_subscriber(keys.target("*"), on_target)
        svc = threading.Thread(target=lambda: result.append(
            serve.run(cfg, zenoh_args("peer", connect=[ep], no_multicast=True), stop)), daemon=True)
        svc.start()
        block = zenoh.CongestionControl.BLOCK
        pw = s.declare_publisher(keys.glove_sample(warm), congestion_control=block)
        pb = s.declare_publisher(keys.glove_sample(rig), congestion_control=block)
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
        stop.set()
        svc.join(10)
        sub.undeclare()
    targets = got[rig]
    assert [t.t_capture_ns for t in targets] == [b.t_capture_ns for b in burst[M - 1:]]  # each window, in order
    assert [t.seq for t in targets] == list(range(len(burst) - M + 1))
    st = result[0]
    assert st.bank.gaps == 0 and st.bank.rejected == 0
