"""The `sim` glove source: the glove worn on the simulated demonstrator's hand, episode after episode.

    glh glove --source sim --rig demo --objects seen --duration 30

Each episode is a full physics run of edge.sim.episode (scripted demonstrator,
the object cycling through --objects, skeleton from --skeleton/--side); its
messages (events, 15 Hz GloveSample, 200 Hz raw tactile frames) are handed
out tick by tick, with capture times re-based on the publisher's clock.
Deterministic per --seed. 10 s per episode at the model rate of 15 Hz.

It lives here, not in edge.glove, because it runs the physics: edge.glove.source's registry names
it by string ("edge.sim.glove_source:SimSource") and imports it only when `--source sim` is chosen,
so edge.glove never imports edge.sim.
"""

from __future__ import annotations

from edge.glove.skeleton import default_skeleton_id
from edge.glove.source import GloveConfig, GloveSource
from edge.sim.episode import EpisodeSpec, run_episode
from protocol import objects as catalogue
from protocol.messages import GloveSample, Message


class SimSource(GloveSource):
    def __init__(self, cfg: GloveConfig):
        super().__init__(cfg)
        self.objects = catalogue.select(cfg.objects)
        self.skeleton = cfg.skeleton or default_skeleton_id(cfg.side)
        self.episode = -1
        self._pending: list[list[Message]] = []  # per tick: the messages up to and including its sample

    def _next_episode(self) -> None:
        self.episode += 1
        obj = self.objects[self.episode % len(self.objects)].name
        r = run_episode(EpisodeSpec(obj, self.skeleton, self.cfg.seed, self.episode, self.cfg.rig, raw=self.cfg.raw))
        tick: list[Message] = []
        for m in r.messages:
            tick.append(m)
            if isinstance(m, GloveSample):
                self._pending.append(tick)
                tick = []
        if tick:  # the stop event rides with the last sample
            self._pending[-1].extend(tick)

    def step(self, t_capture_ns: int) -> list[Message]:
        if not self._pending:
            self._next_episode()
        msgs = self._pending.pop(0)
        sample_t = next(m.t_capture_ns for m in reversed(msgs) if isinstance(m, GloveSample))
        for m in msgs:
            m.t_capture_ns = max(0, t_capture_ns + (m.t_capture_ns - sample_t))
        return msgs
