"""One owner per stream: the first publisher, or a holder of the stream's token where a router tells."""

from protocol.ownership import StreamOwner


def test_first_publisher_owns_until_silent():
    t = [0.0]
    o = StreamOwner(5.0, clock=lambda: t[0])
    assert o.admit("r", "A")
    o.accept("r", "A")
    assert o.admit("r", "A") and not o.admit("r", "B")
    t[0] = 4.9
    assert not o.admit("r", "B")
    t[0] = 5.0  # silent for the timeout: another may take over
    assert o.admit("r", "B") and o.accept("r", "B") and o.handovers == 1 and not o.admit("r", "A")


def test_token_holders_decide_and_a_lost_token_hands_over_at_once():
    held: dict[str, frozenset[str]] = {"r": frozenset({"A"})}
    t = [0.0]
    o = StreamOwner(5.0, clock=lambda: t[0], holders=held.get)
    assert not o.admit("r", "X") and o.admit("r", "A")  # X holds no token while A does
    o.accept("r", "A")
    held["r"] = frozenset({"A", "B"})  # a second glove with the token: A keeps the rig
    assert not o.admit("r", "B")
    held["r"] = frozenset({"B"})  # A's token is gone: B at once, no timeout
    assert o.admit("r", "B") and not o.admit("r", "X")
    assert StreamOwner(5.0, holders=lambda _s: frozenset()).admit("r", "X")  # nobody holds it: the first
    strict = StreamOwner(5.0, holders=lambda _s: frozenset(), require=True)
    assert not strict.admit("r", "X")  # required: nobody without the token
    assert not StreamOwner(5.0, holders=lambda _s: None, require=True).admit("r", "X")  # no router: nobody
