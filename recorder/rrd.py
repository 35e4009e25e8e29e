"""The Rerun side of the recorder: decoded messages -> entity paths from one table, batched with send_columns.

    python -c "from recorder.rrd import ROUTES; print('\\n'.join(f'{k:20} {[c.entity for c in v]}' for k, v in ROUTES.items()))"

`ROUTES` maps a key kind to the columns it feeds; every entity path is a
template over the rig and lives only here (the viewer reads the same table).
Rows are buffered per entity and sent with `send_columns` at every flush
(one `rr.log` row costs ~100 µs, too slow for raw tactile frames), on two
timelines: `capture_time` (the message's t_capture_ns) and `receive_time`.

    <rig>/angle_rad/measured   θ per node (25 series)      glove/sample
    <rig>/angle_rad/target     θ̂ first horizon step         target
    <rig>/force_n/measured     h per node                   glove/sample
    <rig>/force_n/target       ĥ first horizon step         target
    <rig>/pads                 3D pads, radius/colour = h   glove/sample (positions static, per side)
    <rig>/target/steady_prob   b̂                            target
    <rig>/latency_ms/<hop>     capture -> target, -> command target, command
    <rig>/command/setpoint     per actuator                 command
    <rig>/command/force_limit_n
    <rig>/hand/position        per actuator, read back      hand/state
    <rig>/hand/force_n
    <rig>/raw/tactile/force_n  raw frames at native rate    glove/raw/tactile
    <rig>/raw/mocap/angle_rad  20 hand joints               glove/raw/mocap
    <rig>/events               text log                     event, estop
    recorder/events            gaps, undecodable payloads   recorder/event
    <rig>/unknown/<key tail>   raw text of unknown keys     anything else

The viewer (viewer/convert.py) adds, from the same messages:

    <rig>/hand3d/measured/{pads,bones}   3D hand by forward kinematics    glove/sample
    <rig>/hand3d/target/{pads,bones}     the model's next step, faded     target (+ the rig's bones)
    <entity>/<finger>                    the node series split per finger
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np
import rerun as rr

from protocol import keys
from protocol.errors import KeyExprError
from protocol.messages import Event, Message
from protocol.topology import HAND_JOINTS, NODE_NAMES, pad_position_m

log = logging.getLogger("glh.record.rrd")

APPLICATION_ID = "glh"
CAPTURE_TIMELINE = "capture_time"
RECEIVE_TIMELINE = "receive_time"
RECORDER_TOPIC = "recorder/event"
RECORDER_ENTITY = "recorder/events"
UNKNOWN_ENTITY = "{rig}/unknown/{tail}"
#: latency of one hop (capture -> target, capture -> command), ms
LATENCY_ENTITY = "{rig}/latency_ms/{hop}"
#: the viewer's 3D hand (forward kinematics, viewer/hand3d.py): `pads` and `bones` under each
HAND3D_MEASURED_ENTITY = "{rig}/hand3d/measured"
HAND3D_TARGET_ENTITY = "{rig}/hand3d/target"
#: per-finger split of the 25-node series (the viewer's per-finger plots)
FINGER_ENTITY = "{entity}/{finger}"
PAD_RADIUS_M = 0.004
#: pad colour scale: 0 N (blue) .. FORCE_MAX_N (red); grasp forces are ~1-9 N
FORCE_MAX_N = 10.0
PAD_RADIUS_PER_N = 0.0006
WARN_EVERY = 1000

ColumnKind = Literal["scalars", "pads", "text"]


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
        Column("{rig}/angle_rad/measured", "scalars", lambda m: m.angle_rad, _nodes),
        Column("{rig}/force_n/measured", "scalars", lambda m: m.force_n, _nodes),
        Column("{rig}/pads", "pads", lambda m: m.force_n),
    ),
    "target": (
        Column("{rig}/angle_rad/target", "scalars", lambda m: m.angle_rad[..., 0, :], _nodes),
        Column("{rig}/force_n/target", "scalars", lambda m: m.force_n[..., 0, :], _nodes),
        Column("{rig}/target/steady_prob", "scalars", lambda m: _one(m.steady_prob), lambda m: ("steady_prob",)),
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


def force_colors(force_n: np.ndarray, force_max_n: float = FORCE_MAX_N) -> np.ndarray:
    """(N, 3) uint8: blue (0 N) -> red (force_max_n)."""
    x = np.clip(force_n / force_max_n, 0.0, 1.0)
    return np.stack([255 * x, 80 * (1 - x), 255 * (1 - x)], axis=-1).astype(np.uint8)


_force_colors = force_colors


def raw_text(payload: Message | bytes) -> str:
    """How a payload of a key the table does not know is shown: its msgpack content, else hex."""
    if isinstance(payload, (bytes, bytearray)):
        try:
            return repr(msgpack.unpackb(payload, raw=False))[:512]
        except Exception:  # noqa: BLE001 - not msgpack: show bytes
            return payload[:96].hex()
    return repr(payload)[:512]


@dataclass
class _Buffer:
    column: Column
    entity: str
    capture_ns: list[int] = field(default_factory=list)
    receive_ns: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    width: int | None = None


class RrdSink:
    """Writes one .rrd file; `add` buffers, `flush` sends columns, `close` finalises the file."""

    def __init__(self, path: str | Path, recording_name: str | None = None):
        self.path = Path(path)
        self.rec = rr.RecordingStream(APPLICATION_ID, send_properties=True)
        self.rec.save(str(self.path))
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self.rows = 0
        self.skipped: dict[str, int] = {}
        self._buffers: dict[tuple[str, str], _Buffer] = {}
        self._named: set[str] = set()
        self._pads_side: dict[str, str] = {}

    def add(self, key: str, msg: Message, receive_ns: int) -> None:
        route, rig, tail = route_of(key)
        if not route:
            self.raw(key, msg, receive_ns)
            return
        t_cap = int(getattr(msg, "t_capture_ns", receive_ns))
        for col in ROUTES[route]:
            entity = col.entity.format(rig=rig)
            buf = self._buffers.get((entity, col.kind))
            if buf is None:
                buf = self._buffers[(entity, col.kind)] = _Buffer(col, entity)
            value = col.value(msg)
            if col.kind == "scalars":
                value = np.asarray(value, np.float64)
                if buf.width is not None and value.shape[0] != buf.width:  # actuator count changed: send first
                    self._send(buf)
                buf.width = value.shape[0]
                if entity not in self._named and col.names is not None:
                    self.rec.log(entity, rr.SeriesLines(names=list(col.names(msg))), static=True)
                    self._named.add(entity)
            elif col.kind == "pads" and entity not in self._pads_side:
                side = getattr(msg, "side", "right")
                self._pads_side[entity] = side
                self.rec.log(entity, rr.Points3D(pad_position_m(side), labels=list(NODE_NAMES)), static=True)
            elif col.kind == "text":
                value = (value, col.level(msg) if col.level else "INFO")
            buf.capture_ns.append(t_cap)
            buf.receive_ns.append(receive_ns)
            buf.values.append(value)
        self.rows += 1

    def raw(self, key: str, payload: Message | bytes, receive_ns: int) -> None:
        """A key the table does not know: its payload as text."""
        _r, rig, tail = route_of(key)
        entity = UNKNOWN_ENTITY.format(rig=rig, tail=tail)
        text = raw_text(payload)
        buf = self._buffers.get((entity, "text"))
        if buf is None:
            buf = self._buffers[(entity, "text")] = _Buffer(Column(entity, "text", str), entity)
        buf.capture_ns.append(receive_ns)
        buf.receive_ns.append(receive_ns)
        buf.values.append((text, "DEBUG"))
        self.rows += 1

    def skip(self, key: str, reason: str) -> None:
        """A payload that did not decode: not logged, counted, warned about (first, then every WARN_EVERY)."""
        n = self.skipped[key] = self.skipped.get(key, 0) + 1
        if n == 1 or n % WARN_EVERY == 0:
            log.warning("rrd: skipped %d undecodable message(s) on %s (%s)", n, key, reason)

    def flush(self) -> None:
        for buf in self._buffers.values():
            if buf.values:
                self._send(buf)

    def _send(self, buf: _Buffer) -> None:
        n = len(buf.values)
        indexes = [rr.TimeColumn(CAPTURE_TIMELINE, timestamp=np.array(buf.capture_ns, dtype="datetime64[ns]")),
                   rr.TimeColumn(RECEIVE_TIMELINE, timestamp=np.array(buf.receive_ns, dtype="datetime64[ns]"))]
        kind = buf.column.kind
        if kind == "scalars":
            values = np.stack(buf.values)  # (N, K)
            columns = rr.Scalars.columns(scalars=values.ravel()).partition([values.shape[1]] * n)
        elif kind == "pads":
            force = np.stack(buf.values).astype(np.float32)  # (N, 25)
            columns = rr.Points3D.columns(radii=(PAD_RADIUS_M + PAD_RADIUS_PER_N * force).ravel(),
                                          colors=_force_colors(force.ravel())).partition([force.shape[1]] * n)
        else:
            columns = rr.TextLog.columns(text=[v[0] for v in buf.values], level=[v[1] for v in buf.values])
        rr.send_columns(buf.entity, indexes=indexes, columns=columns, recording=self.rec)
        buf.capture_ns.clear()
        buf.receive_ns.clear()
        buf.values.clear()

    def close(self) -> None:
        self.flush()
        self.rec.flush()
        self.rec.disconnect()
