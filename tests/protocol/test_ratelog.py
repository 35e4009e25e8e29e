"""Rate-limited drop warnings: one line per key per interval, with the count of what it stands for."""

import logging

from protocol.ratelog import RateLimitedLog


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_burst_is_one_line_then_one_summary(caplog):
    clock = Clock()
    w = RateLimitedLog(logging.getLogger("t.ratelog"), interval_s=1.0, clock=clock)
    with caplog.at_level(logging.WARNING, "t.ratelog"):
        for i in range(100_000):
            w("malformed target", "glh/a/target from p1", f"reason {i}")
        assert len(caplog.records) == 1 and "reason 0" in caplog.records[0].getMessage()
        w("malformed target", "glh/b/target from p1", "other key")  # another key: its own first line
        assert len(caplog.records) == 2
        clock.t += 1.0
        w("malformed target", "glh/a/target from p1", "last")
        msg = caplog.records[-1].getMessage()
        assert msg == "dropped 100,000 malformed target(s) from glh/a/target from p1 in the last 1.0 s; latest: last"
        for _ in range(41):
            w("malformed target", "glh/a/target from p1", "tail")
        clock.t += 0.5
        w.flush()  # the tail of a burst is reported without waiting for the next drop
        assert caplog.records[-1].getMessage().startswith("dropped 41 malformed target(s)")
        n = len(caplog.records)
        w.flush()
        assert len(caplog.records) == n  # nothing left to report
    assert w.totals[("malformed target", "glh/a/target from p1")] == 100_042
    assert w.lines == len(caplog.records) == 4


def test_distinct_keys_are_bounded():
    w = RateLimitedLog(logging.getLogger("t.ratelog2"), clock=Clock(), max_keys=10)
    for i in range(1000):
        w("foreign sample", f"glh/r{i}/glove/sample")
    assert len(w.totals) == 11 and w.totals[("foreign sample", "(other keys)")] == 990
