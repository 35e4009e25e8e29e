"""The live status line of every glh service: redrawn in place on a terminal, rare in logs, never `nan`.

    python -c "from protocol.statusline import StatusLine, num; s = StatusLine(); s.show(f'p50 {num(None)}'); s.end()"

`StatusLine(stream)` decides from the stream: on a terminal it redraws the
same line (or block of lines) in place — `\\r` and erase-to-end for one line,
cursor-up for several — as often as the caller offers (every second); into a
pipe or a log file it prints at most every `LOG_EVERY_S` (10 s), one plain
line per status, so a day of `glh record` is ~8,600 lines, not 86,400. The
environment variable `GLH_STATUS_EVERY_S` overrides the log interval (`glh up`
sets it to 1 for the children whose status lines it reads and shows).
`show()` prints when due and returns whether it did; `update(make)` builds the
text only when due; `end()` finishes a redrawn line so later output starts on
a fresh one. `num()` renders a number for a status line: "-" where there is
none (None, NaN, inf), so idle services print `p50 - ms`, never `nan`.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from typing import TextIO

#: seconds between status lines written to a pipe or a log file
LOG_EVERY_S = 10.0
#: environment override of LOG_EVERY_S (seconds; 0 = every offer)
ENV_EVERY_S = "GLH_STATUS_EVERY_S"


def num(value: float | int | None, spec: str = ".2f", none: str = "-") -> str:
    """`format(value, spec)`, or `none` when there is no finite value (never prints nan/inf)."""
    if value is None:
        return none
    try:
        v = float(value)
    except (TypeError, ValueError):
        return none
    return format(value, spec) if math.isfinite(v) else none


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or not a file
        return False


def log_every_s(default: float = LOG_EVERY_S) -> float:
    raw = os.environ.get(ENV_EVERY_S)
    if raw is None:
        return default
    try:
        v = float(raw)
    except ValueError:
        return default
    return v if math.isfinite(v) and v >= 0 else default


class StatusLine:
    """One service's status on `stream` (default stderr); see the module docstring."""

    def __init__(self, stream: TextIO | None = None, *, tty: bool | None = None, every_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = _is_tty(self.stream) if tty is None else tty
        #: minimum seconds between two lines: none on a terminal (the caller's pace), LOG_EVERY_S elsewhere
        self.every_s = (0.0 if self.tty else log_every_s()) if every_s is None else every_s
        self.clock = clock
        self._last: float | None = None
        self._drawn = 0  # lines currently drawn in place (terminal)
        self.shown = 0  # statuses written

    def due(self) -> bool:
        return self._last is None or self.clock() - self._last >= self.every_s

    def show(self, text: str | list[str], force: bool = False) -> bool:
        """Write the status (one line, or a block of lines) if due (or `force`); -> whether it was written."""
        if not (force or self.due()):
            return False
        self._last = self.clock()
        lines = text if isinstance(text, list) else [text]
        w = self.stream.write
        if self.tty:
            if self._drawn > 1:
                w(f"\x1b[{self._drawn - 1}F")  # back to the first line of the block
            w("\r" + "\n".join(f"{line}\x1b[K" for line in lines))
            self._drawn = len(lines)
        else:
            w("\n".join(lines) + "\n")
        self.stream.flush()
        self.shown += 1
        return True

    def update(self, make: Callable[[], str | list[str]]) -> bool:
        """`show(make())`, calling `make` only when a line is due."""
        return self.show(make()) if self.due() else False

    def end(self) -> None:
        """Leave the redrawn line(s) on screen and move to a fresh line (terminal); nothing otherwise."""
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = 0
