"""Crash recovery: rewrite a truncated MCAP (recorder killed with -9, power loss) as a valid, indexed file.

    glh record recover recordings/demo-20250101-120000-000.mcap        # -> ...-000.recovered.mcap

Streams the damaged file in file order (never sorting it first), keeps every
record up to the last complete one — schemas, channels, every message of every
complete chunk, metadata, attachments — and writes them through the mcap
writer with a fresh summary. Only the chunk being written at the crash is lost
(the recorder closes a chunk at least every 0.5 s). The episode index is
rebuilt from the events (recorder/episodes.py) and a `glh.recovered` metadata
record says what was kept. A file that is already complete is copied the same
way; a file that is not MCAP raises RecordingError.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from protocol import codec
from protocol.errors import DecodeError
from protocol.messages import Event
from recorder.episodes import METADATA_NAME as EPISODES_METADATA
from recorder.episodes import EpisodeTracker
from recorder.read import MCAP_MAGIC, RECOVERED_SUFFIX, RecordingError, _File
from recorder.writer import PROFILE, RecorderError, software_version

RECOVERED_METADATA = "glh.recovered"


@dataclass
class RecoverResult:
    source: Path
    output: Path
    messages: int
    channels: int
    episodes: int
    was_complete: bool
    bytes_read: int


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
        w.start(profile=PROFILE, library=f"glh-recorder {software_version()} (recover)")
        for r in f._stream():
            if isinstance(r, Schema):
                schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel):
                channels[r.id] = (w.register_channel(r.topic, r.message_encoding, schemas.get(r.schema_id, 0),
                                                     dict(r.metadata)), r.topic)
            elif isinstance(r, Message) and r.channel_id in channels:
                cid, topic = channels[r.channel_id]
                w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
                n += 1
                if topic.startswith("glh/") and topic.endswith("/event"):
                    try:
                        tracker.on_event(codec.decode(r.data, topic, Event), r.log_time)
                    except DecodeError:
                        pass
                parts = topic.split("/")
                tracker.on_message(topic, parts[1] if parts[0] == "glh" and len(parts) > 2 else None)
            elif isinstance(r, Metadata) and r.name != EPISODES_METADATA:
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        w.add_metadata(EPISODES_METADATA, tracker.to_metadata())
        w.add_metadata(RECOVERED_METADATA, {"source": src.name, "messages": str(n),
                                            "source_complete": str(f.complete).lower(),
                                            "source_bytes": str(src.stat().st_size)})
        w.finish()
    return RecoverResult(src, out, n, len(channels), len(tracker.episodes), f.complete, src.stat().st_size)


__all__ = ["recover", "RecoverResult", "default_output", "MCAP_MAGIC"]
