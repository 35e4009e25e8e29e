"""The session writer: glh wire messages -> one MCAP file (+ a Rerun .rrd beside it), with episodes and gaps.

    python -c "from recorder.writer import SessionWriter; from protocol import codec; from protocol.messages import GloveSample as G; w = SessionWriter('/tmp/demo.mcap'); w.write('glh/rig1/glove/sample', codec.encode(G.example()), 1); w.close(); print(w.stats)"

`SessionWriter(path, metadata, rrd, attachments)` is a context manager;
`write(key, payload, log_time_ns)` stores the payload bytes exactly as
received on the channel of `key` (one channel per key, `message_encoding`
"msgpack", a `jsonschema` schema per message type; `log_time` = receive time,
`publish_time` = the message's `t_capture_ns`, or the receive time when the
payload does not decode; the MCAP `sequence` = the receive counter of that
channel). Nothing is dropped: a payload that fails to decode is stored on its
channel all the same and *flagged* by an `Event(kind="error")` on the
recorder's own channel `recorder/event` naming key, channel sequence and
reason; a `seq` gap on a key becomes an `Event(kind="gap")` there too.
`seq` is per publisher: `write(..., source=ID)` (the recorder passes the
publishing session's Zenoh id from the sample's timestamp) tracks one seq per
(key, source), so two inference hosts on the same `target` key are two
streams, not false gaps; the gap event names the source.

Checking a payload costs either a header check (msgpack map, known schema
that belongs on the key, version, rig, `seq`, `t_capture_ns`: ~3 µs) or the
full `protocol.codec.decode` (~85 µs: shapes, finiteness, ranges).
`validate=None` means full when the .rrd is written (Rerun needs the decoded
arrays anyway) and header-only otherwise, so an archive-only recorder keeps
up with > 50k msg/s.

Chunks are zstd-compressed and closed at least every `flush_every_s` (0.5 s),
so after `kill -9` every message older than that is in a complete chunk that
`glh record recover` keeps. At close the episode index (recorder/episodes.py)
and the counters go into metadata records; session metadata and attachments
are written first, so a recovered file still has them.
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType
from typing import Any

import msgpack
from mcap.writer import CompressionType, Writer

from protocol import codec, keys
from protocol.errors import DecodeError, KeyExprError, RecorderError
from protocol.messages import BY_SCHEMA, Event, Message
from recorder.episodes import METADATA_NAME as EPISODES_METADATA
from recorder.episodes import EpisodeTracker
from recorder.schema import json_schema_bytes

log = logging.getLogger("glh.record")

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
RECORDER_TOPIC = "recorder/event"  # the recorder's own events: gaps, undecodable payloads, rotation
SESSION_METADATA = "glh.session"
STATS_METADATA = "glh.recorder"
PROFILE = "glh"
#: rig used on recorder events about keys whose rig cannot be parsed
UNKNOWN_RIG = "unknown"


def software_version() -> str:
    try:
        return version("glh")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "unknown"


@dataclass
class Header:
    """What the header check learns about one payload."""

    cls: type[Message] | None
    seq: int | None
    t_capture_ns: int | None
    reason: str | None = None  # None: the header is fine


def check_header(payload: bytes, key: str, expect: type[Message] | None = None, rig: str | None = None) -> Header:
    """The cheap check: msgpack map, schema fits key, version, rig, seq and t_capture_ns (no arrays).

    `expect` / `rig` are what the key implies (the writer caches them per channel); None: parsed from `key`.
    """
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception as e:  # noqa: BLE001 - any garbage is a reason, never a crash
        return Header(None, None, None, f"not msgpack ({type(e).__name__})")
    if not isinstance(obj, dict):
        return Header(None, None, None, f"expected a msgpack map, got {type(obj).__name__}")
    cls = BY_SCHEMA.get(obj.get("schema"))  # type: ignore[arg-type]
    if cls is None:
        return Header(None, None, None, f"unknown schema {obj.get('schema')!r}")
    seq, t = obj.get("seq"), obj.get("t_capture_ns")
    if rig is None:
        try:
            expect, rig = codec.schema_for_key(key), keys.parse(key).rig
        except KeyExprError as e:
            return Header(cls, None, None, str(e))
    reason = None
    if obj.get("v") != cls.VERSION:
        reason = f"{cls.SCHEMA} version {obj.get('v')!r} not supported"
    elif not (type(seq) is int and seq >= 0 and type(t) is int and t >= 0):
        reason = f"{cls.SCHEMA}: seq / t_capture_ns missing or not non-negative integers"
    elif expect is not None and expect is not cls:
        reason = f"{cls.SCHEMA} does not belong on this key (expected {expect.SCHEMA})"
    elif obj.get("rig") != rig:
        reason = f"message rig {obj.get('rig')!r} differs from the key's rig {rig!r}"
    if reason is not None:
        return Header(cls, None, None, reason)
    return Header(cls, seq, t)


@dataclass
class WriterStats:
    messages: int = 0
    bytes: int = 0
    flagged: int = 0  # payloads stored raw that did not decode
    gaps: int = 0  # seq gap events
    missing: int = 0  # seq values skipped in all
    rrd_skipped: int = 0  # messages the Rerun side skipped (did not decode)
    chunks_flushed: int = 0
    per_key: dict[str, int] = field(default_factory=dict)


@dataclass
class _Channel:
    id: int
    rig: str | None
    known: bool = True  # the key belongs to the wire contract (its schema is known)
    cls: type[Message] | None = None  # the message type the key carries
    sequence: int = 0  # receive counter, the MCAP `sequence` field
    last_seq: int | None = None  # the publisher's seq last seen


def _rig_of(key: str) -> str | None:
    try:
        return keys.parse(key).rig
    except KeyExprError:
        return None


class SessionWriter:
    """One MCAP file (+ optional .rrd) of glh messages; see the module docstring."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, rrd: bool = False,
                 attachments: dict[str, bytes] | None = None, *, validate: bool | None = None,
                 flush_every_s: float = 0.5, chunk_size: int = 1 << 20, continue_from: SessionWriter | None = None,
                 rrd_path: str | Path | None = None):
        self.path = Path(path)
        self.validate = rrd if validate is None else (validate or rrd)
        self.flush_every_s = flush_every_s
        self.stats = WriterStats()
        self.episodes = continue_from.episodes.carry_over() if continue_from else EpisodeTracker()
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        # (key, publisher) -> the seq last seen; publisher None: unknown (all such messages of a key are one stream)
        self._last_seq: dict[tuple[str, str | None], int] = dict(continue_from._seq_state()) if continue_from else {}
        self._closed = False
        self._failed: OSError | None = None
        self._t_flush = time.monotonic()
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise RecorderError(f"cannot create {self.path}: {e.strerror or e}") from None
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._guard(lambda: self._mcap.start(profile=PROFILE, library=f"glh-recorder {software_version()}"))
        meta = {"software_version": software_version(), "host": socket.gethostname(),
                "started_ns": str(time.time_ns()), "file": self.path.name, **(metadata or {})}
        self.metadata = meta
        self._guard(lambda: self._mcap.add_metadata(SESSION_METADATA, meta))
        now = time.time_ns()
        for name, data in (attachments or {}).items():
            self._guard(lambda n=name, d=data: self._mcap.add_attachment(now, now, n, _media_type(n), d))
        self._recorder_channel = self._register(RECORDER_TOPIC, Event)
        self._rrd = None
        if rrd:
            from recorder.rrd import RrdSink  # rerun is imported only when an .rrd is wanted

            self.rrd_path = Path(rrd_path) if rrd_path else self.path.with_suffix(".rrd")
            self._rrd = RrdSink(self.rrd_path, recording_name=self.path.stem)
        self._guard(self._mcap.flush)

    # -- context manager -----------------------------------------------------------------
    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------
    def write(self, key: str, payload: bytes, log_time_ns: int, source: str | None = None) -> None:
        """Store one payload received on `key` at `log_time_ns`; raise RecorderError when the disk fails.

        `source` names the publisher (its Zenoh session id) when known: seq gaps are tracked per (key, source).
        """
        if self._closed:
            raise RecorderError(f"{self.path}: write after close")
        ch = self._channels.get(key) or self._new_channel(key)
        hdr = check_header(payload, key, ch.cls, ch.rig) if ch.rig is not None else check_header(payload, key)
        if hdr.reason is not None and not ch.known:  # a key outside the contract: stored, shown raw, not an error
            self._store(ch, key, payload, log_time_ns, log_time_ns)
            if self._rrd is not None:
                self._rrd.raw(key, payload, log_time_ns)
            self.maybe_flush()
            return
        msg: Message | None = None
        if hdr.reason is None and (self.validate or hdr.cls is Event):
            try:
                msg = codec.decode(payload, key)
            except DecodeError as e:
                hdr = Header(hdr.cls, None, None, e.reason)
        publish_ns = hdr.t_capture_ns if hdr.t_capture_ns is not None else log_time_ns
        self._store(ch, key, payload, log_time_ns, publish_ns)
        st = self.stats
        if hdr.reason is not None:
            st.flagged += 1
            self._recorder_event(ch.rig, "error", log_time_ns, {
                "key": key, "sequence": str(ch.sequence - 1), "reason": hdr.reason[:240]})
        else:
            self._check_seq(key, ch, hdr.seq, log_time_ns, source)  # type: ignore[arg-type]
            if isinstance(msg, Event):
                self.episodes.on_event(msg, log_time_ns)
        if self._rrd is not None:
            if msg is not None:
                self._rrd.add(key, msg, log_time_ns)
            else:
                st.rrd_skipped += 1
                self._rrd.skip(key, hdr.reason or "")
        self.maybe_flush()

    def _store(self, ch: _Channel, key: str, payload: bytes, log_time_ns: int, publish_ns: int) -> None:
        self._guard(lambda: self._mcap.add_message(ch.id, log_time_ns, payload, publish_ns, ch.sequence & 0xFFFFFFFF))
        st = self.stats
        st.messages += 1
        st.bytes += len(payload)
        st.per_key[key] = st.per_key.get(key, 0) + 1
        self.episodes.on_message(key, ch.rig)
        ch.sequence += 1

    def maybe_flush(self) -> None:
        """Close the chunk in progress when it is older than flush_every_s (call it when idle, too)."""
        now = time.monotonic()
        if now - self._t_flush >= self.flush_every_s:
            self.flush()

    def flush(self) -> None:
        self._t_flush = time.monotonic()
        self._guard(self._mcap.flush)
        self.stats.chunks_flushed += 1
        if self._rrd is not None:
            self._rrd.flush()

    def _check_seq(self, key: str, ch: _Channel, seq: int, log_time_ns: int, source: str | None = None) -> None:
        last = self._last_seq.get((key, source))
        self._last_seq[(key, source)] = seq
        if last is None or seq == last + 1:
            return
        src = {"source": source} if source is not None else {}
        if seq > last + 1:
            missing = seq - last - 1
            self.stats.gaps += 1
            self.stats.missing += missing
            self._recorder_event(ch.rig, "gap", log_time_ns, {
                "key": key, "expected_seq": str(last + 1), "got_seq": str(seq), "missing": str(missing), **src})
        else:  # the publisher restarted (or duplicated): note it, it is not a loss
            self._recorder_event(ch.rig, "info", log_time_ns, {
                "key": key, "what": "seq went back", "last_seq": str(last), "got_seq": str(seq), **src})

    def _recorder_event(self, rig: str | None, kind: str, t_ns: int, labels: dict[str, str]) -> None:
        ch = self._recorder_channel
        ev = Event(rig or UNKNOWN_RIG, ch.sequence, t_ns, kind, -1, labels)
        self._guard(lambda: self._mcap.add_message(ch.id, t_ns, codec.encode(ev), t_ns, ch.sequence & 0xFFFFFFFF))
        ch.sequence += 1
        if self._rrd is not None:
            self._rrd.add(RECORDER_TOPIC, ev, t_ns)

    def _new_channel(self, key: str) -> _Channel:
        cls = None
        try:
            cls = codec.schema_for_key(key)
        except KeyExprError:
            pass
        ch = self._register(key, cls)
        ch.known, ch.cls = cls is not None, cls
        self._channels[key] = ch
        return ch

    def _register(self, topic: str, cls: type[Message] | None) -> _Channel:
        schema_id = 0
        if cls is not None:
            if cls.SCHEMA not in self._schemas:
                self._schemas[cls.SCHEMA] = self._guard(
                    lambda: self._mcap.register_schema(cls.SCHEMA, SCHEMA_ENCODING, json_schema_bytes(cls.SCHEMA)))
            schema_id = self._schemas[cls.SCHEMA]
        rig = _rig_of(topic)
        meta = {"rig": rig} if rig else {}
        cid = self._guard(lambda: self._mcap.register_channel(topic, MESSAGE_ENCODING, schema_id, meta))
        return _Channel(cid, rig)

    def _seq_state(self) -> dict[tuple[str, str | None], int]:
        return dict(self._last_seq)

    def _guard(self, fn: Callable[[], Any]) -> Any:
        if self._failed is not None:
            raise RecorderError(f"{self.path}: {self._failed.strerror or self._failed}") from None
        try:
            return fn()
        except OSError as e:
            self._failed = e
            raise RecorderError(
                f"writing {self.path} failed: {e.strerror or e} after {self.stats.messages} messages; "
                f"every complete chunk is on disk: `glh record recover {self.path}`") from None

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> None:
        """Finalise the MCAP (episode index, counters, summary) and the .rrd; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._failed is None:
                st = self.stats
                self._guard(lambda: self._mcap.add_metadata(EPISODES_METADATA, self.episodes.to_metadata()))
                self._guard(lambda: self._mcap.add_metadata(STATS_METADATA, {
                    "messages": str(st.messages), "bytes": str(st.bytes), "flagged": str(st.flagged),
                    "gaps": str(st.gaps), "missing": str(st.missing), "rrd_skipped": str(st.rrd_skipped),
                    "validate": "full" if self.validate else "header", "closed_ns": str(time.time_ns())}))
                self._guard(self._mcap.finish)
        finally:
            try:
                self._file.close()
            except OSError as e:
                if self._failed is None:
                    self._failed = e
                    raise RecorderError(f"closing {self.path} failed: {e.strerror or e}") from None
            finally:
                if self._rrd is not None:
                    self._rrd.close()

    @property
    def size_bytes(self) -> int:
        try:
            return os.fstat(self._file.fileno()).st_size
        except (OSError, ValueError):
            return 0


#: attachment file suffix -> media type
MEDIA_TYPES: dict[str, str] = {".toml": "application/toml", ".json": "application/json", ".json5": "application/json5",
                               ".txt": "text/plain", ".md": "text/markdown", ".yaml": "application/yaml"}


def _media_type(name: str) -> str:
    return MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")
