"""Clean shutdown: SIGINT/SIGTERM set a threading.Event that every run() loop watches.

    python -c "from protocol.shutdown import stop_on_signals; print(stop_on_signals())"
"""

from __future__ import annotations

import signal
import threading


def stop_on_signals(stop: threading.Event | None = None) -> threading.Event:
    """Return an Event set by SIGINT or SIGTERM (main thread only; elsewhere just the Event)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        def handler(signum: int, frame: object) -> None:
            if stop.is_set() and signum == signal.SIGINT:  # second Ctrl-C: give up waiting
                raise KeyboardInterrupt
            stop.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
    return stop
