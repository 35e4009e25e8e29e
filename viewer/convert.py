"""Recorded or live glh messages -> a Rerun recording stream, column by column (`send_columns`).

    python -m viewer.cli recordings/ --save /tmp/session.rrd

`Converter(rec)` takes payloads grouped by key (`add(key, payloads,
receive_ns)`) and sends each batch with one `send_columns` per entity: the
columns of `recorder.rrd.ROUTES` (the entity table the recorder writes too),
the node series split per finger, and the 3D hand by forward kinematics
(measured, and the model's next step faded). Keys the table does not know
are shown raw as text; payloads that do not decode are counted and warned
about, never shown. `convert(recording, rec, episode)` replays an MCAP
recording (rotated, recovered or truncated files: whatever `Recording`
reads) on the recorder's two timelines, `capture_time` and `receive_time`.
"""

from __future__ import annotations

import logging
import threading
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import rerun as rr

from protocol.topology import FINGERS, NODE_INDEX, NODE_NAMES
from recorder.read import Recording
from recorder.rrd import (CAPTURE_TIMELINE, FINGER_ENTITY, FORCE_MAX_N, FRAME_TIMELINE, HAND3D_LEGEND_ENTITY,
                          HAND3D_TARGET_ENTITY, PAD_RADIUS_M, PAD_RADIUS_PER_N, RECEIVE_TIMELINE, ROUTES, TIME_TIMELINE,
                          UNKNOWN_ENTITY, Column, force_colors, raw_text, route_of)
from viewer.columns import decode_batch
from viewer.hand3d import forward

log = logging.getLogger("glh.view")

#: rows per send_columns call (bounds memory on long sessions; Rerun chunks them anyway)
SEND_ROWS = 20_000
#: finger -> base colour (RGB) of its colour family; nodes get shades of it, distal darkest
FINGER_COLORS: dict[str, tuple[int, int, int]] = {
    "thumb": (214, 39, 40), "index": (255, 127, 14), "middle": (44, 160, 44),
    "ring": (31, 119, 180), "pinky": (148, 103, 189), "palm": (127, 127, 127),
}
#: series style by the last part of an entity template: (line width, opacity 0..1)
SERIES_STYLE: dict[str, tuple[float, float]] = {"measured": (2.0, 1.0), "target": (1.5, 0.45)}
#: the model's next step as a ghost: small pads (coloured by the target force) on thin light-blue bones;
#: opaque (Rerun draws translucent points and lines darker, hiding the measured hand behind them)
TARGET_STYLE = {"pad_radius_m": 0.0025, "radius_per_n": 0.0, "bone": (150, 185, 235), "bone_radius_m": 0.0008}
MEASURED_STYLE = {"pad_radius_m": PAD_RADIUS_M, "radius_per_n": PAD_RADIUS_PER_N, "bone": (200, 200, 200),
                  "bone_radius_m": 0.0015}
#: the colour scale in the 3D view: LEGEND_STEPS pads on a vertical bar behind the back of the hand (m)
LEGEND_STEPS = 11
LEGEND_Y_M = (0.01, 0.12)
LEGEND_Z_M = -0.05
LEGEND_RADIUS_M = 0.004


def node_colors(nodes: tuple[str, ...], alpha: float = 1.0) -> list[tuple[int, int, int, int]]:
    """A colour per node: its finger's family, lighter toward the palm."""
    out = []
    for n in nodes:
        finger = next(f for f, ns in FINGERS.items() if n in ns)
        k = FINGERS[finger].index(n) / max(len(FINGERS[finger]) - 1, 1)
        base = np.array(FINGER_COLORS[finger], float)
        rgb = base + (255 - base) * 0.55 * k
        out.append((*rgb.astype(int).tolist(), int(255 * alpha)))
    return out


def finger_entities(entity: str) -> dict[str, str]:
    return {f: FINGER_ENTITY.format(entity=entity, finger=f) for f in FINGERS}


@dataclass
class Stats:
    rows: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    unknown: int = 0
    keys: set[str] = field(default_factory=set)
    rigs: set[str] = field(default_factory=set)
    actuators: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: entities that received data worth a panel (series: some value not 0; text and 3D: any row)
    entities: set[str] = field(default_factory=set)


def _row(batch: SimpleNamespace, j: int) -> SimpleNamespace:
    return SimpleNamespace(**{k: v[j] for k, v in vars(batch).items() if k not in ("index", "n")})


class Converter:
    """Sends batches of one key's payloads to a RecordingStream; see the module docstring.

    `force_max_n`: top of the pad colour scale. `t0_ns`: capture time of `time_s` = 0 (default: per rig,
    the first message seen).
    """

    def __init__(self, rec: rr.RecordingStream, force_max_n: float = FORCE_MAX_N, t0_ns: int | None = None):
        self.rec = rec
        self.force_max_n = force_max_n
        self.stats = Stats()
        self._t0_ns = t0_ns
        self._t0: dict[str, int] = {}  # rig -> capture time of time_s = 0
        self._frame_t: dict[str, np.ndarray] = {}  # rig -> sorted capture times of its glove samples
        self._static: set[str] = set()
        self._skeleton: dict[str, tuple[np.ndarray, str]] = {}  # rig -> (bone lengths (25,), side)
        #: ROUTES column kind -> how a batch of it is sent
        self._senders: dict[str, Callable[[Column, str, SimpleNamespace, list[rr.TimeColumn]], None]] = {
            "scalars": self._scalars, "hand3d": self._hand, "text": self._text}
        #: key route -> what the viewer derives beyond ROUTES
        self._derived: dict[str, Callable[[str, SimpleNamespace, list[rr.TimeColumn]], None]] = {
            "target": self._target_hand}

    # -- input -------------------------------------------------------------------------------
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

    def add_batch(self, route: str, rig: str, batch: SimpleNamespace, receive_ns: np.ndarray) -> None:
        if rig:
            self.stats.rigs.add(rig)
        if route == "glove/sample":
            self._skeleton[rig] = (np.asarray(batch.bone_length_m[-1]), str(batch.side[-1]))
            self._legend(rig)
        if route in ("command", "hand/state") and batch.n:
            self.stats.actuators.setdefault(rig, tuple(batch.actuator_names[0]))
        t_cap = np.asarray(batch.t_capture_ns, np.int64)
        times = [rr.TimeColumn(CAPTURE_TIMELINE, timestamp=t_cap.astype("datetime64[ns]")),
                 rr.TimeColumn(RECEIVE_TIMELINE, timestamp=np.asarray(receive_ns, "datetime64[ns]"))]
        if rig:  # time_s and frame: per rig (the recorder's own events run on its clock, not the rig's)
            times += self._relative(rig, route, t_cap)
        for col in ROUTES[route]:
            self._senders[col.kind](col, col.entity.format(rig=rig), batch, times)
        derive = self._derived.get(route)
        if derive:
            derive(rig, batch, times)
        self.stats.rows += batch.n

    def add_raw(self, key: str, payloads: list[Any], receive_ns: np.ndarray) -> None:
        """Payloads of a key the table does not know: shown as text on the receive time."""
        _r, rig, tail = route_of(key)
        entity = UNKNOWN_ENTITY.format(rig=rig, tail=tail)
        t = np.asarray(receive_ns, "datetime64[ns]")
        self._send(entity, [rr.TimeColumn(CAPTURE_TIMELINE, timestamp=t),
                            rr.TimeColumn(RECEIVE_TIMELINE, timestamp=t)],
                   rr.TextLog.columns(text=[raw_text(p) for p in payloads], level=["DEBUG"] * len(payloads)))
        self.stats.unknown += len(payloads)
        self.stats.entities.add(entity)

    def _relative(self, rig: str, route: str, t_cap: np.ndarray) -> list[rr.TimeColumn]:
        t0 = self._t0.setdefault(rig, self._t0_ns if self._t0_ns is not None else int(t_cap.min()))
        known = self._frame_t.get(rig, np.zeros(0, np.int64))
        if route == "glove/sample":
            known = self._frame_t[rig] = np.union1d(known, t_cap)
        frame = np.maximum(np.searchsorted(known, t_cap, side="right") - 1, 0)
        return [rr.TimeColumn(TIME_TIMELINE, duration=(t_cap - t0) / 1e9),
                rr.TimeColumn(FRAME_TIMELINE, sequence=frame)]

    # -- senders -------------------------------------------------------------------------------
    def _once(self, entity: str, archetype: Any) -> None:
        if entity not in self._static:
            self.rec.log(entity, archetype, static=True)
            self._static.add(entity)

    def _scalars(self, col: Column, entity: str, batch: SimpleNamespace, times: list[rr.TimeColumn]) -> None:
        values = np.asarray(col.value(batch), np.float64).reshape(batch.n, -1)  # (N, K)
        names = tuple(col.names(_row(batch, 0))) if col.names else tuple(str(i) for i in range(values.shape[1]))
        width, alpha = SERIES_STYLE.get(col.entity.rsplit("/", 1)[-1], (1.5, 1.0))
        if col.per_finger:  # the 25 node series: one entity per finger, colours by finger family
            for finger, sub in finger_entities(entity).items():
                idx = [NODE_INDEX[n] for n in FINGERS[finger]]
                self._once(sub, rr.SeriesLines(names=[f"{n}{col.suffix}" for n in FINGERS[finger]],
                                               colors=node_colors(FINGERS[finger], alpha), widths=[width] * len(idx)))
                self._send_series(sub, times, values[:, idx])
            return
        self._once(entity, rr.SeriesLines(names=[f"{n}{col.suffix}" for n in names], widths=[width] * len(names)))
        self._send_series(entity, times, values)

    def _send_series(self, entity: str, times: list[rr.TimeColumn], values: np.ndarray) -> None:
        if entity not in self.stats.entities and np.any(values[np.isfinite(values)] != 0):
            self.stats.entities.add(entity)
        self._send(entity, times, rr.Scalars.columns(scalars=values.ravel()).partition([values.shape[1]] * len(values)))

    def _text(self, col: Column, entity: str, batch: SimpleNamespace, times: list[rr.TimeColumn]) -> None:
        rows = [_row(batch, j) for j in range(batch.n)]
        levels = [col.level(r) if col.level else "INFO" for r in rows]
        self._send(entity, times, rr.TextLog.columns(text=[col.value(r) for r in rows], level=levels))
        self.stats.entities.add(entity)

    def _hand(self, col: Column, entity: str, batch: SimpleNamespace, times: list[rr.TimeColumn]) -> None:
        """The measured hand: pads at their forward-kinematics positions, size and colour = force."""
        self._pose(entity, np.asarray(batch.bone_length_m), np.asarray(batch.angle_rad), np.asarray(batch.force_n),
                   str(batch.side[0]), MEASURED_STYLE, times)

    def _target_hand(self, rig: str, batch: SimpleNamespace, times: list[rr.TimeColumn]) -> None:
        """The model's next step, faded; bones of the rig's glove (right-hand 18.5 cm proportions until seen)."""
        bones, side = self._skeleton.get(rig, (np.full(len(NODE_NAMES), 0.035, np.float32), "right"))
        self._pose(HAND3D_TARGET_ENTITY.format(rig=rig), bones, batch.angle_rad[:, 0, :], batch.force_n[:, 0, :],
                   side, TARGET_STYLE, times)

    def _legend(self, rig: str) -> None:
        """The pad colour scale beside the hand (static): a bar of pads from 0 N to force_max_n, ticks labelled."""
        entity = HAND3D_LEGEND_ENTITY.format(rig=rig)
        if entity in self._static:
            return
        steps = np.linspace(0.0, self.force_max_n, LEGEND_STEPS)
        pos = np.stack([np.zeros(LEGEND_STEPS), np.linspace(*LEGEND_Y_M, LEGEND_STEPS),
                        np.full(LEGEND_STEPS, LEGEND_Z_M)], axis=1)
        ticks = {0, LEGEND_STEPS // 2, LEGEND_STEPS - 1}
        labels = [f"{f:g} N" if i in ticks else "" for i, f in enumerate(steps)]
        self._once(entity, rr.Points3D(pos, colors=force_colors(steps, self.force_max_n), radii=LEGEND_RADIUS_M,
                                       labels=labels, show_labels=True))
        self.stats.entities.add(entity)

    def _pose(self, base: str, bones: np.ndarray, angle: np.ndarray, force: np.ndarray, side: str,
              style: dict[str, Any], times: list[rr.TimeColumn]) -> None:
        n = len(angle)
        pads, strips = forward(bones, angle, side)  # (N, 25, 3), [(N, L, 3)]
        f = np.asarray(force, np.float32)
        self._once(f"{base}/pads", rr.Points3D.from_fields(labels=list(NODE_NAMES), show_labels=False))
        self._send(f"{base}/pads", times, rr.Points3D.columns(
            positions=pads.reshape(-1, 3), radii=(style["pad_radius_m"] + style["radius_per_n"] * np.clip(f, 0, None)
                                                  ).ravel(),
            colors=force_colors(f.ravel(), self.force_max_n)).partition([pads.shape[1]] * n))
        self._once(f"{base}/bones", rr.LineStrips3D.from_fields(colors=[style["bone"]], radii=[style["bone_radius_m"]]))
        per_row = [s for j in range(n) for s in (st[j] for st in strips)]
        self._send(f"{base}/bones", times, rr.LineStrips3D.columns(strips=per_row).partition([len(strips)] * n))
        self.stats.entities.update((f"{base}/pads", f"{base}/bones"))

    def _send(self, entity: str, times: list[rr.TimeColumn], columns: Any) -> None:
        rr.send_columns(entity, indexes=times, columns=columns, recording=self.rec)


#: routes converted first: the target hand takes its bone lengths from the glove samples
ORDER = {"glove/sample": 0}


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
