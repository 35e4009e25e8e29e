"""Recorded or live glh payloads -> a Rerun recording stream, column by column (`send_columns`).

    python -m viewer.cli recordings/ --save /tmp/session.rrd

`Converter(rec)` is the recorder's `recorder.rrd.EntityWriter` (the one
entity layout the recorder's .rrd uses too) fed with raw payloads grouped
by key (`add(key, payloads, receive_ns)`): they are decoded column-wise
(`viewer.columns`); payloads that do not decode are counted and warned
about, never shown. `convert(recording, rec, episode)` replays an MCAP
recording (rotated, recovered or truncated files: whatever `Recording`
reads), keys in `ORDER` first (the target hand takes the glove's bones).
"""

from __future__ import annotations

import logging
import threading
from collections import defaultdict
from typing import Any

import numpy as np
import rerun as rr

from recorder.read import Recording
from recorder.rrd import ORDER, EntityWriter, route_of
from viewer.columns import decode_batch

log = logging.getLogger("glh.view")

#: rows per send_columns call (bounds memory on long sessions; Rerun chunks them anyway)
SEND_ROWS = 20_000


class Converter(EntityWriter):
    """EntityWriter that takes raw payloads per key: decoded column-wise (viewer.columns), bad ones counted."""

    def add(self, key: str, payloads: list[bytes], receive_ns: np.ndarray) -> None:
        """Decode and send payloads received on `key` (receive_ns: (N,) int64)."""
        route, rig, _tail = route_of(key)
        self.stats.keys.add(key)
        if not route:
            self.add_raw(key, payloads, receive_ns)
            return
        batches, bad = decode_batch(key, payloads)
        for _i, reason in bad:
            n = self.stats.skipped[key] = self.stats.skipped.get(key, 0) + 1
            if n == 1:
                log.warning("skipping undecodable payloads on %s (first: %s)", key, reason)
        for batch in batches:
            self.add_batch(route, rig, batch, receive_ns[batch.index])


def convert(recording: Recording, rec: rr.RecordingStream, episode: int | None = None,
            stop: threading.Event | None = None, **style: Any) -> Converter:
    """Send a recording (or one episode of it: capture time in [t_start, t_end)) to `rec`; returns early,
    with what was sent so far, once `stop` is set."""
    stop = stop or threading.Event()
    t0 = t1 = c0 = c1 = None
    if episode is not None:
        eps = recording.episodes()
        if not 0 <= episode < len(eps):
            raise IndexError(f"--episode {episode}: the recording has {len(eps)} episode(s) (0..{len(eps) - 1})")
        info = eps[episode]
        c0, c1 = info.t_start_ns, info.t_end_ns
        t0 = info.log_start_ns
        t1 = None if info.log_end_ns is None else info.log_end_ns + 1_000_000_000
    by_key: dict[str, tuple[list[bytes], list[int]]] = defaultdict(lambda: ([], []))
    for i, (key, log_ns, pub_ns, data) in enumerate(recording.raw_messages("**", t0, t1)):
        if i % 1000 == 0 and stop.is_set():
            break
        if c0 is not None and (pub_ns < c0 or (c1 is not None and pub_ns >= c1)):
            continue
        payloads, times = by_key[key]
        payloads.append(data)
        times.append(log_ns)
    conv = Converter(rec, t0_ns=c0, **style)
    for key in sorted(by_key, key=lambda k: (ORDER.get(route_of(k)[0], 1), k)):
        payloads, times = by_key[key]
        receive = np.array(times, np.int64)
        for s in range(0, len(payloads), SEND_ROWS):
            if stop.is_set():
                return conv
            conv.add(key, payloads[s:s + SEND_ROWS], receive[s:s + SEND_ROWS])
    if conv.stats.skipped:
        log.warning("left out %d undecodable payload(s): %s", sum(conv.stats.skipped.values()),
                    ", ".join(f"{k} ×{n}" for k, n in sorted(conv.stats.skipped.items())))
    return conv
