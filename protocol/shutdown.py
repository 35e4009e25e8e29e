"""Clean shutdown: SIGINT/SIGTERM set a threading.Event that every run() loop watches.

    python -c "from protocol.shutdown import stop_on_signals; print(stop_on_signals())"

`protocol.zenoh_args.open_session` waits on the same Event (`installed()`), so a service still
waiting for its router stops too. A service with a slow start (loading a model) passes
`interrupt_startup=True`: until its session is open, a signal interrupts the start-up at once
(KeyboardInterrupt, exit 130) instead of waiting for it to finish.
"""

from __future__ import annotations

import signal
import threading

_installed: threading.Event | None = None
_startup = False  # a signal raises KeyboardInterrupt (set by interrupt_startup, cleared by started())


def stop_on_signals(stop: threading.Event | None = None, interrupt_startup: bool = False) -> threading.Event:
    """Return an Event set by SIGINT or SIGTERM (main thread only; elsewhere just the Event)."""
    global _installed, _startup
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        def handler(signum: int, frame: object) -> None:
            first = not stop.is_set()
            stop.set()
            if _startup or (not first and signum == signal.SIGINT):  # start-up, or a second Ctrl-C: give up
                raise KeyboardInterrupt

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        _installed, _startup = stop, interrupt_startup
    return stop


def installed() -> threading.Event | None:
    """The Event the signal handlers set (the last stop_on_signals() in the main thread), if any."""
    return _installed


def started() -> None:
    """The service is up (its session is open): signals only set the Event from now on."""
    global _startup
    _startup = False
