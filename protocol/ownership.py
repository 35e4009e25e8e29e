"""Who published a sample, and which publisher owns a stream: one owner per stream at a time.

    python -c "from protocol.ownership import StreamOwner as S; o = S(1.0, clock=lambda: 0.0); \
        o.accept('r', 'A'); print(o.admit('r', 'A'), o.admit('r', 'B'))"

`publisher_id(sample)` is the Zenoh id of the session that published a sample
(from its timestamp; None when the sample carries none: timestamping off).
`StreamOwner` keeps, per stream (a rig's glove samples), the publisher whose
samples are used: the first one seen, or — when `holders(stream)` (a
`TokenView`) names the holders of the stream's liveliness token — the first
one that holds it; with `require`, nobody without the token. The owner keeps
the stream while it publishes; after `timeout_s` of silence (or at once when
it no longer holds the token and another does) the next valid publisher
takes it over. Everything from anyone else is refused by `admit()` before it
is decoded, so a foreign or flooding publisher costs a dictionary look-up.
The clock is injectable.
"""

from __future__ import annotations

import time
from collections.abc import Callable


def publisher_id(sample) -> str | None:
    """The Zenoh id of the publishing session (from the sample's timestamp), or None."""
    ts = getattr(sample, "timestamp", None)
    return str(ts.get_id()) if ts is not None else None


_NOBODY = object()  # no owner yet (None is a publisher: one without timestamps)


class StreamOwner:
    """See the module docstring. Not thread-safe on its own: callers hold their lock."""

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic,
                 holders: Callable[[str], frozenset[str] | None] | None = None, require: bool = False):
        self.timeout_s, self.clock, self.holders, self.require = timeout_s, clock, holders, require
        self.owner: dict[str, str | None] = {}  # stream -> publisher
        self.t_last: dict[str, float] = {}  # stream -> clock() of the owner's last valid sample
        self.handovers = 0

    def admit(self, stream: str, publisher: str | None) -> bool:
        """May `publisher`'s sample on `stream` be decoded? (True for the owner or a candidate to own it.)"""
        owner = self.owner.get(stream, _NOBODY)
        if owner == publisher and not self.require:
            return True
        held = self.holders(stream) if self.holders is not None else None
        if owner is not _NOBODY:
            if owner == publisher:  # require: the owner still holds the token (or no router to ask)
                return held is None or publisher in held
            silent = self.clock() - self.t_last.get(stream, -float("inf")) >= self.timeout_s
            lost = bool(held and owner not in held)  # another holds the token, the owner no longer does
            if not (silent or lost):
                return False
        return self._may_hold(held, publisher)

    def _may_hold(self, held: frozenset[str] | None, publisher: str | None) -> bool:
        if not held:  # no router to ask, or nobody holds the token (yet): the first publisher, unless required
            return not self.require
        return publisher in held

    def accept(self, stream: str, publisher: str | None) -> bool:
        """A valid sample of `publisher` on `stream` (admitted): it owns the stream now. True on a handover."""
        changed = self.owner.get(stream, publisher) != publisher
        if stream not in self.owner or changed:
            self.owner[stream] = publisher
            self.handovers += changed
        self.t_last[stream] = self.clock()
        return changed

    def forget(self, stream: str) -> None:
        self.owner.pop(stream, None)
        self.t_last.pop(stream, None)


class TokenView:
    """Which sessions hold `glh/<rig>/alive/<role>`, per rig, as the routers' admin space reports it.

    One query `@/*/router/token/glh/*/alive/<role>` every `refresh_s` and whenever such a token appears or
    goes (a liveliness subscriber); a reply counts only when the replier is the router its key names (a rogue
    queryable cannot vouch for itself). `holders(rig)`: the set of Zenoh ids (empty: no holder), or None while
    no router has answered (peer-to-peer without a router: no such information). Thread-safe reads.
    """

    def __init__(self, session, role: str, refresh_s: float = 1.0, timeout_s: float = 1.0):
        import threading

        self.session, self.role, self.refresh_s, self.timeout_s = session, role, refresh_s, timeout_s
        self._view: dict[str, frozenset[str]] | None = None
        self._wake, self._stop = threading.Event(), threading.Event()
        self.refreshes = 0
        self._sub = session.liveliness().declare_subscriber(f"glh/*/alive/{role}", lambda _s: self._wake.set())
        self._thread = threading.Thread(target=self._run, name=f"glh-tokens-{role}", daemon=True)
        self._thread.start()

    def holders(self, rig: str) -> frozenset[str] | None:
        view = self._view
        return None if view is None else view.get(rig, frozenset())

    def refresh(self) -> None:
        import json

        import zenoh

        found: dict[str, set[str]] = {}
        answered = False
        for rep in self.session.get(f"@/*/router/token/glh/*/alive/{self.role}", target=zenoh.QueryTarget.ALL,
                                    consolidation=zenoh.ConsolidationMode.NONE, timeout=self.timeout_s):
            ok = rep.ok
            if ok is None:
                continue
            parts = str(ok.key_expr).split("/")  # @/<router>/router/token/glh/<rig>/alive/<role>
            replier = getattr(rep, "replier_id", None)
            if len(parts) != 8 or replier is None or str(replier.zid) != parts[1]:
                continue
            try:
                d = json.loads(ok.payload.to_bytes())
            except ValueError:
                continue
            if not isinstance(d, dict):
                continue
            answered = True
            ids = [z for f in ("clients", "peers") if isinstance(d.get(f), list) for z in d[f]]
            found.setdefault(parts[5], set()).update(str(z) for z in ids if isinstance(z, str))
        if answered or self._router_present():
            self._view = {r: frozenset(z) for r, z in found.items()}
        self.refreshes += 1

    def _router_present(self) -> bool:
        try:
            return bool(list(self.session.info.routers_zid()))
        except Exception:  # noqa: BLE001 - a closing session: no information
            return False

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()
            try:
                self.refresh()
            except Exception:  # noqa: BLE001 - a closing session; keep the last view
                pass
            self._wake.wait(self.refresh_s)
            if self._stop.wait(0.05):  # at most 20 queries a second however often tokens change
                return

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - the session may be closing
            pass
        self._thread.join(2.0)
