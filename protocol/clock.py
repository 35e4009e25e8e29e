"""Time that moves only when told: the clock that control loops and inboxes take in tests and simulations.

    from protocol.clock import ManualClock
    clk = ManualClock()
    inbox = Inbox(cfg, clock_ns=clk.time_ns, clock=clk)   # the hand controller's inbox
    ... clk.settle(); clk.advance(0.01); clk.settle() ...

Services read real time (`time.monotonic`, `time.time_ns`) and wait on a `threading.Condition` with a
timeout. A component that takes a `clock` callable (monotonic seconds) also takes a `ManualClock`, which is
one: `clk()` is its monotonic time, `clk.time_ns()` the wall clock that goes with it. When the component
also makes its condition with `clk.condition()` and waits with `clk.wait(cond, timeout)`, a timeout ends
only when `advance()` moves the time past it, so every deadline (a watchdog, a grace period) is met at
exactly its time whatever the load on the machine. `settle()` returns once every thread waiting on the clock
is blocked with nothing left to do: what a test checks after it is the state at that instant.
"""

from __future__ import annotations

import threading
import time
from typing import Any


class CountingCondition(threading.Condition):
    """A Condition that counts its notifications, so a ManualClock waiter never misses one."""

    def __init__(self, lock: Any = None):
        super().__init__(lock)
        self.notified = 0

    def notify(self, n: int = 1) -> None:
        self.notified += 1
        super().notify(n)

    def notify_all(self) -> None:
        self.notified += 1
        super().notify_all()


class ManualClock:
    """Monotonic seconds (call it) and wall nanoseconds (`time_ns`) that move only with `advance()`."""

    def __init__(self, t0_s: float = 1000.0, wall0_ns: int | None = None):
        self._t = float(t0_s)
        self._wall0_ns = time.time_ns() if wall0_ns is None else int(wall0_ns)
        self._t0 = self._t
        self._lock = threading.Lock()
        self._conds: set[CountingCondition] = set()
        # blocked waiters: id -> (condition, its notification count when it blocked, deadline)
        self._blocked: dict[int, tuple[CountingCondition, int, float]] = {}

    def __call__(self) -> float:
        return self._t

    def time_ns(self) -> int:
        """The wall clock: the creation time, moved by every advance()."""
        return self._wall0_ns + round((self._t - self._t0) * 1e9)

    def condition(self) -> CountingCondition:
        cond = CountingCondition()
        with self._lock:
            self._conds.add(cond)
        return cond

    def wait(self, cond: CountingCondition, timeout: float) -> bool:
        """Like cond.wait(timeout) (cond held), the timeout in this clock's time. True when notified."""
        if not isinstance(cond, CountingCondition):
            raise TypeError("ManualClock.wait: the condition must come from ManualClock.condition()")
        deadline = self._t + max(0.0, timeout)
        n0, me = cond.notified, threading.get_ident()
        while cond.notified == n0 and self._t < deadline:
            with self._lock:
                self._blocked[me] = (cond, n0, deadline)
            try:
                threading.Condition.wait(cond)  # woken by a notify, or by advance() (which does not count)
            finally:
                with self._lock:
                    self._blocked.pop(me, None)
        return cond.notified != n0

    def advance(self, dt_s: float) -> None:
        """Move the time on by dt_s >= 0 and wake every waiter to look at its deadline."""
        if dt_s < 0:
            raise ValueError(f"ManualClock.advance: {dt_s} < 0 (monotonic time does not go back)")
        self.advance_to(self._t + dt_s)

    def advance_to(self, t_s: float) -> None:
        """Set the time to t_s (exactly; never back) and wake every waiter to look at its deadline."""
        with self._lock:
            self._t = max(self._t, float(t_s))
            conds = list(self._conds)
        for c in conds:
            with c:
                threading.Condition.notify_all(c)  # not counted: only a timeout check

    def next_deadline(self) -> float | None:
        """The earliest deadline a blocked waiter waits for (None: nobody waits with a deadline)."""
        with self._lock:
            return min((d for _c, _n, d in self._blocked.values()), default=None)

    def idle(self, threads: int = 1) -> bool:
        """`threads` waiters are blocked and none has a notification or a passed deadline to act on."""
        with self._lock:
            waiting = [(c, n, d) for c, n, d in self._blocked.values()]
        return len(waiting) >= threads and all(c.notified == n and self._t < d for c, n, d in waiting)

    def settle(self, threads: int = 1, timeout_s: float = 30.0) -> None:
        """Block (in real time, at most timeout_s) until idle(threads): what follows sees the waiters' work done.

        A thread that blocks on something other than this clock never counts as idle; the timeout is only
        there so that a bug ends the test with one line instead of hanging it."""
        t_end = time.monotonic() + timeout_s
        while not self.idle(threads):
            if time.monotonic() > t_end:
                raise TimeoutError(f"ManualClock.settle: no {threads} idle waiter(s) within {timeout_s:g} s "
                                   f"(at t={self._t:.6f})")
            time.sleep(0.0005)
