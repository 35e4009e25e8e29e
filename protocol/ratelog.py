"""Rate-limited warnings with counts: one log line per key per interval, however many drops it stands for.

    python -c "import logging; from protocol.ratelog import RateLimitedLog; logging.basicConfig(); \\
        w = RateLimitedLog(logging.getLogger('demo')); [w('malformed target', 'glh/a/target', 'x') for _ in range(5)]; w.flush()"

A service that drops hostile input must not write a line per dropped message
(a 100k burst would be 100k lines). `RateLimitedLog(logger)(what, where,
detail)` writes the first drop of a (what, where) pair at once, counts the
ones that follow within `interval_s`, and folds them into one line when the
interval has passed ("dropped 1,234 malformed target(s) from glh/a/target in
the last 1.0 s; latest: ..."), at the next drop of that pair or at `flush()`
(call it from a status tick and at exit, so a burst's tail is reported too).
The clock is injectable (`clock=`) so tests need no wall clock.
"""  # noqa: E501 - one-line examples, pasted whole

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable


class RateLimitedLog:
    """See the module docstring. Thread-safe; `totals` keeps every count ever seen per (what, where)."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0, level: int = logging.WARNING,
                 clock: Callable[[], float] = time.monotonic, max_keys: int = 1024):
        self.logger, self.interval_s, self.level, self.clock = logger, interval_s, level, clock
        self.max_keys = max_keys  # a flood of distinct keys folds into one '(other)' entry beyond this
        self._lock = threading.Lock()
        # (what, where) -> [time of the last line, drops since it, latest detail]
        self._open: dict[tuple[str, str], list] = {}
        self.totals: dict[tuple[str, str], int] = {}
        self.lines = 0  # lines written (tests)

    def __call__(self, what: str, where: str, detail: str = "") -> None:
        now = self.clock()
        with self._lock:
            k = (what, where)
            if k not in self._open and len(self._open) >= self.max_keys:
                k = (what, "(other keys)")
            self.totals[k] = self.totals.get(k, 0) + 1
            st = self._open.get(k)
            if st is None:
                self._open[k] = [now, 0, detail]
                line = f"dropped {what} from {where}" + (f": {detail}" if detail else "")
            elif now - st[0] >= self.interval_s:
                n, dt = st[1] + 1, now - st[0]
                st[0], st[1], st[2] = now, 0, detail
                line = (self._summary(what, where, n, dt, detail) if n > 1 else
                        f"dropped {what} from {where}" + (f": {detail}" if detail else ""))
            else:
                st[1] += 1
                st[2] = detail
                return
            self.lines += 1
        self.logger.log(self.level, "%s", line)

    @staticmethod
    def _summary(what: str, where: str, n: int, dt: float, detail: str) -> str:
        latest = f"; latest: {detail}" if detail else ""
        return f"dropped {n:,} {what}(s) from {where} in the last {dt:.1f} s{latest}"

    def flush(self) -> None:
        """Write the counts still folded (a burst's tail); entries idle for an interval are forgotten."""
        now = self.clock()
        out: list[str] = []
        with self._lock:
            for k, st in list(self._open.items()):
                if st[1]:
                    out.append(self._summary(k[0], k[1], st[1], now - st[0], st[2]))
                    st[0], st[1] = now, 0
                elif now - st[0] >= self.interval_s:
                    del self._open[k]  # the next drop of this pair is a first line again
            self.lines += len(out)
        for line in out:
            self.logger.log(self.level, "%s", line)
