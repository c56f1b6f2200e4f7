"""iiwa wire codec (design.md §2.2): byte-exact vectors, round trips, every malformed input rejected."""

import math
import struct

import pytest
from hypothesis import given, strategies as st

from rcbench.protocols import iiwa
from rcbench.protocols.iiwa import (CartesianPose, IiwaDecodeError, IiwaState, decode_command, decode_state,
                                    encode_command, encode_state, scheme_force_from_wrench,
                                    wrench_from_scheme_force)


def test_constants_match_the_robot_application():
    assert (iiwa.COMMAND_PORT, iiwa.STATE_PORT) == (30002, 30008)
    assert (iiwa.COMMAND_SIZE, iiwa.STATE_SIZE) == (48, 216)
    assert (iiwa.STOCK_STATE_PERIOD_S, iiwa.FAST_STATE_PERIOD_S, iiwa.NO_COMMAND_TIMEOUT_S) == (0.036, 0.004, 10.0)
    assert iiwa.HOME_POSE.as_tuple() == (575.87, 0.05, 397.56, math.pi, 0.0, math.pi)


def test_command_vector_written_by_hand():
    # IEEE 754 binary64, little-endian: 1.0 = 3FF0..., -2.0 = C000..., 0.5 = 3FE0...,
    # pi = 400921FB54442D18, -pi = C00921FB54442D18
    expected = bytes.fromhex(
        "000000000000f03f"   # x = 1.0 mm
        "00000000000000c0"   # y = -2.0 mm
        "000000000000e03f"   # z = 0.5 mm
        "182d4454fb210940"   # A = pi
        "0000000000000000"   # B = 0
        "182d4454fb2109c0")  # C = -pi
    pose = CartesianPose(1.0, -2.0, 0.5, math.pi, 0.0, -math.pi)
    assert encode_command(pose) == expected
    assert decode_command(expected) == pose


def test_home_pose_bytes_checked_with_struct():
    payload = encode_command(iiwa.HOME_POSE)
    assert len(payload) == 48
    # x = 575.87 is 0x4081FEF5C28F5C29 (575.87 = 0x1.1fef5c28f5c29p+9)
    assert payload[0:8] == bytes.fromhex("295c8fc2f5fe8140")
    assert float.fromhex("0x1.1fef5c28f5c29p+9") == 575.87
    assert struct.unpack("<6d", payload) == (575.87, 0.05, 397.56, math.pi, 0.0, math.pi)
    assert payload[24:32] == bytes.fromhex("182d4454fb210940") == payload[40:48]


def test_state_layout_by_raw_offsets():
    state = IiwaState(joint_pos_rad=[0.5 * i for i in range(7)],
                      joint_torque_Nm=[10.0 + i for i in range(7)],
                      ext_torque_Nm=[-1.0 * i for i in range(7)],
                      wrench=(-20.0, 1.0, 2.0, 0.25, -0.5, 4.0))
    payload = encode_state(state)
    assert len(payload) == 216
    assert payload[0:8] == bytes(8)                                  # q1 = 0
    assert payload[8:16] == bytes.fromhex("000000000000e03f")        # q2 = 0.5
    assert struct.unpack_from("<d", payload, 7 * 8) == (10.0,)       # first measured torque
    assert struct.unpack_from("<d", payload, 14 * 8 + 8) == (-1.0,)  # second external torque
    assert payload[21 * 8:22 * 8] == bytes.fromhex("00000000000034c0")  # Fx = -20.0
    assert struct.unpack_from("<6d", payload, 21 * 8) == (-20.0, 1.0, 2.0, 0.25, -0.5, 4.0)
    decoded = decode_state(payload)
    assert decoded == state
    assert decoded.force_N == (-20.0, 1.0, 2.0) and decoded.torque_Nm == (0.25, -0.5, 4.0)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(st.tuples(*[finite] * 6))
def test_command_round_trip(values):
    pose = CartesianPose(*values)
    payload = encode_command(pose)
    assert payload == struct.pack("<6d", *values)
    assert decode_command(payload) == pose


@given(st.lists(finite, min_size=27, max_size=27))
def test_state_round_trip(values):
    state = IiwaState(values[0:7], values[7:14], values[14:21], values[21:27])
    payload = encode_state(state)
    assert payload == struct.pack("<27d", *values)
    assert decode_state(payload) == state


@pytest.mark.parametrize("decoder,size", [(decode_command, 48), (decode_state, 216)])
def test_every_wrong_length_is_rejected(decoder, size):
    for n in range(0, 301):
        if n == size:
            continue
        with pytest.raises(IiwaDecodeError) as err:
            decoder(bytes(n))
        assert err.value.reason == "length"
        assert f"expected {size} bytes, got {n}" in str(err.value)
        assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_in_each_command_field_is_rejected(bad):
    for i, name in enumerate(iiwa.COMMAND_FIELDS):
        values = [1.0] * 6
        values[i] = bad
        with pytest.raises(IiwaDecodeError) as err:
            decode_command(struct.pack("<6d", *values))
        assert err.value.reason == "non_finite" and err.value.field == name and name in str(err.value)
        with pytest.raises(ValueError, match=name):
            encode_command(CartesianPose(*values))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_in_each_state_field_is_rejected(bad):
    for i, name in enumerate(iiwa.STATE_FIELDS):
        values = [0.0] * 27
        values[i] = bad
        with pytest.raises(IiwaDecodeError) as err:
            decode_state(struct.pack("<27d", *values))
        assert err.value.reason == "non_finite" and err.value.field == name
        assert name in str(err.value)


def test_a_nan_with_payload_bits_is_rejected_too():
    payload = bytearray(struct.pack("<6d", *iiwa.HOME_POSE.as_tuple()))
    payload[16:24] = bytes.fromhex("0100000000f0ff7f")  # signalling NaN, odd mantissa
    with pytest.raises(IiwaDecodeError, match="z_mm"):
        decode_command(bytes(payload))


def test_state_rejects_wrong_vector_sizes():
    with pytest.raises(ValueError, match="joint_pos_rad"):
        IiwaState([0.0] * 6, [0.0] * 7, [0.0] * 7, [0.0] * 6)


def test_sign_rule_pushing_towards_plus_x_reads_negative_fx():
    # the robot pushes the payload along +x with 30 N: the payload pushes back, Fx on the robot = -30 N
    assert wrench_from_scheme_force(30.0) == -30.0
    assert scheme_force_from_wrench(-30.0) == 30.0
    for value in (-12.5, 0.0, 7.0, 1e3):
        assert scheme_force_from_wrench(wrench_from_scheme_force(value)) == value


def test_pose_metre_helpers():
    pose = CartesianPose.from_m((0.5, -0.1, 0.4), (math.pi, 0.0, math.pi))
    assert pose.as_tuple() == pytest.approx((500.0, -100.0, 400.0, math.pi, 0.0, math.pi))
    assert pose.position_m == pytest.approx((0.5, -0.1, 0.4))
    moved = pose.translated_m(0.002, dz_m=-0.001)
    assert moved.as_tuple()[:3] == pytest.approx((502.0, -100.0, 399.0))
    assert pose.with_position_m((0.6, 0.0, 0.4)).x_mm == pytest.approx(600.0)
    assert not CartesianPose(math.nan, 0, 0, 0, 0, 0).is_finite()


def test_truth_layout():
    assert iiwa.IIWA_TRUTH.size == 8 + 11 * 8 + 1
    assert iiwa.IIWA_TRUTH.names[0] == "t_ns"
