"""The glh entity layout in Rerun (one table for the recorder's .rrd and `glh view`), and the recorder's sink.

    python -c "from recorder.rrd import ROUTES; print('\\n'.join(f'{k:20} {[c.entity for c in v]}' for k, v in ROUTES.items()))"

`ROUTES` maps a key kind to the columns it feeds; every entity path is a
template over the rig and lives only here. `viewer.convert.Converter` turns
batches of messages into those entities; the recorder's `RrdSink` and
`glh view` (replay and live) both write through it, so a recorder .rrd and
a converted MCAP hold the same entities and open in the same blueprint
(`viewer.blueprint`, which names its panels' entities from this module too).
Rows are sent with `send_columns` (one `rr.log` row costs ~100 µs, too slow
for raw tactile frames) on four timelines:

    capture_time   the message's t_capture_ns (absolute)
    receive_time   when the recorder / viewer got it
    time_s         seconds from the start (the episode's start with `--episode`, else the first message)
    frame          index of the rig's glove sample at or before the message (0 = the first one shown)

Entities (per rig):

    <rig>/angle_rad/measured/<finger>   θ per node of that finger       glove/sample
    <rig>/angle_rad/target/<finger>     θ̂ first horizon step            target
    <rig>/force_n/measured/<finger>     h per node                       glove/sample
    <rig>/force_n/target/<finger>       ĥ first horizon step             target
    <rig>/hand3d/measured/{pads,bones}  3D hand (forward kinematics), pad size and colour = h
    <rig>/hand3d/target/{pads,bones}    the model's next step, faded     target (+ the rig's bones)
    <rig>/hand3d/legend                 the pad colour scale, static
    <rig>/target/steady_prob            steady probability b             target
    <rig>/latency_ms/<hop>              capture -> target, -> command    target, command
    <rig>/command/setpoint              per actuator                     command
    <rig>/command/force_limit_n
    <rig>/hand/position                 per actuator, read back          hand/state
    <rig>/hand/force_n
    <rig>/raw/tactile/force_n           raw frames at native rate        glove/raw/tactile
    <rig>/raw/mocap/angle_rad           20 hand joints                   glove/raw/mocap
    <rig>/events                        text log                         event, estop
    recorder/events                     gaps, undecodable payloads       recorder/event
    <rig>/unknown/<key tail>            raw text of unknown keys         anything else
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import logging
import time
from collections.abc import Callable
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np
import rerun as rr

from protocol import keys
from protocol.errors import KeyExprError
from protocol.messages import Event, Message
from protocol.topology import HAND_JOINTS, NODE_NAMES

log = logging.getLogger("glh.record.rrd")

APPLICATION_ID = "glh"
CAPTURE_TIMELINE = "capture_time"
RECEIVE_TIMELINE = "receive_time"
TIME_TIMELINE = "time_s"
FRAME_TIMELINE = "frame"
RECORDER_TOPIC = "recorder/event"
RECORDER_ENTITY = "recorder/events"
UNKNOWN_ENTITY = "{rig}/unknown/{tail}"
#: latency of one hop (capture -> target, capture -> command), ms
LATENCY_ENTITY = "{rig}/latency_ms/{hop}"
#: the viewer's 3D hand (forward kinematics, viewer/hand3d.py): `pads` and `bones` under each
HAND3D_MEASURED_ENTITY = "{rig}/hand3d/measured"
HAND3D_TARGET_ENTITY = "{rig}/hand3d/target"
HAND3D_LEGEND_ENTITY = "{rig}/hand3d/legend"
#: per-finger split of the 25-node series (the viewer's per-finger plots)
FINGER_ENTITY = "{entity}/{finger}"
PAD_RADIUS_M = 0.004
#: pad colour scale: 0 N (blue) .. FORCE_MAX_N (red); grasp forces are ~1-9 N
FORCE_MAX_N = 10.0
PAD_RADIUS_PER_N = 0.0006
WARN_EVERY = 1000
#: the recorder's .rrd is sent in batches at most this often (the MCAP chunks close every flush; each .rrd
#: send costs ~40 send_columns per rig, so 0.5 s batches cost ~10 % of a core per rig, 2 s ones a quarter)
RRD_SEND_EVERY_S = 2.0

ColumnKind = Literal["scalars", "hand3d", "text"]


def _event_text(m: Message) -> str:
    ev: Event = m  # type: ignore[assignment]
    labels = " ".join(f"{k}={v}" for k, v in ev.labels.items())
    return f"{ev.kind}" + (f" episode={ev.episode}" if ev.episode >= 0 else "") + (f" {labels}" if labels else "")


def _event_level(m: Message) -> str:
    return {"error": "ERROR", "gap": "WARN", "estop": "CRITICAL", "watchdog": "WARN",
            "safe_state": "WARN"}.get(m.kind, "INFO")  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Column:
    """One entity fed by one key kind: what to extract from a message and how to log it."""

    entity: str  # template over {rig}
    kind: ColumnKind
    value: Callable[[Any], Any]  # message -> (K,) array | force array (pads) | text
    names: Callable[[Any], tuple[str, ...]] | None = None  # series names (scalars)
    level: Callable[[Any], str] | None = None  # text log level (text)
    per_finger: bool = False  # 25 node series: one entity per finger, FINGER_ENTITY
    suffix: str = ""  # appended to each series name (the legend tells measured from target)


def _nodes(_m: Any) -> tuple[str, ...]:
    return NODE_NAMES


def _actuators(m: Any) -> tuple[str, ...]:
    return tuple(m.actuator_names)


def _one(x: Any) -> np.ndarray:
    """A scalar field as a 1-wide row: () -> (1,), and (N,) -> (N, 1) for a batch of messages."""
    return np.expand_dims(np.asarray(x, np.float64), -1)


def _ms(t_ns: Any, t0_ns: Any) -> np.ndarray:
    """A hop's latency in ms, 1-wide (int64 differences first: float64 cannot hold ns epochs exactly)."""
    return _one((np.asarray(t_ns, np.int64) - np.asarray(t0_ns, np.int64)) / 1e6)


#: key kind -> the columns it feeds (STYLE.md 8: one table). Each `value` takes one message, or a
#: batch of them (the viewer's column decoder: the same fields with a leading N axis) and gives
#: the row, or the (N, ...) rows.
ROUTES: dict[str, tuple[Column, ...]] = {
    "glove/sample": (
        Column("{rig}/angle_rad/measured", "scalars", lambda m: m.angle_rad, _nodes, per_finger=True),
        Column("{rig}/force_n/measured", "scalars", lambda m: m.force_n, _nodes, per_finger=True),
        Column(HAND3D_MEASURED_ENTITY, "hand3d", lambda m: m.force_n),
    ),
    "target": (
        Column("{rig}/angle_rad/target", "scalars", lambda m: m.angle_rad[..., 0, :], _nodes, per_finger=True,
               suffix=" target"),
        Column("{rig}/force_n/target", "scalars", lambda m: m.force_n[..., 0, :], _nodes, per_finger=True,
               suffix=" target"),
        Column("{rig}/target/steady_prob", "scalars", lambda m: _one(m.steady_prob), lambda m: ("steady probability",)),
        Column(LATENCY_ENTITY.format(rig="{rig}", hop="capture_to_target"), "scalars",
               lambda m: _ms(m.t_infer_ns, m.t_capture_ns), lambda m: ("capture→target",)),
    ),
    "command": (
        Column("{rig}/command/setpoint", "scalars", lambda m: m.setpoint, _actuators),
        Column("{rig}/command/force_limit_n", "scalars", lambda m: m.force_limit_n, _actuators),
        Column(LATENCY_ENTITY.format(rig="{rig}", hop="capture_to_command"), "scalars",
               lambda m: _ms(m.t_command_ns, m.t_capture_ns), lambda m: ("capture→command",)),
    ),
    "hand/state": (
        Column("{rig}/hand/position", "scalars", lambda m: m.position, _actuators),
        Column("{rig}/hand/force_n", "scalars", lambda m: m.force_n, _actuators),
    ),
    "glove/raw/tactile": (Column("{rig}/raw/tactile/force_n", "scalars", lambda m: m.force_n, _nodes),),
    "glove/raw/mocap": (Column("{rig}/raw/mocap/angle_rad", "scalars", lambda m: m.angle_rad, lambda m: HAND_JOINTS),),
    "event": (Column("{rig}/events", "text", _event_text, level=_event_level),),
    "estop": (Column("{rig}/events", "text", _event_text, level=_event_level),),
    "recorder": (Column(RECORDER_ENTITY, "text", _event_text, level=_event_level),),
}


def route_of(key: str) -> tuple[str, str, str]:
    """(route name, rig, key tail) of a key: the ROUTES entry, or "" for keys the table does not know."""
    if key == RECORDER_TOPIC:
        return "recorder", "", ""
    try:
        k = keys.parse(key)
    except KeyExprError:
        parts = key.split("/")
        return "", parts[1] if len(parts) > 1 and parts[1] else "unknown", "/".join(parts[2:]) or "_"
    kind = f"{k.kind}/{k.name}" if k.kind == "glove/raw" else k.kind
    tail = kind if k.name is None else f"{k.kind}/{k.name}"
    return (kind if kind in ROUTES else ""), k.rig, tail


#: the pad colour scale: (fraction of FORCE_MAX_N, RGB) stops, blue -> cyan -> green -> yellow -> red
FORCE_STOPS: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (0.0, (40, 60, 200)), (0.25, (0, 170, 230)), (0.5, (60, 200, 80)), (0.75, (250, 210, 30)), (1.0, (220, 30, 30)))


def force_colors(force_n: np.ndarray, force_max_n: float = FORCE_MAX_N) -> np.ndarray:
    """(N, 3) uint8 on the FORCE_STOPS scale from 0 N to force_max_n (above: the top colour)."""
    x = np.clip(np.asarray(force_n, np.float64) / force_max_n, 0.0, 1.0)
    at = np.array([a for a, _c in FORCE_STOPS])
    rgb = np.array([c for _a, c in FORCE_STOPS], np.float64)
    return np.stack([np.interp(x, at, rgb[:, k]) for k in range(3)], axis=-1).round().astype(np.uint8)




def raw_text(payload: Message | bytes) -> str:
    """How a payload of a key the table does not know is shown: its msgpack content, else hex."""
    if isinstance(payload, (bytes, bytearray)):
        try:
            return repr(msgpack.unpackb(payload, raw=False))[:512]
        except Exception:  # noqa: BLE001 - not msgpack: show bytes
            return payload[:96].hex()
    return repr(payload)[:512]


class RrdSink:
    """Writes one .rrd file through the viewer's converter: `add` buffers decoded messages per key, `flush`
    sends them as column batches, `close` adds the glh blueprint and finalises the file."""

    def __init__(self, path: str | Path, recording_name: str | None = None, force_max_n: float = FORCE_MAX_N):
        from viewer.convert import Converter  # here, not at import: viewer.convert imports this module

        self.path = Path(path)
        self.rec = rr.RecordingStream(APPLICATION_ID, send_properties=True)
        self.rec.save(str(self.path))
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self.conv = Converter(self.rec, force_max_n=force_max_n)
        self.rows = 0
        self.skipped: dict[str, int] = {}
        self._pending: dict[str, tuple[list[Any], list[int]]] = {}
        self._raw: dict[str, tuple[list[bytes], list[int]]] = {}
        self._shown: tuple[frozenset[str], frozenset[str]] = (frozenset(), frozenset())
        self._t_sent = time.monotonic()

    def add(self, key: str, msg: Message, receive_ns: int) -> None:
        msgs, times = self._pending.setdefault(key, ([], []))
        msgs.append(msg)
        times.append(receive_ns)
        self.rows += 1

    def raw(self, key: str, payload: Message | bytes, receive_ns: int) -> None:
        """A key the table does not know: its payload as text."""
        msgs, times = self._raw.setdefault(key, ([], []))
        msgs.append(payload)  # type: ignore[arg-type]
        times.append(receive_ns)
        self.rows += 1

    def skip(self, key: str, reason: str) -> None:
        """A payload that did not decode: not logged, counted, warned about (first, then every WARN_EVERY)."""
        n = self.skipped[key] = self.skipped.get(key, 0) + 1
        if n == 1 or n % WARN_EVERY == 0:
            log.warning("rrd: skipped %d undecodable message(s) on %s (%s)", n, key, reason)

    def flush(self, force: bool = False) -> None:
        """Send what is buffered, if RRD_SEND_EVERY_S passed since the last send (or `force`)."""
        from viewer.columns import batch_of
        from viewer.convert import ORDER

        if not force and time.monotonic() - self._t_sent < RRD_SEND_EVERY_S:
            return
        self._t_sent = time.monotonic()
        pending, self._pending = self._pending, {}
        for key in sorted(pending, key=lambda k: (ORDER.get(route_of(k)[0], 1), k)):
            msgs, times = pending[key]
            route, rig, _tail = route_of(key)
            receive = np.array(times, np.int64)
            for idx in _same_shape(msgs):
                self.conv.add_batch(route, rig, batch_of([msgs[i] for i in idx]), receive[idx])
        raw, self._raw = self._raw, {}
        for key, (payloads, times) in raw.items():
            self.conv.add_raw(key, payloads, np.array(times, np.int64))
        shown = (frozenset(self.conv.stats.rigs), frozenset(self.conv.stats.entities))
        if shown != self._shown:  # the blueprint follows what has data (a file cut short still has one)
            from viewer.blueprint import blueprint

            self.rec.send_blueprint(blueprint(sorted(shown[0]), shown[1], self.conv.force_max_n))
            self._shown = shown

    def close(self) -> None:
        self.flush(force=True)
        self.rec.flush()
        self.rec.disconnect()


def _same_shape(msgs: list[Any]) -> list[np.ndarray]:
    """Indices of msgs grouped by their array shapes (an actuator count that changes starts a new group)."""
    groups: dict[tuple, list[int]] = {}
    for i, m in enumerate(msgs):
        sig = tuple(np.shape(getattr(m, f.name)) for f in dataclasses.fields(m)
                    if isinstance(getattr(m, f.name), (np.ndarray, tuple)))
        groups.setdefault((type(m), sig), []).append(i)
    return [np.array(g) for g in groups.values()]
