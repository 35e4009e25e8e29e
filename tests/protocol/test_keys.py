import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import keys
from protocol.errors import KeyExprError


def test_builders():
    assert keys.glove_sample("rig1") == "glh/rig1/glove/sample"
    assert keys.glove_raw("rig1", "tactile") == "glh/rig1/glove/raw/tactile"
    assert keys.hand_state("a-b_2") == "glh/a-b_2/hand/state"
    assert keys.alive("rig1", "glove") == "glh/rig1/alive/glove"
    assert keys.glove_sample("*") == "glh/*/glove/sample"
    assert keys.all_keys() == "glh/*/**"


@pytest.mark.parametrize("rig", ["", "UPPER", "a/b", "a*", "-lead", "x" * 33, "sp ace", "$x", "a?"])
def test_bad_rig_names(rig):
    with pytest.raises(KeyExprError, match="rig"):
        keys.glove_sample(rig)


@pytest.mark.parametrize("key", [
    "glh/rig1", "other/rig1/target", "glh/rig1/targets", "glh/rig1/glove/raw", "glh/rig1/glove/raw/a/b",
    "glh/rig1/target/extra", "glh/RIG/target", "glh/rig1/alive",
])
def test_parse_rejects(key):
    with pytest.raises(KeyExprError):
        keys.parse(key)


rigs = st.from_regex(keys.RIG_RE, fullmatch=True)


@given(rigs, st.sampled_from(keys.KINDS), rigs)
def test_build_parse_round_trip(rig, kind, name):
    name = name if kind in ("glove/raw", "alive") else None
    k = keys.key(rig, kind, name)
    assert keys.parse(k) == keys.ParsedKey(rig, kind, name)
    assert str(keys.parse(k)) == k


@given(st.text(max_size=60))
def test_parse_arbitrary_text_only_raises_key_error(text):
    try:
        keys.parse(text)
    except KeyExprError:
        pass
