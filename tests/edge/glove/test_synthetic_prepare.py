"""SyntheticSource.prepare(): computing a tick ahead changes nothing in what step() returns."""

from edge.glove.source import GloveConfig, make_source


def _run(prepare: bool, n: int = 180):  # 12 s: crosses into the second episode
    src = make_source(GloveConfig(rig="prep", seed=3, raw=True, realtime=False, rate_hz=15.0))
    out = []
    for k in range(n):
        if prepare and k % 3:  # prepared ticks and plain ones, interleaved
            src.prepare()
        out.append(src.step(1_700_000_000_000_000_000 + k * 66_666_667))
    return out


def test_prepared_ticks_give_the_same_messages():
    plain, prepared = _run(False), _run(True)
    assert [len(m) for m in plain] == [len(m) for m in prepared] and sum(map(len, plain)) > 180 * 10
    for a, b in zip(plain, prepared, strict=True):
        assert [type(m) for m in a] == [type(m) for m in b]
        assert all(x == y for x, y in zip(a, b, strict=True)), "a prepared tick differs"
