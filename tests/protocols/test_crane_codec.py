"""Crane CAN codec (protocols/crane.py, crane.dbc) and channel specs (protocols/canbus.py).

Expected bytes are built here by hand from the bit layout documented in the DBC and a bitwise
CRC-8/SAE-J1850 written independently of the codec's table-driven one.
"""

from __future__ import annotations

import socket
import struct

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from crane_reference import ref_crc8, sealed
from rcbench.protocols import crane as proto
from rcbench.protocols.canbus import (DEFAULT_CHANNEL_SPEC, CanInterfaceUnavailable, ChannelSpec, open_bus,
                                     parse_channel_spec)
from rcbench.protocols.crane import (CraneCommand, CraneFrameError, CranePosition, CraneState, CraneStatus,
                                     FaultBits, LimitBits)






def int24_le(value: int) -> bytes:
    return (value & 0xFFFFFF).to_bytes(3, "little")


# --- the DBC ---------------------------------------------------------------------------------------

def test_dbc_loads_with_the_documented_message_set():
    db = proto.load_dbc()
    by_name = {m.name: m for m in db.messages}
    assert set(by_name) == {"CraneCommand", "CraneStatus", "CranePositionBT", "CranePositionH"}
    assert (proto.COMMAND_ID, proto.STATUS_ID, proto.POSITION_BT_ID, proto.POSITION_H_ID) == (0x120, 0x121, 0x122, 0x123)
    for message in db.messages:
        assert message.length == 8 and not message.is_extended_frame and message.frame_id < 0x800
        assert message.comment, f"{message.name} has no CM_ comment"
        for signal in message.signals:
            assert signal.comment, f"{message.name}.{signal.name} has no CM_ comment"
        assert message.get_signal_by_name("Crc").start == 56
        assert message.get_signal_by_name("AliveCounter").start == 52
    assert by_name["CraneCommand"].cycle_time == 10 and proto.COMMAND_PERIOD_S == 0.01
    assert by_name["CraneStatus"].cycle_time == 20 and proto.STATUS_PERIOD_S == 0.02
    assert by_name["CranePositionBT"].cycle_time == 20 and by_name["CranePositionH"].cycle_time == 20
    assert by_name["CraneCommand"].get_signal_by_name("TrolleySpeedRef").unit == "%"
    assert by_name["CranePositionBT"].get_signal_by_name("TrolleyPosition").unit == "mm"
    assert "CRC-8/SAE-J1850" in proto.dbc_text() and "0x4B" in proto.dbc_text()
    assert "NOT a safety function" in proto.dbc_text()


def test_dbc_state_value_table_and_bit_positions_match_the_enums():
    status = proto.load_dbc().get_message_by_name("CraneStatus")
    choices = {int(k): str(v) for k, v in status.get_signal_by_name("State").choices.items()}
    assert choices == {s.value: s.name for s in CraneState}
    for bit, name in proto.FAULT_SIGNALS.items():
        assert 1 << (status.get_signal_by_name(name).start - 8) == bit.value
    for bit, name in proto.LIMIT_SIGNALS.items():
        assert 1 << (status.get_signal_by_name(name).start - 16) == bit.value
    assert set(proto.FAULT_SIGNALS) == {b for b in FaultBits if b.value}


# --- CRC and counter ---------------------------------------------------------------------------------

def test_crc8_is_sae_j1850_with_its_catalogue_check_value():
    assert proto.crc8(b"123456789") == 0x4B == proto.CRC8_CHECK
    assert proto.crc8(b"") == 0x00
    assert proto.crc8(bytes(7)) == ref_crc8(bytes(7))


@given(st.binary(max_size=16))
def test_crc8_table_matches_the_bitwise_definition(data):
    assert proto.crc8(data) == ref_crc8(data)


def test_counter_rules():
    assert [proto.next_counter(c) for c in (0, 1, 14, 15)] == [1, 2, 15, 0]
    assert proto.counter_advanced(None, 9)
    for prev in range(16):
        for delta in range(16):
            new = (prev + delta) % 16
            assert proto.counter_advanced(prev, new) == (1 <= delta <= 7), (prev, new)


# --- command ---------------------------------------------------------------------------------------

def test_command_vector_byte_exact():
    # bridge -1, trolley +20000 (200 %), hoist 0, enable, counter 5:
    # bytes 0-5 int16 LE, byte 6 = counter << 4 | enable, byte 7 CRC
    expected = sealed(struct.pack("<hhh", -1, 20000, 0) + bytes([5 << 4 | 1]))
    assert expected.hex() == "ffff204e00005195"
    assert proto.encode_command(-1, 20000, 0, True, 5) == expected
    assert proto.decode_command(expected) == CraneCommand(-1, 20000, 0, True, 5)


def test_command_vector_disabled_full_reverse():
    expected = sealed(struct.pack("<hhh", 10000, -10000, -32768) + bytes([15 << 4]))
    assert proto.encode_command(10000, -10000, -32768, False, 15) == expected
    assert proto.decode_command(expected) == CraneCommand(10000, -10000, -32768, False, 15)


def test_command_vector_enable_run_fault_reset_byte_exact():
    # byte 6 = counter << 4 | FaultReset << 2 | Run << 1 | Enable
    expected = sealed(struct.pack("<hhh", 0, 0, 0) + bytes([7 << 4 | 0b011]))
    assert expected.hex() == "0000000000007374"
    assert proto.encode_command(0, 0, 0, True, 7, run=True) == expected
    assert proto.decode_command(expected) == CraneCommand(0, 0, 0, True, 7, run=True, fault_reset=False)
    reset = sealed(struct.pack("<hhh", 0, 0, 0) + bytes([8 << 4 | 0b101]))
    assert proto.encode_command(0, 0, 0, True, 8, fault_reset=True) == reset
    assert proto.decode_command(reset) == CraneCommand(0, 0, 0, True, 8, run=False, fault_reset=True)
    run_only = sealed(struct.pack("<hhh", 0, 123, 0) + bytes([1 << 4 | 0b010]))   # Run without Enable: encodable
    assert proto.decode_command(run_only) == CraneCommand(0, 123, 0, False, 1, run=True)
    signals = {s.name: s for s in proto.load_dbc().get_message_by_name("CraneCommand").signals}
    assert (signals["Enable"].start, signals["Run"].start, signals["FaultReset"].start) == (48, 49, 50)


def test_command_reserved_bits_are_ignored_on_receive():
    frame = sealed(struct.pack("<hhh", 1, 2, 3) + bytes([3 << 4 | 0b1001]))   # bit 51 set (reserved)
    assert proto.decode_command(frame) == CraneCommand(1, 2, 3, True, 3)


refs = st.integers(min_value=-32768, max_value=32767)
counters = st.integers(min_value=0, max_value=15)


@given(refs, refs, refs, st.booleans(), counters, st.booleans(), st.booleans())
def test_command_round_trip(bridge, trolley, hoist, enable, counter, run, reset):
    data = proto.encode_command(bridge, trolley, hoist, enable, counter, run=run, fault_reset=reset)
    assert len(data) == 8 and data[7] == ref_crc8(data[:7])
    assert data[6] == counter << 4 | reset << 2 | run << 1 | enable
    assert proto.decode_command(data) == CraneCommand(bridge, trolley, hoist, enable, counter, run, reset)


@pytest.mark.parametrize("bad", [
    dict(bridge_ref=32768), dict(hoist_ref=-32769), dict(trolley_ref=1.5), dict(counter=16), dict(counter=-1),
])
def test_encode_command_rejects_unencodable_values(bad):
    kwargs = dict(bridge_ref=0, trolley_ref=0, hoist_ref=0, enable=True, counter=0) | bad
    with pytest.raises(ValueError):
        proto.encode_command(**kwargs)


# --- status ----------------------------------------------------------------------------------------

def test_status_vector_byte_exact():
    status = CraneStatus(CraneState.FAULT, FaultBits.WATCHDOG | FaultBits.ESTOP, LimitBits.HOIST_MAX | LimitBits.BRIDGE_MIN,
                         crc_errors=300, stale_errors=2, enable_active=True, counter=9)
    # byte0 state, byte1 faults, byte2 limits, byte3 crc count mod 256, byte4 stale count, byte5 bit0 enable,
    # byte6 counter << 4, byte7 CRC
    body = bytes([4, 0x21, 0x21, 300 % 256, 2, 1, 9 << 4])
    assert proto.encode_status(status) == sealed(body)
    assert proto.decode_status(sealed(body)) == CraneStatus(CraneState.FAULT, status.faults, status.limits,
                                                            44, 2, True, 9)


def test_status_vector_v2_flags_and_interface_version_byte_exact():
    status = CraneStatus(CraneState.ENABLED, FaultBits.NONE, LimitBits.NONE, 0, 0, enable_active=True, counter=2,
                         run_active=False, remote=True, drive_ready=True, brake_released=False,
                         interlock_zero_ref=True, interface_version=proto.INTERFACE_VERSION)
    # byte5: bit0 EnableActive, bit1 RunActive, bit2 Remote, bit3 DriveReady, bit4 BrakeReleased,
    # bit5 InterlockZeroRef; byte6: counter << 4 | InterfaceVersion
    body = bytes([5, 0, 0, 0, 0, 0b101101, 2 << 4 | 2])
    assert proto.INTERFACE_VERSION == 2
    assert proto.encode_status(status) == sealed(body)
    assert proto.decode_status(sealed(body)) == status
    running = CraneStatus(CraneState.REMOTE_ACTIVE, FaultBits.NONE, LimitBits.NONE, 1, 0, True, 15, run_active=True,
                          remote=True, drive_ready=True, brake_released=True, interface_version=2)
    assert proto.encode_status(running) == sealed(bytes([2, 0, 0, 1, 0, 0b011111, 15 << 4 | 2]))
    # a version-1 PLC's status (reserved zeros) decodes as interface version 0, Local, not ready
    old = proto.decode_status(sealed(bytes([2, 0, 0, 0, 0, 1, 3 << 4])))
    assert (old.interface_version, old.remote, old.drive_ready, old.enable_active) == (0, False, False, True)
    with pytest.raises(ValueError):
        proto.encode_status(CraneStatus(CraneState.READY, FaultBits.NONE, LimitBits.NONE, 0, 0, False, 0,
                                        interface_version=16))


def test_interface_version_is_the_dbc_version_major():
    assert proto.load_dbc().version == "rcbench crane PLC velocity interface 2.0"
    assert proto.INTERFACE_VERSION == 2
    status = proto.load_dbc().get_message_by_name("CraneStatus")
    flags = {name: status.get_signal_by_name(name).start for name in proto.STATUS_FLAG_SIGNALS.values()}
    assert flags == {"EnableActive": 40, "RunActive": 41, "Remote": 42, "DriveReady": 43, "BrakeReleased": 44,
                     "InterlockZeroRef": 45}
    assert status.get_signal_by_name("InterfaceVersion").start == 48


def test_status_unknown_state_is_a_range_error():
    with pytest.raises(CraneFrameError) as info:
        proto.decode_status(sealed(bytes([7, 0, 0, 0, 0, 0, 0])))
    assert info.value.reason == "range"


@given(st.sampled_from(list(CraneState)), st.integers(0, 0x3F), st.integers(0, 0x3F), st.integers(0, 255),
       st.integers(0, 255), st.booleans(), counters, st.integers(0, 0x1F), st.integers(0, 15))
def test_status_round_trip(state, faults, limits, crc_errors, stale_errors, enable, counter, flags, version):
    extra = {attr: bool(flags >> k & 1) for k, attr in enumerate(list(proto.STATUS_FLAG_SIGNALS)[1:])}
    status = CraneStatus(state, FaultBits(faults), LimitBits(limits), crc_errors, stale_errors, enable, counter,
                         interface_version=version, **extra)
    assert proto.decode_status(proto.encode_status(status)) == status


# --- position feedback -----------------------------------------------------------------------------

def test_feedback_vectors_byte_exact():
    position = CranePosition(bridge_mm=-1.0, trolley_mm=575.87, hoist_mm=1500.0, counter=3)
    (bt_id, bt), (h_id, h) = proto.encode_feedback(position)
    assert (bt_id, h_id) == (0x122, 0x123)
    assert bt == sealed(int24_le(-100) + int24_le(57587) + bytes([3 << 4]))
    assert h == sealed(int24_le(150000) + bytes(3) + bytes([3 << 4]))
    fb = proto.decode_feedback(bt_id, bt)
    assert (fb.counter, fb.bridge_mm, fb.trolley_mm, fb.hoist_mm) == (3, -1.0, pytest.approx(575.87), None)
    fh = proto.decode_feedback(h_id, h)
    assert (fh.counter, fh.bridge_mm, fh.trolley_mm, fh.hoist_mm) == (3, None, None, pytest.approx(1500.0))


def test_feedback_saturates_at_the_24_bit_range_and_refuses_non_finite():
    (_, bt), _ = proto.encode_feedback(CranePosition(1e9, -1e9, 0.0, 0))
    fb = proto.decode_feedback(proto.POSITION_BT_ID, bt)
    assert fb.bridge_mm == pytest.approx(proto.POSITION_RAW_MAX * 0.01)
    assert fb.trolley_mm == pytest.approx(proto.POSITION_RAW_MIN * 0.01)
    with pytest.raises(ValueError):
        proto.encode_feedback(CranePosition(float("nan"), 0.0, 0.0, 0))
    with pytest.raises(CraneFrameError):
        proto.decode_feedback(proto.STATUS_ID, bt)


mm = st.integers(min_value=proto.POSITION_RAW_MIN, max_value=proto.POSITION_RAW_MAX)


@given(mm, mm, mm, counters)
def test_feedback_round_trip_at_0_01_mm(bridge_raw, trolley_raw, hoist_raw, counter):
    position = CranePosition(bridge_raw * 0.01, trolley_raw * 0.01, hoist_raw * 0.01, counter)
    (bt_id, bt), (h_id, h) = proto.encode_feedback(position)
    fb, fh = proto.decode_feedback(bt_id, bt), proto.decode_feedback(h_id, h)
    assert round(fb.bridge_mm / 0.01) == bridge_raw and round(fb.trolley_mm / 0.01) == trolley_raw
    assert round(fh.hoist_mm / 0.01) == hoist_raw and fb.counter == fh.counter == counter


# --- malformed frames ------------------------------------------------------------------------------

DECODERS = {
    "command": proto.decode_command,
    "status": proto.decode_status,
    "bt": lambda d: proto.decode_feedback(proto.POSITION_BT_ID, d),
    "h": lambda d: proto.decode_feedback(proto.POSITION_H_ID, d),
}


@pytest.mark.parametrize("which", DECODERS)
@pytest.mark.parametrize("length", [n for n in range(0, 65) if n != 8])
def test_every_wrong_length_is_rejected(which, length):
    with pytest.raises(CraneFrameError) as info:
        DECODERS[which](bytes(length))
    assert info.value.reason == "length" and isinstance(info.value, ValueError)


@pytest.mark.parametrize("which", DECODERS)
def test_every_single_bit_error_is_a_crc_error(which):
    good = {"command": proto.encode_command(1234, -4321, 77, True, 6),
            "status": proto.encode_status(CraneStatus(CraneState.READY, FaultBits.NONE, LimitBits.NONE, 0, 0, False, 1)),
            "bt": proto.encode_feedback(CranePosition(1.0, 2.0, 3.0, 4))[0][1],
            "h": proto.encode_feedback(CranePosition(1.0, 2.0, 3.0, 4))[1][1]}[which]
    DECODERS[which](good)
    for bit in range(64):
        corrupted = bytearray(good)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CraneFrameError) as info:
            DECODERS[which](bytes(corrupted))
        assert info.value.reason == "crc"


# --- speed units -----------------------------------------------------------------------------------

def test_speed_conversion_and_clamping():
    assert proto.speed_to_ref(0.25, 0.5) == 5000
    assert proto.speed_to_ref(-0.5, 0.5) == -10000
    assert proto.speed_to_ref(0.000024, 0.5) == 0 and proto.speed_to_ref(0.000026, 0.5) == 1
    assert proto.speed_to_ref(2.0, 0.5) == 32767 and proto.speed_to_ref(-2.0, 0.5) == -32768  # int16 saturation
    assert proto.ref_to_speed(5000, 0.5) == 0.25
    assert proto.clamp_ref(10001) == (10000, True)
    assert proto.clamp_ref(-20000) == (-10000, True)
    assert proto.clamp_ref(10000) == (10000, False) and proto.clamp_ref(-3) == (-3, False)
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):
            proto.speed_to_ref(bad, 0.5)
    with pytest.raises(ValueError):
        proto.speed_to_ref(0.1, 0.0)


def test_truth_layout():
    assert proto.CRANE_TRUTH.names[:3] == ("t_ns", "state", "faults")
    assert proto.CRANE_TRUTH.size == 8 + 1 + 1 + 9 * 8
    assert proto.CRANE_TRUTH.numpy_dtype().itemsize == proto.CRANE_TRUTH.size


# --- channel specs -----------------------------------------------------------------------------------

def test_channel_specs_parse():
    assert DEFAULT_CHANNEL_SPEC == "udp_multicast"
    assert parse_channel_spec("udp_multicast") == ChannelSpec("udp_multicast", "239.74.163.2", 43120)
    assert parse_channel_spec("udp_multicast:239.1.2.3:43201") == ChannelSpec("udp_multicast", "239.1.2.3", 43201)
    assert parse_channel_spec("socketcan:can0") == ChannelSpec("socketcan", "can0")
    assert parse_channel_spec("socketcan:vcan0") == ChannelSpec("socketcan", "vcan0")
    assert parse_channel_spec("virtual:crane-test") == ChannelSpec("virtual", "crane-test")
    # any python-can interface, its channel verbatim (numeric ones as int for can.Bus)
    assert parse_channel_spec("pcan:PCAN_USBBUS1") == ChannelSpec("pcan", "PCAN_USBBUS1")
    assert parse_channel_spec("kvaser:0").python_can_channel == 0
    assert parse_channel_spec("slcan:/dev/ttyACM0@115200") == ChannelSpec("slcan", "/dev/ttyACM0@115200")
    assert parse_channel_spec("vector:0,1").python_can_channel == "0,1"
    assert parse_channel_spec("socketcan:0").python_can_channel == "0"
    for interface in ("socketcan", "pcan", "kvaser", "vector", "ixxat", "slcan", "gs_usb", "neovi", "nixnet"):
        assert parse_channel_spec(f"{interface}:0").interface == interface


@pytest.mark.parametrize("spec", [
    "", "can0", "pcan", "pcan:", "pcan:PCAN USBBUS1", "nosuchbus:0", "udp_multicast:224.0.0.1:43201", "udp_multicast:127.0.0.9:43201",
    "udp_multicast:239.1.2.3", "udp_multicast:239.1.2.3:http", "udp_multicast:239.1.2.3:80",
    "udp_multicast:239.1.2.3:43201:0", "udp_multicast:ff15::1:43201", "socketcan:", "socketcan:can0 x",
    "virtual:", "virtual:a/b",
])
def test_bad_channel_specs_are_clear_value_errors(spec):
    with pytest.raises(ValueError):
        parse_channel_spec(spec)
    with pytest.raises(ValueError):
        open_bus(spec)


@pytest.mark.parametrize("spec, bitrate, options, message", [
    ("pcan:PCAN_USBBUS1", 12, None, "bitrate: expected an integer 10000..1000000"),
    ("pcan:PCAN_USBBUS1", True, None, "bitrate: expected an integer"),
    ("udp_multicast", 500000, None, "udp_multicast is not a physical bus and has no bitrate"),
    ("pcan:PCAN_USBBUS1", None, {"fd": True}, "'fd' cannot be set"),
    ("udp_multicast", None, {"hop_limit": 1}, "'hop_limit' cannot be set"),
    ("pcan:PCAN_USBBUS1", None, {"channel": "x"}, "'channel' cannot be set"),
    ("pcan:PCAN_USBBUS1", None, {"bitrate": 500000}, "give it as crane.bitrate"),
    ("pcan:PCAN_USBBUS1", None, {"Bad-Key": 1}, "expected a python-can keyword"),
    ("pcan:PCAN_USBBUS1", None, {"data_bitrate": [1]}, "expected a string, number or boolean"),
    ("virtual:x", None, {"bitrate_switch": True}, "virtual buses take no options"),
])
def test_bad_bus_options_are_value_errors_before_any_driver_is_touched(spec, bitrate, options, message):
    with pytest.raises(ValueError, match=message):
        open_bus(spec, bitrate=bitrate, options=options)


def test_bus_options_reach_python_can(monkeypatch):
    seen = {}

    def fake_bus(**kwargs):
        seen.update(kwargs)
        return "bus"

    monkeypatch.setattr(can, "Bus", fake_bus)
    assert open_bus("kvaser:0", bitrate=250000, options={"sjw": 2, "driver_mode": False}) == "bus"
    assert seen == {"interface": "kvaser", "channel": 0, "bitrate": 250000, "sjw": 2, "driver_mode": False}
    seen.clear()
    open_bus("pcan:PCAN_USBBUS1", options={"context": "bench1"})
    assert seen == {"interface": "pcan", "channel": "PCAN_USBBUS1", "context": "bench1"}
    seen.clear()
    open_bus("udp_multicast")
    assert seen["hop_limit"] == 0 and seen["fd"] is False


@pytest.mark.parametrize("spec, driver", [
    ("pcan:PCAN_USBBUS1", "PCAN-Basic"), ("kvaser:0", "Kvaser CANlib"), ("gs_usb:0", "pyusb"),
    ("vector:0", "Vector XL"), ("slcan:/dev/rcbench-no-such-tty", "pyserial"),
])
def test_absent_driver_is_a_clear_os_error(spec, driver):
    """None of these drivers is installed here: the error names the interface, the driver it needs and
    python-can's own message (for kvaser python-can itself fails with a NameError)."""
    try:
        bus = open_bus(spec, bitrate=500000)
    except CanInterfaceUnavailable as exc:
        message = str(exc)
    else:                                     # pragma: no cover - a machine with this adapter
        bus.shutdown()
        pytest.skip(f"{spec} is present here")
    assert message.startswith(f"CAN interface {spec} cannot be opened: it needs ") and driver in message
    assert "(python-can: " in message
    assert isinstance(CanInterfaceUnavailable(), OSError)


def test_udp_multicast_bus_has_hop_limit_zero_and_echoes():
    bus = open_bus("udp_multicast:239.74.163.2:43201")
    try:
        sock = bus._multicast._socket
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        bus.send(can.Message(arbitration_id=0x7AB, data=b"\x01\x02", is_extended_id=False))
        echo = bus.recv(timeout=1.0)
        assert echo is not None and echo.arbitration_id == 0x7AB and bytes(echo.data) == b"\x01\x02"
    finally:
        bus.shutdown()


def test_virtual_bus_round_trip():
    a, b = open_bus("virtual:crane-test-codec"), open_bus("virtual:crane-test-codec")
    try:
        a.send(can.Message(arbitration_id=proto.COMMAND_ID, data=proto.encode_command(1, 2, 3, True, 4),
                           is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert proto.decode_command(bytes(msg.data)) == CraneCommand(1, 2, 3, True, 4)
        assert a.recv(timeout=0) is None       # receive_own_messages=False
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.hardware
@pytest.mark.parametrize("iface", ["vcan0", "can0"])
def test_socketcan_round_trip_where_present(iface):
    try:
        a = open_bus(f"socketcan:{iface}")
    except (OSError, can.CanError) as exc:
        pytest.skip(f"socketcan {iface} not available here: {exc}")
    b = open_bus(f"socketcan:{iface}")
    try:
        data = proto.encode_command(0, 0, 0, False, 0)
        a.send(can.Message(arbitration_id=proto.COMMAND_ID, data=data, is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and bytes(msg.data) == data
    finally:
        a.shutdown()
        b.shutdown()
