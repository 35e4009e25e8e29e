"""The recorder process: subscribe to glh/** over Zenoh, write rotated MCAP (+ .rrd) files until stopped.

    glh record --out recordings/ --rig demo --duration 60

The Zenoh callback only appends (key, payload, receive time, timestamp) to a deque; the
writer loop drains it in this thread, so a slow disk never stalls the bus and
nothing is dropped on the recorder's side. Files are named
`<prefix>-<YYYYmmdd-HHMMSS>-<part>.mcap` (prefix: the rig, or `glh`) and
rotate by size or duration between two messages, so no message straddles a
boundary; episodes and seq tracking continue into the next part. Seq gaps
are tracked per publisher (the Zenoh id in each sample's timestamp), so two
inference hosts publishing the same target key are not counted as gaps. A status
line on stderr every second: rate, totals, gaps, flagged, backlog, file size.
SIGINT/SIGTERM stop the loop; the backlog is written and both files are
finalised before returning.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from protocol import keys
from protocol.errors import ConfigError
from recorder.writer import RecorderError, SessionWriter, WriterStats

log = logging.getLogger("glh.record")

Validate = Literal["auto", "full", "header"]


@dataclass
class RecordConfig:
    """What `glh record` needs; validated on creation."""

    out_dir: Path
    keys: str = "glh/**"
    rig: str | None = None  # shorthand for keys = glh/<rig>/**
    rrd: bool = True
    validate: Validate = "auto"  # auto: full with the .rrd, header-only without
    rotate_mb: float | None = None
    rotate_s: float | None = None
    duration_s: float | None = None
    max_messages: int | None = None
    flush_every_s: float = 0.5
    prefix: str | None = None
    metadata: dict[str, str] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        if self.rig is not None:
            keys.validate_rig(self.rig)
            self.keys = keys.all_keys(self.rig)
        if not self.keys.startswith("glh/") and self.keys != "glh/**":
            raise ConfigError(f"--keys {self.keys!r}: record glh keys (glh/** or glh/<rig>/...)")
        if self.validate not in ("auto", "full", "header"):
            raise ConfigError(f"--validate {self.validate!r}: use auto, full or header")
        for name, v in (("--rotate-mb", self.rotate_mb), ("--rotate-s", self.rotate_s),
                        ("--duration", self.duration_s), ("--max-messages", self.max_messages)):
            if v is not None and v <= 0:
                raise ConfigError(f"{name} {v}: must be positive")
        if not 0.01 <= self.flush_every_s <= 1.0:
            raise ConfigError(f"--flush {self.flush_every_s}: use 0.01..1 s (crash recovery keeps all but the last)")
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise RecorderError(f"--out {self.out_dir}: exists and is not a directory")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RecorderError(f"--out {self.out_dir}: cannot create the directory: {e.strerror or e}") from None


@dataclass
class Progress:
    """Live counters a caller can watch while run() is going (tests, the bench)."""

    messages: int = 0  # stored in the MCAP so far


@dataclass
class RecordResult:
    files: list[Path] = field(default_factory=list)
    messages: int = 0
    flagged: int = 0
    gaps: int = 0
    missing: int = 0
    rrd_skipped: int = 0
    error: str | None = None


class _Session:
    """The rotating sequence of SessionWriters of one recording session."""

    def __init__(self, cfg: RecordConfig):
        self.cfg = cfg
        self.stamp = time.strftime("%Y%m%d-%H%M%S")
        self.prefix = cfg.prefix or cfg.rig or "glh"
        self.part = 0
        self.result = RecordResult()
        self.writer: SessionWriter | None = None
        self.t_opened = 0.0
        self._open(None)

    def _open(self, previous: SessionWriter | None) -> None:
        path = self.cfg.out_dir / f"{self.prefix}-{self.stamp}-{self.part:03d}.mcap"
        meta = {"keys": self.cfg.keys, "part": str(self.part), "session": f"{self.prefix}-{self.stamp}",
                **({"rig": self.cfg.rig} if self.cfg.rig else {}), **self.cfg.metadata}
        validate = {"auto": None, "full": True, "header": False}[self.cfg.validate]
        self.writer = SessionWriter(path, meta, rrd=self.cfg.rrd, attachments=self.cfg.attachments,
                                    validate=validate, flush_every_s=self.cfg.flush_every_s, continue_from=previous)
        self.result.files.append(path)
        self.t_opened = time.monotonic()
        self.part += 1

    def write(self, key: str, payload: bytes, t_ns: int, source: str | None = None) -> None:
        assert self.writer is not None
        self.writer.write(key, payload, t_ns, source)
        cfg = self.cfg
        if (cfg.rotate_mb and self.writer.size_bytes >= cfg.rotate_mb * 1e6) or (
                cfg.rotate_s and time.monotonic() - self.t_opened >= cfg.rotate_s):
            self.rotate()

    def rotate(self) -> None:
        old = self.writer
        assert old is not None
        old.flush()
        self._open(old)
        self._account(old)
        old.close()
        log.info("rotated: %s -> %s", old.path.name, self.writer.path.name)  # type: ignore[union-attr]

    def _account(self, w: SessionWriter) -> None:
        r, s = self.result, w.stats
        r.messages += s.messages
        r.flagged += s.flagged
        r.gaps += s.gaps
        r.missing += s.missing
        r.rrd_skipped += s.rrd_skipped

    def totals(self) -> WriterStats:
        s = self.writer.stats if self.writer else WriterStats()
        r = self.result
        return WriterStats(messages=r.messages + s.messages, flagged=r.flagged + s.flagged, gaps=r.gaps + s.gaps,
                           missing=r.missing + s.missing, rrd_skipped=r.rrd_skipped + s.rrd_skipped)

    def close(self) -> RecordResult:
        if self.writer is not None:
            w, self.writer = self.writer, None
            self._account(w)
            w.close()
        return self.result


def run(cfg: RecordConfig, zargs: argparse.Namespace, stop: threading.Event | None = None,
        status_every_s: float = 1.0, ready: threading.Event | None = None,
        progress: Progress | None = None) -> RecordResult:
    """Record until stop / duration / max_messages; raise RecorderError when the files cannot be written."""
    from protocol.zenoh_args import open_session

    stop = stop or threading.Event()
    inbox: deque[tuple[str, bytes, int, object]] = deque()
    now_ns = time.time_ns

    def on_sample(sample: object) -> None:  # zenoh thread: keep it minimal (the timestamp names the publisher)
        inbox.append((str(sample.key_expr), sample.payload.to_bytes(), now_ns(),  # type: ignore[attr-defined]
                      sample.timestamp))  # type: ignore[attr-defined]

    session = _Session(cfg)
    try:
        with open_session(zargs) as z:
            sub = z.declare_subscriber(cfg.keys, on_sample)
            # subscribed: tell supervisors (`glh up`) they may start what must be recorded from its first message
            token = z.liveliness().declare_token(keys.alive(cfg.rig or "all", "recorder"))
            log.info("recording %s into %s (%s)", cfg.keys, cfg.out_dir,
                     ".mcap + .rrd" if cfg.rrd else ".mcap only")
            if ready is not None:
                ready.set()
            t0 = time.monotonic()
            t_status, n_status = t0 + status_every_s, 0
            try:
                while True:
                    drained = _drain(inbox, session, cfg.max_messages)
                    if progress is not None:
                        progress.messages = session.totals().messages
                    now = time.monotonic()
                    if status_every_s and now >= t_status:
                        total = session.totals().messages
                        print(status_line(session, total - n_status, now - t_status + status_every_s, len(inbox)),
                              file=sys.stderr, flush=True)
                        t_status, n_status = now + status_every_s, total
                    if stop.is_set() or (cfg.duration_s and now - t0 >= cfg.duration_s) or (
                            cfg.max_messages and session.totals().messages >= cfg.max_messages):
                        break
                    if not drained:
                        session.writer.maybe_flush()  # type: ignore[union-attr]
                        stop.wait(0.002)
            finally:
                token.undeclare()
                sub.undeclare()
                _drain(inbox, session, cfg.max_messages, everything=True)
                if progress is not None:
                    progress.messages = session.totals().messages
    except RecorderError as e:
        result = _close_quietly(session)
        result.error = str(e)
        raise RecorderError(f"{e} (finalised {', '.join(p.name for p in result.files)})") from None
    return session.close()


def _close_quietly(session: _Session) -> RecordResult:
    try:
        return session.close()
    except RecorderError:
        return session.result


def _drain(inbox: deque[tuple[str, bytes, int, object]], session: _Session, max_messages: int | None,
           everything: bool = False) -> int:
    n = 0
    pop = inbox.popleft
    while inbox and (everything or n < 5000):
        if max_messages and session.totals().messages >= max_messages and not everything:
            break
        key, payload, t_ns, ts = pop()
        session.write(key, payload, t_ns, None if ts is None else str(ts.get_id()))  # type: ignore[attr-defined]
        n += 1
    return n


def status_line(session: _Session, n: int, dt_s: float, backlog: int) -> str:
    s = session.totals()
    w = session.writer
    size = w.size_bytes / 1e6 if w else 0.0
    return (f"record {session.cfg.keys}: {n / max(dt_s, 1e-9):8.0f} msg/s  total={s.messages} gaps={s.gaps} "
            f"(missing {s.missing}) flagged={s.flagged} rrd_skipped={s.rrd_skipped} backlog={backlog} "
            f"file={w.path.name if w else '-'} {size:.1f} MB")
