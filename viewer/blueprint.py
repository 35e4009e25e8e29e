"""The viewer's layout, built in code: one screen per rig that reads at a glance.

    python -c "from viewer.blueprint import blueprint; print(blueprint(['demo']))"

    ┌──────────────┬───────────────────────────────────────────────┐
    │  3D hand     │ θ per finger: measured (solid) / target (faded)│
    │  (pads: size │ thumb │ index │ middle │ ring │ pinky │ palm   │
    │  + colour =  ├───────────────────────────────────────────────┤
    │  force)      │ h per finger, the same                         │
    ├──────────────┼───────────────┬──────────────┬────────────────┤
    │  events      │ commands      │ steady b̂     │ latency / hop  │
    └──────────────┴───────────────┴──────────────┴────────────────┘

Entity paths come from `recorder.rrd` (the one table); the time series run on
the `capture_time` timeline, `receive_time` is the other one in the time panel.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from protocol.topology import FINGERS
from recorder.rrd import CAPTURE_TIMELINE, FINGER_ENTITY, HAND3D_MEASURED_ENTITY, HAND3D_TARGET_ENTITY, \
    LATENCY_ENTITY, RECORDER_ENTITY

#: the node-series entities shown per finger: (quantity title, measured, target)
NODE_SERIES: tuple[tuple[str, str, str], ...] = (
    ("θ rad", "{rig}/angle_rad/measured", "{rig}/angle_rad/target"),
    ("h N", "{rig}/force_n/measured", "{rig}/force_n/target"),
)
COMMAND_ENTITIES = ("{rig}/command/setpoint", "{rig}/hand/position")
STEADY_ENTITY = "{rig}/target/steady_prob"
EVENTS_ENTITY = "{rig}/events"


def _finger_row(rig: str, title: str, measured: str, target: str) -> rrb.Container:
    views = [rrb.TimeSeriesView(
        name=f"{finger} {title}",
        contents=[FINGER_ENTITY.format(entity=e.format(rig=rig), finger=finger) for e in (measured, target)],
        plot_legend=rrb.PlotLegend(visible=False)) for finger in FINGERS]
    return rrb.Horizontal(*views)


def rig_layout(rig: str) -> rrb.Container:
    hand = rrb.Spatial3DView(
        name=f"{rig} hand",
        contents=[f"{HAND3D_MEASURED_ENTITY.format(rig=rig)}/**", f"{HAND3D_TARGET_ENTITY.format(rig=rig)}/**"],
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(0.0, -0.10, 0.32),
                                       look_target=(0.0, 0.09, 0.0), eye_up=(0.0, 1.0, 0.0)),
        line_grid=rrb.LineGrid3D(visible=False))
    events = rrb.TextLogView(name=f"{rig} events", contents=[EVENTS_ENTITY.format(rig=rig), RECORDER_ENTITY])
    series = [_finger_row(rig, *s) for s in NODE_SERIES]
    bottom = rrb.Horizontal(
        rrb.TimeSeriesView(name="commands / hand", contents=[f"{e.format(rig=rig)}/**" for e in COMMAND_ENTITIES]),
        rrb.TimeSeriesView(name="steady b̂", contents=[STEADY_ENTITY.format(rig=rig)]),
        rrb.TimeSeriesView(name="latency ms", contents=[LATENCY_ENTITY.format(rig=rig, hop="**")]),
    )
    return rrb.Horizontal(
        rrb.Vertical(hand, events, row_shares=[3, 1]),
        rrb.Vertical(*series, bottom),
        column_shares=[1, 2], name=rig)


def blueprint(rigs: list[str] | tuple[str, ...]) -> rrb.Blueprint:
    """One tab per rig (a single rig: its layout alone), the time panel on capture time."""
    layouts = [rig_layout(r) for r in sorted(rigs)] or [rrb.Spatial3DView(name="waiting for data")]
    root = layouts[0] if len(layouts) == 1 else rrb.Tabs(*layouts)
    return rrb.Blueprint(root, rrb.TimePanel(timeline=CAPTURE_TIMELINE, state="expanded"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         collapse_panels=False)
