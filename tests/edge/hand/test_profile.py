import numpy as np
import pytest

from edge.hand.profile import load_profile, profiles
from protocol.errors import ConfigError
from protocol.topology import NODE_INDEX

SHIPPED = ["inspire-left", "inspire-right", "ry-h1-left", "sim", "ti5-right", "ti5-right-no-pinky",
           "ti5-right-no-pinky-ring"]


def test_shipped_profiles_load():
    assert profiles() == SHIPPED
    for name in SHIPPED:
        p = load_profile(name)
        c = p.num_actuators
        assert p.gamma_theta.shape == p.gamma_h.shape == (c, 25)
        assert p.force_ceiling_n.shape == p.max_step.shape == (c,)
        assert (p.force_ceiling_n <= p.force_max_n).all()


def test_underactuated_index_gathers_the_paper_nodes():
    p = load_profile("inspire-right")
    row = p.gamma_theta[p.actuator_names.index("index")]
    nodes = {n for n, i in NODE_INDEX.items() if row[i] != 0}
    assert nodes == {"Index1", "Index2", "Index3", "InHandIndex", "Palm1", "Palm2"}


def test_full_profile_is_diagonal():
    p = load_profile("sim")
    assert p.kind == "full"
    assert (np.count_nonzero(p.gamma_theta, axis=1) == 1).all()


def test_blocked_fingers_zero_rows_and_columns():
    base, p = load_profile("ti5-right"), load_profile("ti5-right-no-pinky-ring")
    assert p.blocked_fingers == ("pinky", "ring") and base.blocked_fingers == ()
    for name in ("pinky", "ring"):
        i = p.actuator_names.index(name)
        assert not p.gamma_theta[i].any() and not p.gamma_h[i].any()
        assert base.gamma_theta[i].any()
    assert not p.gamma_h[:, NODE_INDEX["Ring3"]].any()
    assert p.blocked.tolist() == [False, False, False, False, True, True]


def test_left_extends_right():
    left, right = load_profile("inspire-left"), load_profile("inspire-right")
    assert left.side == "left" and right.side == "right"
    np.testing.assert_array_equal(left.gamma_theta, right.gamma_theta)


def test_unknown_profile_lists_known():
    with pytest.raises(ConfigError, match="known: inspire-left"):
        load_profile("nope")


GOOD = """name = "t"
kind = "underactuated"
side = "right"

[[actuator]]
name = "index"
finger = "index"
driver_index = 0
lo = 0
hi = 100
units = "u"
force_ceiling_n = 5.0
force_max_n = 10.0
max_step = 5
gamma_theta = { Index1 = 10 }
"""


@pytest.mark.parametrize("old,new,where", [
    ("force_ceiling_n = 5.0", "force_ceiling_n = 50.0", ":12: actuator[0].force_ceiling_n"),
    ("Index1 = 10", "Index9 = 10", ":15: actuator[0].gamma_theta: unknown node 'Index9'"),
    ("Index1 = 10", "Index1 = -10", ":15: actuator[0].gamma_theta: Index1 = -10: sign opposes"),
    ('side = "right"', 'side = "up"', ":3: side"),
    ("max_step = 5", 'max_step = "5"', ":14: actuator[0].max_step: expected int or float"),
    ("driver_index = 0", "driver_index = 19", ":8: actuator[0].driver_index: 19 outside 0..18, the slots of driver"),
    ("Index1 = 10", "Index1 = 1e308", ":15: actuator[0].gamma_theta: Index1 = 1e+308: |gain| above 10000"),
    ("Index1 = 10", "Index1 = -1e308", ":15: actuator[0].gamma_theta: Index1 = -1e+308"),
    ("Index1 = 10", "Index1 = nan", ":15: actuator[0].gamma_theta: Index1: expected a finite number"),
    ('units = "u"', 'units = ""', ":11: actuator[0].units: empty"),
    ('name = "t"', 'name = "' + "n" * 300 + '"', ":1: name: longer than 256 characters"),
    ('units = "u"', 'units = "u"\ncolour = 1', ":12: actuator[0].colour: unknown field"),
])
def test_errors_name_file_line_and_field(tmp_path, old, new, where):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace(old, new))
    with pytest.raises(ConfigError) as e:
        load_profile(f)
    assert str(f) + where in str(e.value)


def test_driver_index_is_checked_against_the_profiles_driver(tmp_path):
    """driver_index = 7 on an Inspire (slots 0-5) used to pass `glh hand check` and fail only at run time."""
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace('side = "right"', 'side = "right"\ndriver = "inspire"').replace(
        "driver_index = 0", "driver_index = 7"))
    with pytest.raises(ConfigError, match=r"bad.toml:9: actuator\[0\].driver_index: 7 outside 0..5, the slots of "
                                          r"driver 'inspire'"):
        load_profile(f)
    ruiyan = tmp_path / "ry.toml"  # the RY-H1 has motor ids 1-6: `glh hand check` refuses what the driver refuses
    ruiyan.write_text(GOOD.replace('side = "right"', 'side = "right"\ndriver = "ruiyan"').replace(
        "driver_index = 0", "driver_index = 7"))
    with pytest.raises(ConfigError, match=r"ry.toml:9: actuator\[0\].driver_index: 7 outside 1..6"):
        load_profile(ruiyan)
    child = tmp_path / "child.toml"  # inherited actuators are checked against the child's driver too
    child.write_text('extends = "sim"\nname = "c"\ndriver = "inspire"\n')
    with pytest.raises(ConfigError, match="has slots 0..5; inherited actuator"):
        load_profile(child)


def test_good_minimal_profile(tmp_path):
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    p = load_profile(f)
    assert p.safe_state == "open" and p.open_position.tolist() == [0.0] and p.direction.tolist() == [1.0]
