"""Crash and damage recovery: rewrite a truncated or damaged MCAP as a valid, indexed file.

    glh record recover recordings/demo-20250101-120000-000.mcap        # -> ...-000.recovered.mcap

Reads the file record by record (recorder.read: bounds-checked, one chunk at
a time) and writes every readable record — schemas, channels, the messages of
every chunk that decompresses and passes its CRC, the readable prefix of a
chunk cut by a crash, metadata, attachments — through the mcap writer with a
fresh summary. It continues past damage: each unreadable stretch is reported
with its byte range, the receive-time range it covered and how many messages
it held (from the message index after the chunk; "unknown" for the rest of a
chunk cut by truncation). The episode index is rebuilt from the events
(recorder/episodes.py) and a `glh.recovered` metadata record says what was
kept and what was lost (`damage`: a JSON list). A file that is not MCAP, or
is empty, raises RecordingError.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from protocol import codec
from protocol.errors import DecodeError
from protocol.messages import Event
from recorder.episodes import METADATA_NAME as EPISODES_METADATA
from recorder.episodes import EpisodeTracker
from recorder.read import MCAP_MAGIC, RECOVERED_SUFFIX, Damage, RecordingError, _File
from recorder.writer import PROFILE, RecorderError, software_version

RECOVERED_METADATA = "glh.recovered"


@dataclass
class RecoverResult:
    source: Path
    output: Path
    messages: int
    channels: int
    episodes: int
    was_complete: bool  # the source had its footer (the recorder closed it)
    bytes_read: int
    damage: list[Damage] = field(default_factory=list)  # what could not be read, in file order
    source_messages: int | None = None  # what the source's summary says it holds (complete files)

    @property
    def lost(self) -> int | None:
        """Messages lost in all: the source's own count minus those kept, else the sum over the damaged ranges
        (None: some count is unknown, e.g. the rest of a truncated chunk)."""
        if self.source_messages is not None:
            return max(0, self.source_messages - self.messages)
        counts = [d.messages for d in self.damage]
        known = [c for c in counts if c is not None]
        return sum(known) if len(known) == len(counts) else None

    @property
    def lost_known(self) -> int:
        return sum(d.messages or 0 for d in self.damage)


def default_output(path: Path) -> Path:
    name = path.name[:-5] if path.name.endswith(".mcap") else path.name
    return path.with_name(name + RECOVERED_SUFFIX)


def recover(src: str | Path, out: str | Path | None = None) -> RecoverResult:
    src = Path(src)
    f = _File(src)  # raises RecordingError for a missing or foreign file
    out = Path(out) if out else default_output(src)
    if out.resolve() == src.resolve():
        raise RecordingError(f"--out {out}: would overwrite the file being recovered")
    schemas: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}
    tracker = EpisodeTracker()
    n = 0
    try:
        fh = open(out, "wb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise RecorderError(f"cannot create {out}: {e.strerror or e}") from None
    with fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        try:
            w.start(profile=PROFILE, library=f"glh-recorder {software_version()} (recover)")
            for name, meta in f.metadata.items():
                if name not in (EPISODES_METADATA, RECOVERED_METADATA):
                    w.add_metadata(name, dict(meta))

            def schema(sid: int, sc: Schema) -> None:
                if sid not in schemas:
                    schemas[sid] = w.register_schema(sc.name, sc.encoding, sc.data)

            def channel(ch: Channel) -> None:
                if ch.id not in channels:
                    if ch.schema_id and ch.schema_id not in schemas and ch.schema_id in f.schemas:
                        schema(ch.schema_id, f.schemas[ch.schema_id])
                    channels[ch.id] = (w.register_channel(ch.topic, ch.message_encoding,
                                                          schemas.get(ch.schema_id, 0), dict(ch.metadata)), ch.topic)

            for sid, sc in f.schemas.items():  # the summary's (complete files): channels survive damaged chunks
                schema(sid, sc)
            for ch in f.channels.values():
                channel(ch)
            orphans: dict[int, list[int]] = {}
            for rec in f.records():
                kind = rec[0]
                if kind == "s":
                    schema(rec[1].id, rec[1])
                elif kind == "c":
                    channel(rec[1])
                elif kind == "att":
                    a = rec[1]
                    w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
                elif kind == "m":
                    _k, cid, seq, log_ns, pub_ns, data = rec
                    if cid not in channels:
                        o = orphans.setdefault(cid, [0, log_ns, log_ns])
                        o[0], o[2] = o[0] + 1, log_ns
                        continue
                    new_id, topic = channels[cid]
                    w.add_message(new_id, log_ns, data, pub_ns, seq)
                    n += 1
                    if topic.startswith("glh/") and topic.endswith("/event"):
                        try:
                            tracker.on_event(codec.decode(data, topic, Event), log_ns)
                        except DecodeError:
                            pass
                    parts = topic.split("/")
                    tracker.on_message(topic, parts[1] if parts[0] == "glh" and len(parts) > 2 else None)
            for cid, (cnt, a, b) in orphans.items():
                f._damaged(Damage(src, 0, 0, f"channel {cid} was defined in an unreadable part", a, b, cnt))
            w.add_metadata(EPISODES_METADATA, tracker.to_metadata())
            w.add_metadata(RECOVERED_METADATA, {
                "source": src.name, "messages": str(n), "source_complete": str(f.complete).lower(),
                "source_bytes": str(f.size), "damage": json.dumps([d.as_dict() for d in f.damage])})
            w.finish()
        except OSError as e:
            raise RecorderError(f"writing {out} failed: {e.strerror or e}") from None
    return RecoverResult(src, out, n, len(channels), len(tracker.episodes), f.complete, f.size, list(f.damage),
                         f.total_messages)


__all__ = ["recover", "RecoverResult", "default_output", "MCAP_MAGIC"]
