"""The `replay` glove: re-publish a recording's glove stream (samples, raw frames, events) with its spacing.

    glh glove --source replay --from recordings/ --episode 0 --speed 2 --rig demo

Reads a recording (`glh record` output: one .mcap, or a directory of rotated
parts) through recorder.read, takes the glove stream of one rig —
`glh/<rig>/glove/sample`, `glh/<rig>/glove/raw/*` and `glh/<rig>/event` —
either the whole recording (the first rig that has glove samples) or one
episode (`--episode N`, its index in `Recording.episodes()`), and hands the
messages out at every tick whose time they have reached: recording time runs
at `--speed` × wall time from the first message. Messages are re-stamped for
the live bus: `rig` becomes `--rig`, `t_capture_ns` keeps its original offset
from the start divided by the speed; the publisher gives every key a fresh
`seq`. Raw frames keep their spacing to the tick (`--rate 200` for finer
pacing). When the recording ends the source is `exhausted` and the publisher
stops.
"""

from __future__ import annotations

import dataclasses
import logging

from edge.glove.source import GloveConfig, GloveSource
from protocol.errors import GlhError, SourceError
from protocol.messages import Event, GloveSample, Message

log = logging.getLogger("glh.glove.replay")


class ReplaySource(GloveSource):
    """Replays a recorded glove stream; see the module docstring."""

    def __init__(self, cfg: GloveConfig):
        super().__init__(cfg)
        self._messages: list[Message] = []
        self._next = 0
        self._wall0_ns: int | None = None
        self._rec0_ns = 0
        self.source_rig: str | None = None

    def open(self) -> None:
        from recorder.read import Recording  # the reading API: the one way recordings are read

        try:
            rec = Recording(self.cfg.replay_from or "")
            t0, t1 = None, None
            if self.cfg.episode is not None:
                ep = rec.episode(self.cfg.episode)
                self.source_rig, t0, t1 = ep.rig, ep.t_start_ns, ep.t_end_ns
            msgs: list[Message] = []
            for key, _log, msg in rec.messages("glh/*/glove/**"):
                rig = key.split("/")[1]
                if self.source_rig is None and isinstance(msg, GloveSample):
                    self.source_rig = rig
                if rig == self.source_rig and (self.cfg.raw or isinstance(msg, GloveSample)):
                    msgs.append(msg)
            events = [m for k, _l, m in rec.messages(f"glh/{self.source_rig}/event")] if self.source_rig else []
        except GlhError as e:
            raise SourceError(f"--from {self.cfg.replay_from}: {e}") from None
        msgs = [m for m in msgs if m.rig == self.source_rig] + events
        lo = t0 if t0 is not None else -1
        hi = t1 if t1 is not None else 2**63 - 1
        msgs = [m for m in msgs if lo <= m.t_capture_ns <= hi
                and (isinstance(m, Event) or m.t_capture_ns < hi or t1 is None)]
        if not any(isinstance(m, GloveSample) for m in msgs):
            what = f"episode {self.cfg.episode}" if self.cfg.episode is not None else "the recording"
            raise SourceError(f"--from {self.cfg.replay_from}: {what} has no glove samples to replay")
        rank = {Event: 0, GloveSample: 2}
        msgs.sort(key=lambda m: (m.t_capture_ns, rank.get(type(m), 1)))
        self._messages = msgs
        self._rec0_ns = msgs[0].t_capture_ns
        log.info("replaying %d messages of rig %s (%.1f s at %.2gx) as rig %s", len(msgs), self.source_rig,
                 (msgs[-1].t_capture_ns - self._rec0_ns) / 1e9, self.cfg.speed, self.cfg.rig)

    @property
    def exhausted(self) -> bool:
        return bool(self._messages) and self._next >= len(self._messages)

    def step(self, t_capture_ns: int) -> list[Message]:
        if self._wall0_ns is None:
            self._wall0_ns = t_capture_ns
        speed = self.cfg.speed
        horizon = self._rec0_ns + (t_capture_ns - self._wall0_ns) * speed
        out: list[Message] = []
        msgs = self._messages
        while self._next < len(msgs) and msgs[self._next].t_capture_ns <= horizon:
            m = msgs[self._next]
            t_new = self._wall0_ns + int((m.t_capture_ns - self._rec0_ns) / speed)
            out.append(dataclasses.replace(m, rig=self.cfg.rig, t_capture_ns=t_new))  # type: ignore[type-var]
            self._next += 1
        return out

    def stats(self) -> dict[str, int | float]:
        return {"replayed": self._next, "left": len(self._messages) - self._next}
