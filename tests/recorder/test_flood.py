"""A garbage flood against a real `glh record` over Zenoh on loopback (deploy.flood, shortened): bounded memory,
reliable legit traffic lossless, counters that add up, SIGTERM exit within 2 s with the files finalised."""

from __future__ import annotations

from pathlib import Path

from deploy.flood import run

QUEUE_MB = 16.0


def test_flood_is_bounded_lossless_for_reliable_traffic_and_stops_fast(tmp_path: Path) -> None:
    r = run(duration_s=4.0, queue_mb=QUEUE_MB, flooders=1, rrd=True, out_dir=tmp_path, progress=False)
    print(r)
    assert r["exit_code"] == 0 and r["mcap_complete"], r["recorder_last_line"]
    assert float(r["exit_after_sigterm_s"]) <= 2.0
    # the legit 15 Hz reliable stream: every sample, contiguous seq, despite the flood on its own rig
    assert r["legit_sent_msgs"] >= 45 and r["legit_recorded_msgs"] == r["legit_sent_msgs"] and r["legit_contiguous"]
    # BLOCK garbage is delivered by Zenoh: each one is stored flagged or shed, nothing vanishes
    sent_block = int(r["flood_block_sent_msgs"])
    assert sent_block > 10_000, "the flooder did not flood"
    assert int(r["block_stored_flagged_msgs"]) + int(r["block_shed_msgs"]) == sent_block
    # DROP garbage may be dropped by Zenoh on the way, never over-counted
    assert int(r["drop_stored_flagged_msgs"]) + int(r["drop_shed_msgs"]) <= int(r["flood_drop_sent_msgs"])
    # memory: the queue stays within its bound, the process within baseline + 3 x bound + 64 MB
    assert float(r["peak_queue_mb"]) <= QUEUE_MB
    assert float(r["rss_peak_mb"]) <= float(r["rss_before_mb"]) + 3 * QUEUE_MB + 64, r["rss_timeline_mb"]
    assert r["unwritten_msgs"] == 0


def test_inbox_overflow_policy() -> None:
    """Below half the bound everything is queued; above, best-effort and malformed are shed (counted); a valid
    reliable message waits for room at the full bound and gets in once the writer pops."""
    import threading

    from protocol import codec
    from protocol.messages import GloveSample
    from recorder.service import ENTRY_OVERHEAD, Inbox

    good = codec.encode(GloveSample.example("r1"))
    cost = len(good) + ENTRY_OVERHEAD
    box = Inbox(max_bytes=10 * cost)
    key = "glh/r1/glove/sample"
    garbage = b"\xc1" * len(good)
    for _ in range(5):  # up to half: all in, whatever they are
        assert box.put(key, garbage, 0, None, reliable=False)
    assert box.put(key, good, 0, None, reliable=False) is False  # best effort over half: shed
    assert box.put(key, garbage, 0, None, reliable=True) is False  # malformed over half: shed, even reliable
    for _ in range(5):
        assert box.put(key, good, 0, None, reliable=True)  # valid reliable: queued up to the bound
    assert box.shed == 2 and box.shed_by_key == {key: 2}
    done = threading.Event()
    t = threading.Thread(target=lambda: (box.put(key, good, 0, None, reliable=True), done.set()), daemon=True)
    t.start()
    assert not done.wait(0.3) and box.waiting == 1  # at the full bound the reliable put waits (backpressure)
    assert len(box.pop(3)) == 3
    assert done.wait(5) and len(box) == 8 and box.waited == 1
    box.close()
    assert box.put(key, good, 0, None, reliable=True)  # closing: nobody waits any more
