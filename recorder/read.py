"""The one way to read glh recordings: episodes, decoded messages by key pattern and time, aligned arrays.

    python -c "from recorder.read import Recording; r = Recording('recordings/'); print(r.episodes()); print(r.load_episode(0).glove.shape)"

`Recording(paths)` takes one .mcap, several, or a directory of rotated files
(`*.mcap`; where both `X.mcap` and its recovery `X.recovered.mcap` exist the
recovered one is read). Complete files are read through their summary and
chunk indexes; a truncated file (a recorder killed mid-write) is streamed in
file order up to its last complete record, so a crash costs only the
unfinished chunk and never hangs. A file that is not MCAP raises
`RecordingError` naming it.

- `episodes()` -> [`EpisodeInfo`]: from the `glh.episodes` metadata when the
  file has it (no message scan), else rebuilt from the file's events; episodes
  cut by file rotation are merged back into one.
- `messages(pattern="glh/**", t0_ns, t1_ns)` -> (key, log_time_ns, Message):
  zenoh-style patterns (`*` one chunk, `**` any); the time range is receive
  time [t0, t1). Payloads that do not decode are skipped and counted in
  `skipped` (`raw_messages` yields every stored payload).
- `load_episode(index, rig=None)` -> `EpisodeArrays`: glove states (T, 25, 4) =
  [r, θ, θ̇, h] per node in protocol.topology order, masks, and the targets,
  commands and hand states that descend from each sample (matched by
  `t_capture_ns`; NaN where none). `index` is the position in `episodes()`;
  with `rig`, it is that rig's episode number.
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message as McapMessage, Metadata
from mcap.stream_reader import StreamReader

from protocol import codec
from protocol.errors import DecodeError, RecordingError
from protocol.messages import Command, Event, GloveSample, HandState, Message, Target
from protocol.topology import NUM_NODES
from recorder.episodes import METADATA_NAME as EPISODES_METADATA
from recorder.episodes import EpisodeInfo, EpisodeTracker, episodes_from_metadata
from recorder.writer import RECORDER_TOPIC, SESSION_METADATA

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECOVERED_SUFFIX = ".recovered.mcap"
#: seconds of receive-time slack around an episode when seeking (capture -> receive latency bound)
SEEK_SLACK_NS = 5_000_000_000

__all__ = ["Recording", "RecordingError", "EpisodeInfo", "EpisodeArrays", "key_matches"]


@lru_cache(maxsize=256)
def _pattern(pattern: str) -> re.Pattern[str]:
    parts = []
    for chunk in pattern.split("/"):
        if chunk == "**":
            parts.append(r"(?:[^/]+(?:/[^/]+)*)?")
        else:
            parts.append("[^/]+".join(re.escape(p) for p in chunk.split("*")))
    rx = "/".join(parts).replace(r"/(?:[^/]+(?:/[^/]+)*)?", r"(?:/[^/]+)*")
    return re.compile(rx + r"\Z")


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression matching: `*` is one chunk, `**` any number of chunks (`glh/**` matches `glh/a/b`)."""
    return _pattern(pattern).match(key) is not None


@dataclass
class EpisodeArrays:
    """One episode as arrays aligned on its glove samples (T of them)."""

    info: EpisodeInfo
    t_capture_ns: np.ndarray  # (T,) int64
    glove: np.ndarray  # (T, 25, 4) float32: [r, θ, θ̇, h] per node
    pad_valid: np.ndarray  # (T, 25) bool
    kinematics_valid: np.ndarray  # (T,) bool
    labels: dict[str, str]
    events: list[Event]  # the rig's events in the episode, and the recorder's (gaps, errors)
    side: str | None = None
    skeleton_id: str | None = None
    target_angle_rad: np.ndarray | None = None  # (T, P, 25), NaN where no target descends from a sample
    target_force_n: np.ndarray | None = None  # (T, P, 25)
    target_steady_prob: np.ndarray | None = None  # (T,)
    actuator_names: tuple[str, ...] | None = None
    command_setpoint: np.ndarray | None = None  # (T, C)
    command_force_limit_n: np.ndarray | None = None  # (T, C)
    hand_position: np.ndarray | None = None  # (T, C)
    hand_force_n: np.ndarray | None = None  # (T, C)
    raw_counts: dict[str, int] = field(default_factory=dict)  # raw keys -> messages in the episode

    @property
    def T(self) -> int:  # the paper's symbol
        return len(self.t_capture_ns)


class _File:
    """One MCAP file: summary-based access when complete, prefix streaming when truncated."""

    def __init__(self, path: Path):
        self.path = path
        try:
            with open(path, "rb") as f:
                magic = f.read(len(MCAP_MAGIC))
        except OSError as e:
            raise RecordingError(f"cannot read {path}: {e.strerror or e}") from None
        if magic != MCAP_MAGIC:
            raise RecordingError(f"{path} is not an MCAP file (bad magic {magic[:8]!r})")
        self.complete = False
        self.metadata: dict[str, dict[str, str]] = {}
        try:
            with open(path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                if summary is not None:
                    self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                    self.complete = True
        except (McapError, ValueError, EOFError, OSError, KeyError, IndexError):
            self.complete = False
        if not self.complete:
            self.metadata = {r.name: dict(r.metadata) for r in self._stream() if isinstance(r, Metadata)}

    def _stream(self) -> Iterator[object]:
        """Every readable record in file order; stops quietly at the truncation point."""
        with open(self.path, "rb") as f:
            try:
                yield from StreamReader(f, record_size_limit=1 << 30).records
            except (McapError, ValueError, EOFError, KeyError, IndexError, Exception):  # noqa: BLE001
                return  # the truncated tail: everything before it has been yielded

    def raw(self, t0_ns: int | None = None, t1_ns: int | None = None) -> Iterator[tuple[str, int, int, bytes]]:
        """(topic, log_time_ns, publish_time_ns, payload) in file (= receive) order."""
        if self.complete:
            with open(self.path, "rb") as f:
                messages = make_reader(f).iter_messages(starting_at=t0_ns, ending_before=t1_ns, log_time_order=False)
                for _s, ch, m in messages:
                    yield ch.topic, m.log_time, m.publish_time, m.data
            return
        channels: dict[int, str] = {}
        for r in self._stream():
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, McapMessage) and r.channel_id in channels:
                if (t0_ns is None or r.log_time >= t0_ns) and (t1_ns is None or r.log_time < t1_ns):
                    yield channels[r.channel_id], r.log_time, r.publish_time, r.data

    def episodes(self) -> list[EpisodeInfo]:
        if EPISODES_METADATA in self.metadata:
            try:
                return episodes_from_metadata(self.metadata[EPISODES_METADATA])
            except (ValueError, KeyError, TypeError) as e:
                raise RecordingError(f"{self.path}: unreadable episode index ({e})") from None
        tracker = EpisodeTracker()
        for topic, log_ns, _p, data in self.raw():
            rig = topic.split("/")[1] if topic.startswith("glh/") and topic.count("/") >= 2 else None
            if topic.endswith("/event") and topic.startswith("glh/"):
                try:
                    tracker.on_event(codec.decode(data, topic, Event), log_ns)
                except DecodeError:
                    pass
            tracker.on_message(topic, rig)
        return tracker.episodes


def _resolve(paths: str | Path | list[str | Path] | tuple[str | Path, ...]) -> list[Path]:
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    out: list[Path] = []
    for item in map(Path, items):
        if item.is_dir():
            files = sorted(item.glob("*.mcap"))
            recovered = {f.name[: -len(RECOVERED_SUFFIX)] for f in files if f.name.endswith(RECOVERED_SUFFIX)}
            out += [f for f in files if f.name.endswith(RECOVERED_SUFFIX) or f.stem not in recovered]
        elif item.exists():
            out.append(item)
        else:
            raise RecordingError(f"{item}: no such file or directory")
    if not out:
        raise RecordingError(f"no .mcap files in {', '.join(map(str, items))}")
    return out


class Recording:
    """A recording: one or several MCAP files (rotated parts of a session); see the module docstring."""

    def __init__(self, paths: str | Path | list[str | Path]):
        self.files = [_File(p) for p in _resolve(paths)]
        self.skipped = 0  # payloads that did not decode, seen by messages()
        self._episodes: list[EpisodeInfo] | None = None

    @property
    def metadata(self) -> dict[str, str]:
        """The session metadata record (rig, software version, host, profile, skeleton, ...) of the first file."""
        return dict(self.files[0].metadata.get(SESSION_METADATA, {}))

    def episodes(self) -> list[EpisodeInfo]:
        if self._episodes is None:
            merged: dict[tuple[str, int, int], EpisodeInfo] = {}
            for f in self.files:
                for ep in f.episodes():
                    k = (ep.rig, ep.number, ep.t_start_ns)
                    if k not in merged:
                        merged[k] = ep
                        continue
                    m = merged[k]
                    m.labels.update(ep.labels)
                    for key, n in ep.counts.items():
                        m.counts[key] = m.counts.get(key, 0) + n
                    m.t_end_ns, m.log_end_ns = ep.t_end_ns, ep.log_end_ns
            eps = sorted(merged.values(), key=lambda e: (e.t_start_ns, e.rig))
            for i, e in enumerate(eps):
                e.index = i
            self._episodes = eps
        return self._episodes

    def raw_messages(self, pattern: str = "glh/**", t0_ns: int | None = None,
                     t1_ns: int | None = None) -> Iterator[tuple[str, int, int, bytes]]:
        """(key, log_time_ns, publish_time_ns, payload) of every stored payload, decodable or not."""
        rx = _pattern(pattern)
        for f in self.files:
            for topic, log_ns, pub_ns, data in f.raw(t0_ns, t1_ns):
                if rx.match(topic):
                    yield topic, log_ns, pub_ns, data

    def messages(self, pattern: str = "glh/**", t0_ns: int | None = None,
                 t1_ns: int | None = None) -> Iterator[tuple[str, int, Message]]:
        """(key, log_time_ns, decoded Message) in receive order; undecodable payloads are counted in `skipped`."""
        for key, log_ns, _pub, data in self.raw_messages(pattern, t0_ns, t1_ns):
            try:
                yield key, log_ns, codec.decode(data, None if key == RECORDER_TOPIC else key)
            except DecodeError:
                self.skipped += 1

    def episode(self, index: int, rig: str | None = None) -> EpisodeInfo:
        eps = self.episodes()
        if rig is None:
            if not 0 <= index < len(eps):
                raise RecordingError(f"episode {index} not in the recording ({len(eps)} episodes)")
            return eps[index]
        for e in eps:
            if e.rig == rig and e.number == index:
                return e
        have = ", ".join(str(e.number) for e in eps if e.rig == rig) or "none"
        raise RecordingError(f"rig {rig!r} has no episode {index} (episodes: {have})")

    def load_episode(self, index: int, rig: str | None = None) -> EpisodeArrays:
        info = self.episode(index, rig)
        t_end = info.t_end_ns if info.t_end_ns is not None else np.iinfo(np.int64).max
        t0 = info.log_start_ns - SEEK_SLACK_NS if info.log_start_ns is not None else None
        t1 = info.log_end_ns + SEEK_SLACK_NS if info.log_end_ns is not None else None
        samples: list[GloveSample] = []
        by_capture: dict[type, dict[int, Message]] = {Target: {}, Command: {}, HandState: {}}
        events: list[Event] = []
        raw_counts: dict[str, int] = {}
        for key, _log, msg in self.messages(f"glh/{info.rig}/**", t0, t1):
            t_cap: int = msg.t_capture_ns  # type: ignore[attr-defined]
            if isinstance(msg, Event):  # the stop event sits at t_end: events are taken inclusive
                if info.t_start_ns <= t_cap <= t_end:
                    events.append(msg)
                continue
            if not info.t_start_ns <= t_cap < t_end:  # samples: [t_start, t_end), as the index counts them
                continue
            if isinstance(msg, GloveSample):
                samples.append(msg)
            elif type(msg) in by_capture:
                by_capture[type(msg)][msg.t_capture_ns] = msg  # type: ignore[attr-defined]
            else:
                raw_counts[key] = raw_counts.get(key, 0) + 1
        for _k, _log, msg in self.messages(RECORDER_TOPIC, t0, t1):
            if isinstance(msg, Event) and msg.rig == info.rig and info.t_start_ns <= msg.t_capture_ns <= t_end:
                events.append(msg)
        samples.sort(key=lambda s: s.t_capture_ns)
        events.sort(key=lambda e: e.t_capture_ns)
        return _arrays(info, samples, by_capture, events, raw_counts)


def _aligned(t: np.ndarray, found: dict[int, Message], field_name: str) -> np.ndarray | None:
    """Stack `field_name` of the messages matched to each capture time; NaN rows where none."""
    if not found:
        return None
    first = np.asarray(getattr(next(iter(found.values())), field_name), np.float32)
    out = np.full((len(t), *first.shape), np.nan, np.float32)
    for i, ti in enumerate(t.tolist()):
        m = found.get(ti)
        if m is not None:
            v = np.asarray(getattr(m, field_name), np.float32)
            if v.shape == first.shape:
                out[i] = v
    return out


def _arrays(info: EpisodeInfo, samples: list[GloveSample], by_capture: dict[type, dict[int, Message]],
            events: list[Event], raw_counts: dict[str, int]) -> EpisodeArrays:
    t = np.array([s.t_capture_ns for s in samples], np.int64)  # (T,)
    glove = np.zeros((len(samples), NUM_NODES, 4), np.float32)  # (T, 25, 4)
    for i, s in enumerate(samples):
        glove[i] = np.stack([s.bone_length_m, s.angle_rad, s.angular_velocity_rad_s, s.force_n], axis=-1)
    targets, commands, states = by_capture[Target], by_capture[Command], by_capture[HandState]
    names = next(iter(commands.values())).actuator_names if commands else (
        next(iter(states.values())).actuator_names if states else None)
    steady = _aligned(t, targets, "steady_prob")
    return EpisodeArrays(
        info=info, t_capture_ns=t, glove=glove,
        pad_valid=np.array([s.pad_valid for s in samples], bool).reshape(len(samples), NUM_NODES),
        kinematics_valid=np.array([s.kinematics_valid for s in samples], bool),
        labels=dict(info.labels), events=events,
        side=samples[0].side if samples else None, skeleton_id=samples[0].skeleton_id if samples else None,
        target_angle_rad=_aligned(t, targets, "angle_rad"), target_force_n=_aligned(t, targets, "force_n"),
        target_steady_prob=steady, actuator_names=names,
        command_setpoint=_aligned(t, commands, "setpoint"),
        command_force_limit_n=_aligned(t, commands, "force_limit_n"),
        hand_position=_aligned(t, states, "position"), hand_force_n=_aligned(t, states, "force_n"),
        raw_counts=raw_counts)
