"""Who published a sample, and which publisher owns a stream: one owner per stream at a time.

    python -c "from protocol.ownership import StreamOwner; o = StreamOwner(1.0, clock=lambda: 0.0); \
        o.accept('r', 'A'); print(o.admit('r', 'A'), o.admit('r', 'B'))"

`publisher_id(sample)` is the Zenoh id of the session that published a sample
(from its timestamp; None when the sample carries none: timestamping off).
`StreamOwner` keeps, per stream (a rig's glove samples), the publisher whose
samples are used: the first one seen, or — when `holders(stream)` is given
and knows the stream — the first one that holds the stream's liveliness
token. The owner keeps the stream while it publishes; after `timeout_s` of
silence (or when it no longer holds the token) the next valid publisher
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


class StreamOwner:
    """See the module docstring. Not thread-safe on its own: callers hold their lock."""

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic,
                 holders: Callable[[str], frozenset[str] | None] | None = None):
        self.timeout_s, self.clock, self.holders = timeout_s, clock, holders
        self.owner: dict[str, str | None] = {}  # stream -> publisher
        self.t_last: dict[str, float] = {}  # stream -> clock() of the owner's last valid sample
        self.handovers = 0

    def admit(self, stream: str, publisher: str | None) -> bool:
        """May `publisher`'s sample on `stream` be decoded? (True for the owner or a candidate to own it.)"""
        if stream in self.owner and self.owner[stream] == publisher:
            return True
        if stream not in self.owner:
            return self._may_hold(stream, publisher)
        if self.clock() - self.t_last.get(stream, -float("inf")) >= self.timeout_s:
            return self._may_hold(stream, publisher)  # the owner fell silent
        held = self.holders(stream) if self.holders is not None else None
        if held is not None and self.owner[stream] not in held:
            return self._may_hold(stream, publisher)  # the owner dropped its token
        return False

    def _may_hold(self, stream: str, publisher: str | None) -> bool:
        held = self.holders(stream) if self.holders is not None else None
        return held is None or publisher in held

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
