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
