"""Byte-exact frames of the vendor protocols (literal bytes here, not built by the code under test) and
request/response through the simulated devices."""

import time

import numpy as np
import pytest

from edge.hand import inspire, ruiyan, ti5
from edge.hand.driver import DRIVERS, STATUS_UNMEASURED, DriverConfig, driver_class, make_driver
from edge.hand.inspire_sim import SimInspireHand
from edge.hand.profile import load_profile
from protocol.errors import ConfigError, DriverError

H = bytes.fromhex


# ---- Inspire: worked request/response frames ---------------------------------------------

def test_inspire_angle_set_all_open():
    assert inspire.write_request(1, 1486, inspire.pack_i16([1000] * 6)) == H(
        "EB 90 01 0F 12 CE 05 E8 03 E8 03 E8 03 E8 03 E8 03 E8 03 77")


def test_inspire_read_angle_act():
    assert inspire.read_request(1, 1546, 12) == H("EB 90 01 04 11 0A 06 0C 32")


def test_inspire_clear_error():
    assert inspire.write_request(1, 1004, b"\x01") == H("EB 90 01 04 12 EC 03 01 07")


def test_inspire_parses_a_read_response_and_ack():
    body = H("01 0F 11 0A 06") + H("E8 03") * 6
    raw = H("90 EB") + body + bytes((sum(body) & 0xFF,))
    assert inspire.parse_response(raw, 1, 0x11, 1546) == H("E8 03") * 6
    ack = H("90 EB 01 04 12 CE 05 01") + bytes(((0x01 + 0x04 + 0x12 + 0xCE + 0x05 + 0x01) & 0xFF,))
    assert inspire.parse_response(ack, 1, 0x12, 1486) == b"\x01"
    with pytest.raises(DriverError, match="checksum"):
        inspire.parse_response(ack[:-1] + b"\x00", 1, 0x12, 1486)


def test_inspire_register_map():
    assert inspire.REGISTERS["ANGLE_SET"] == 1486 and inspire.REGISTERS["FORCE_ACT"] == 1582
    assert inspire.describe_error(0b101) == "locked rotor, over-current"


def _inspire(profile="inspire-right", **kw):
    return make_driver("inspire", load_profile(profile), DriverConfig(port="sim://inspire", **kw))


def test_inspire_driver_writes_slots_in_register_order_and_reads_back():
    p = load_profile("inspire-right")
    with _inspire() as d:
        sp = np.array([900, 800, 700, 600, 500, 400.0])  # thumb_rotation, thumb_bend, index, middle, ring, pinky
        d.send(sp, np.full(6, 5.0))
        hand = d.sim
        # slot order 0 pinky .. 5 thumb rotation
        assert hand.get("ANGLE_SET").tolist() == [400, 500, 600, 700, 800, 900]
        assert hand.get("FORCE_SET").tolist() == [500] * 6  # 5 N of 10 N full scale
        st = d.read()
        np.testing.assert_array_equal(st.position, sp)
        hand.set_error(3, 0b1)  # index slot: locked rotor
        assert d.read().error == (0, 0, 1, 0, 0, 0)
    assert hand.get("ANGLE_SET").tolist() == [1000] * 6  # leaving the `with` applies the safe state (open)
    assert p.safe_state == "open"


def test_inspire_setpoints_are_clamped_by_the_driver():
    with _inspire() as d:
        d.send(np.full(6, 5000.0), np.full(6, 99.0))
        assert d.sim.get("ANGLE_SET").tolist() == [1000] * 6
        assert d.sim.get("FORCE_SET").tolist() == [600] * 6  # ceiling 6 N


@pytest.mark.parametrize("fault", ["silent", "garbage", "bad_checksum"])
def test_inspire_retries_then_recovers(fault):
    with _inspire() as d:
        d.sim.faults = [fault, fault]
        d.read()
        assert d.retried >= 1


def test_inspire_gives_up_with_a_clear_error():
    with _inspire(retries=2) as d:
        d.sim.faults = ["garbage"] * 50
        with pytest.raises(DriverError, match=r"no valid answer within 50 ms, 3 attempts"):
            d.read()
        d.sim.faults = []


def test_inspire_needs_a_port():
    with pytest.raises(DriverError, match="no --port"):
        make_driver("inspire", load_profile("inspire-right")).open()


# ---- Ruiyan -------------------------------------------------------------------------

def test_ruiyan_position_frame():
    assert ruiyan.position_frame(2048, 1000, 1000) == H("AA 00 08 E8 03 E8 03 00")


def test_ruiyan_reply_bitfield():
    # cmd AA, status 05, position 0x123, velocity -2, current -3 mA, force 0x456, packed by hand
    word = 0xAA | 0x05 << 8 | 0x123 << 16 | (0x1000 - 2) << 28 | (0x1000 - 3) << 40 | 0x456 << 52
    r = ruiyan.decode_reply(0x101, word.to_bytes(8, "little"))
    assert (r.motor_id, r.cmd, r.status, r.position, r.velocity, r.current_ma, r.force) == \
        (1, 0xAA, 5, 0x123, -2, -3, 0x456)
    assert ruiyan.encode_reply(r) == (0x101, word.to_bytes(8, "little"))


def test_ruiyan_over_python_can_virtual():
    import can

    p = load_profile("ry-h1-left")
    channel = f"t-{time.monotonic_ns()}"
    with can.Bus(interface="virtual", channel=channel) as sniffer:
        with make_driver("ruiyan", p, DriverConfig(can_interface="virtual", can_channel=channel)) as d:
            d.send(np.array([100, 200, 300, 400, 500, 600.0]), np.full(6, 7.5))
            st = d.read()
            assert st.position.tolist() == [100, 200, 300, 400, 500, 600]
        frames = []
        while (m := sniffer.recv(0.0)) is not None:
            frames.append((m.arbitration_id, bytes(m.data)))
    # motor 3 (index) got pos 300, speed 1000, current 750 mA (7.5 N of 15 N -> 1500 mA full scale)
    assert (3, H("AA 2C 01 E8 03 EE 02 00")) in frames
    assert any(i == 0x103 for i, _ in frames)  # and answered on 0x100 + id


def test_ruiyan_silent_motor_is_a_clear_error():
    p = load_profile("ry-h1-left")
    with make_driver("ruiyan", p, DriverConfig(can_interface="virtual", can_channel=f"t-{time.monotonic_ns()}",
                                                     timeout_s=0.01)) as d:
        d.sim.silent = {5}
        with pytest.raises(DriverError, match=r"motor 5 \(no reply\)"):
            d.send(np.zeros(6), np.zeros(6))
        d.sim.silent = set()


# ---- Ti5 ----------------------------------------------------------------------------

def test_ti5_batch_frame():
    assert ti5.batch_frame([1, 2, 3, 4, 5, 255]) == H("FF FF 03 A3 01 00 02 00 03 00 04 00 05 00 FF 00 FF FF")
    assert len(ti5.batch_frame([0] * 6)) == 18


def test_ti5_driver_through_the_simulated_port():
    p = load_profile("ti5-right")
    with make_driver("ti5", p, DriverConfig(port="sim://ti5")) as d:
        d.port.write(b"\x00\x17garbage")
        d.send(np.array([10, 20, 30, 40, 50, 60.0]), np.zeros(6))
        hand = d.sim
        assert hand.wait_frames(1)
        assert hand.angles == [10, 20, 30, 40, 50, 60]
        assert hand.bad_frames >= 1
        st = d.read()
        assert st.status == (STATUS_UNMEASURED,) * 6
        assert st.position_measured == (False,) * 6 and st.force_measured == (False,) * 6  # echoed set-points
        n = len(hand.frames)
    assert hand.wait_frames(n + 1)
    assert hand.angles == [0] * 6  # safe state: open


# ---- registry -----------------------------------------------------------------------

def test_unknown_driver_lists_known_ones():
    with pytest.raises(ConfigError, match="known: ideal, inspire, ruiyan, sim, ti5"):
        driver_class("nope")


def test_registry_is_lazy_and_complete():
    assert DRIVERS["sim"] == "edge.sim.driver:SimHandDriver"
    for name in ("ideal", "inspire", "ruiyan", "ti5"):
        assert driver_class(name).name == name


def test_sim_hand_answers_the_worked_read_frame():
    assert SimInspireHand().feed(H("EB 90 01 04 11 0A 06 0C 32"))[:2] == H("90 EB")
