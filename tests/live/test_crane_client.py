"""CraneClient (harness/live/crane_client.py): bytes on the wire checked by hand on python-can's virtual bus,
then against the emulator process over udp_multicast (latency and status period measured)."""

from __future__ import annotations

import bisect
import itertools
import math
import statistics
import struct
import subprocess
import sys
import threading
import time
from dataclasses import replace

import can
import pytest

from crane_reference import sealed
from rcbench.harness.live.crane_client import AxisMapping, CraneClient, SentFrame, interface_problems
from rcbench.protocols import crane as proto
from rcbench.protocols.backplane import WIRE_EVENT, BackplaneConfig, open_session, payload_digest
from rcbench.protocols.crane import CraneState, FaultBits, LimitBits, RatedSpeeds, WireVerdict
from rcbench.emulators.launcher import stop_processes

_channels = itertools.count()






def status_bytes(state: int, faults: int = 0, counter: int = 0) -> bytes:
    return sealed(bytes([state, faults, 0, 0, 0, 1, counter << 4]))


def bt_bytes(bridge_raw: int, trolley_raw: int, counter: int = 0) -> bytes:
    return sealed((bridge_raw & 0xFFFFFF).to_bytes(3, "little") + (trolley_raw & 0xFFFFFF).to_bytes(3, "little")
                  + bytes([counter << 4]))


def h_bytes(hoist_raw: int, counter: int = 0) -> bytes:
    return sealed((hoist_raw & 0xFFFFFF).to_bytes(3, "little") + bytes(3) + bytes([counter << 4]))


@pytest.fixture
def pair():
    """A client and a raw peer bus on a private in-process virtual channel."""
    channel = f"virtual:crane-test-client-{next(_channels)}"
    client = CraneClient(channel, RatedSpeeds(bridge=0.5, trolley=0.5, hoist=0.2))
    peer = can.Bus(interface="virtual", channel=channel.split(":", 1)[1])
    yield client, peer
    client.close()
    peer.shutdown()


def peer_send(peer, can_id: int, data: bytes, **kw) -> None:
    peer.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw))


def test_send_command_bytes_and_counter(pair):
    client, peer = pair
    sent = client.send_command(0.25, v_bridge_mps=-0.1, v_hoist_mps=0.05)
    expected = sealed(struct.pack("<hhh", -2000, 5000, 2500) + bytes([0 << 4 | 1]))
    msg = peer.recv(timeout=1.0)
    assert msg.arbitration_id == 0x120 and not msg.is_extended_id and bytes(msg.data) == expected
    assert sent == SentFrame(sent.t_ns, 0x120, expected, 0) and sent.t_ns <= time.monotonic_ns()
    counters = [client.send_command(0.0, enable=False).counter for _ in range(17)]
    assert counters == [*range(1, 16), 0, 1]
    last = peer.recv(timeout=1.0)
    for _ in range(16):
        last = peer.recv(timeout=1.0)
    assert bytes(last.data) == sealed(struct.pack("<hhh", 0, 0, 0) + bytes([1 << 4 | 0]))


def test_run_and_fault_reset_bits(pair):
    client, peer = pair
    client.send_command(0.0, run=True)
    client.send_command(0.0, run=False, fault_reset=True)
    client.send_robot_x(0.0, enable=False, run=False)
    frames = [bytes(peer.recv(timeout=1.0).data) for _ in range(3)]
    assert frames == [sealed(bytes(6) + bytes([0 << 4 | 0b011])), sealed(bytes(6) + bytes([1 << 4 | 0b101])),
                      sealed(bytes(6) + bytes([2 << 4 | 0b000]))]


def test_interface_problems_name_local_mode_and_an_old_plc():
    status = proto.CraneStatus(CraneState.READY, FaultBits.NONE, LimitBits.NONE, 0, 0, False, 0, remote=True,
                               drive_ready=True, interface_version=proto.INTERFACE_VERSION)
    assert interface_problems(status) == []
    local = interface_problems(replace(status, remote=False))
    assert local == ["the PLC is in Local mode (Remote = 0): switch it to Remote at the panel"]
    old = interface_problems(proto.decode_status(sealed(bytes([1, 0, 0, 0, 0, 0, 0]))))
    assert len(old) == 1 and "interface version 0 (a version-1 PLC" in old[0] and "speaks version 2" in old[0]


def test_commands_saturate_at_100_percent(pair):
    client, peer = pair
    client.send_command(2.0, v_bridge_mps=-3.0, v_hoist_mps=0.2000001)
    data = bytes(peer.recv(timeout=1.0).data)
    assert struct.unpack("<hhh", data[:6]) == (-10000, 10000, 10000)
    assert client.counters["tx_saturated"] == 1


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), None, "0.1"])
def test_non_finite_commands_raise_and_send_nothing(pair, bad):
    client, peer = pair
    for kwargs in ({"v_trolley_mps": bad}, {"v_trolley_mps": 0.0, "v_bridge_mps": bad},
                   {"v_trolley_mps": 0.0, "v_hoist_mps": bad}):
        with pytest.raises(ValueError):
            client.send_command(**kwargs)
    assert peer.recv(timeout=0.05) is None and client.counter == 0


def test_rated_speeds_are_validated():
    with pytest.raises(ValueError, match="hoist"):
        CraneClient("virtual:crane-test-client-rated", RatedSpeeds(0.5, 0.5, 0.0))
    with pytest.raises(ValueError):
        CraneClient("udp_multicast:127.0.0.9:43250")


def test_poll_decodes_filters_and_counts(pair):
    client, peer = pair
    assert client.poll() == [] and client.latest_status is None and math.isinf(client.status_age_s())
    peer_send(peer, 0x121, status_bytes(CraneState.REMOTE_ACTIVE, FaultBits.OVERSPEED_REQUEST, counter=3))
    peer_send(peer, 0x122, bt_bytes(-100, 57587, counter=7))
    peer_send(peer, 0x120, sealed(bytes(7)))                                # a command (echo): skipped
    peer_send(peer, 0x121, status_bytes(CraneState.READY, counter=3))        # repeated counter: stale
    peer_send(peer, 0x121, status_bytes(CraneState.READY, counter=4)[:6])    # short
    bad = bytearray(status_bytes(CraneState.FAULT, counter=4))
    bad[1] ^= 0x01
    peer_send(peer, 0x121, bytes(bad))                                       # crc
    peer_send(peer, 0x121, status_bytes(9, counter=4))                       # unknown state
    peer_send(peer, 0x555, bytes(8))                                         # unknown id
    peer_send(peer, 0x121, status_bytes(1, counter=4), is_extended_id=True)  # extended
    frames = client.poll()
    assert [(f.can_id, f.error) for f in frames] == [
        (0x121, None), (0x122, None), (0x121, "stale"), (0x121, "length"), (0x121, "crc"), (0x121, "range"),
        (0x555, "unknown_id"), (0x121, "format")]
    assert frames[0].decoded.state == CraneState.REMOTE_ACTIVE
    assert frames[0].decoded.faults == FaultBits.OVERSPEED_REQUEST and frames[0].decoded.limits == LimitBits.NONE
    assert frames[1].decoded.trolley_mm == pytest.approx(575.87) and frames[1].decoded.bridge_mm == -1.0
    assert frames[3].data == status_bytes(CraneState.READY, counter=4)[:6] and frames[4].data == bytes(bad)
    assert all(isinstance(f.data, bytes) and 0 <= f.t_ns - f.stamp_ns < 1e9 for f in frames)
    assert client.latest_status.state == CraneState.REMOTE_ACTIVE and client.status_age_s() < 1.0
    assert client.latest_position is None                     # hoist not yet known
    c = client.counters
    assert (c["rx_status"], c["rx_position"], c["rx_echoes"], c["rx_stale"], c["rx_length"], c["rx_crc"],
            c["rx_range"], c["rx_unknown_id"], c["rx_format"]) == (1, 1, 1, 1, 1, 1, 1, 1, 1)
    peer_send(peer, 0x123, h_bytes(150000, counter=7))
    client.poll()
    assert client.latest_position == proto.CranePosition(-1.0, pytest.approx(575.87), pytest.approx(1500.0), 7)
    assert client.latest_trolley_m == pytest.approx(0.57587)
    peer_send(peer, 0x122, bt_bytes(0, 60000, counter=8))
    client.poll()
    assert client.latest_position.trolley_mm == pytest.approx(600.0) and client.latest_position.counter == 8


# --- against the emulator process -------------------------------------------------------------------

@pytest.mark.slow
def test_client_drives_the_emulator_and_measures_latency():
    port, base_port = 43260, 17160
    channel = f"udp_multicast:239.74.163.2:{port}"
    backplane = BackplaneConfig(bench="crane-test-client", base_port=base_port)
    proc = subprocess.Popen([sys.executable, "-m", "rcbench.emulators.crane", "--channel", channel,
                             "--bench", backplane.bench, "--base-port", str(base_port),
                             "--local-drives"],      # a PLC without a world integrates its drives itself
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = open_session(backplane, None)
    rx_events: list[tuple] = []
    lock = threading.Lock()

    def on_rx(sample) -> None:
        with lock:
            rx_events.extend(WIRE_EVENT.unpack_many(bytes(sample.payload.to_bytes())))

    sub = session.declare_subscriber(backplane.keys.wire_rx("crane"), on_rx)
    client = CraneClient(channel)
    sent: list[SentFrame] = []
    statuses: list[int] = []

    def cycle(seconds: float, v: float, enable: bool = True, run: bool = True) -> None:
        deadline = time.monotonic()
        end = deadline + seconds
        while deadline < end:
            sent.append(client.send_command(v, enable=enable, run=run and enable))
            statuses.extend(f.stamp_ns for f in client.poll() if f.can_id == proto.STATUS_ID and f.error is None)
            deadline += proto.COMMAND_PERIOD_S
            time.sleep(max(0.0, deadline - time.monotonic()))

    try:
        end = time.monotonic() + 15
        while not (client.latest_status and client.latest_status.state == CraneState.READY and rx_events):
            assert time.monotonic() < end and proc.poll() is None, "emulator did not come up"
            cycle(0.05, 0.0, enable=False)
        x0 = client.latest_trolley_m
        cycle(0.06, 0.0, run=False)       # the start-up handshake: Enable at zero speed, then Run at zero
        assert client.latest_status.state == CraneState.ENABLED and client.latest_status.enable_active
        assert client.latest_status.remote and client.latest_status.drive_ready
        assert client.latest_status.interface_version == proto.INTERFACE_VERSION
        cycle(0.06, 0.0)
        assert client.latest_status.state == CraneState.REMOTE_ACTIVE and client.latest_status.brake_released
        cycle(1.5, 0.1)
        assert client.latest_status.state == CraneState.REMOTE_ACTIVE and client.latest_status.faults == 0
        assert 0.08 < client.latest_trolley_m - x0 < 0.16
        cycle(0.03, 0.0)                  # the safe stop: zero speed, then Enable low
        cycle(1.0, 0.0, enable=False)
        assert client.latest_status.state == CraneState.READY
        assert client.counters["rx_crc"] == client.counters["rx_length"] == client.counters["rx_stale"] == 0
        time.sleep(0.1)
        # Equal payloads repeat every 16 frames (4-bit counter): match each send to the first
        # receive stamp of the same digest after it.
        with lock:
            stamps: dict[int, list[int]] = {}
            verdicts: dict[int, int] = {}
            for t_ns, _ident, _length, digest, verdict in rx_events:
                stamps.setdefault(digest, []).append(t_ns)
                verdicts[digest] = verdict
        first_event_ns = min(e[0] for e in rx_events)
        measured = [f for f in sent if f.t_ns > first_event_ns]   # once the backplane was connected
        latencies_us = []
        for f in measured:
            candidates = stamps.get(payload_digest(f.data), [])
            i = bisect.bisect_left(candidates, f.t_ns)
            if i < len(candidates) and candidates[i] - f.t_ns < 100_000_000:
                latencies_us.append((candidates[i] - f.t_ns) / 1e3)
        assert len(latencies_us) > 0.95 * len(measured) > 200    # loopback multicast: next to no loss
        assert all(verdicts[payload_digest(f.data)] == WireVerdict.VALID for f in sent[-50:])
        periods_ms = [(b - a) / 1e6 for a, b in zip(statuses, statuses[1:])]
        q = statistics.quantiles(latencies_us, n=100)
        print(f"\nCAN one-way latency client->emulator (udp_multicast, kernel rx stamp): n={len(latencies_us)} "
              f"p50={q[49]:.0f} us p99={q[98]:.0f} us max={max(latencies_us):.0f} us")
        print(f"status period: n={len(periods_ms)} median={statistics.median(periods_ms):.2f} ms "
              f"min={min(periods_ms):.2f} max={max(periods_ms):.2f} ms")
        assert statistics.median(periods_ms) == pytest.approx(20.0, abs=2.0)
    finally:
        client.close()
        sub.undeclare()
        session.close()
        stop_processes([proc])


@pytest.mark.parametrize("mapping, refs", [
    (AxisMapping("trolley", 1), (0, 5000, 0)),
    (AxisMapping("trolley", -1), (0, -5000, 0)),
    (AxisMapping("bridge", -1), (-5000, 0, 0)),
])
def test_robot_x_goes_to_the_mapped_axis_with_its_sign(mapping, refs):
    channel = f"virtual:crane-test-client-{next(_channels)}"
    with CraneClient(channel, RatedSpeeds(0.5, 0.5, 0.2), robot_x=mapping) as client:
        peer = can.Bus(interface="virtual", channel=channel.split(":", 1)[1])
        try:
            sent = client.send_robot_x(0.25)
            assert struct.unpack("<hhh", sent.data[:6]) == refs       # bridge, trolley, hoist
            with pytest.raises(ValueError, match="robot's x must be a finite number"):
                client.send_robot_x(math.nan)
            peer_send(peer, 0x122, bt_bytes(10000, 60000))
            peer_send(peer, 0x123, h_bytes(150000))
            client.poll()
            axis_mm = {"bridge": 100.0, "trolley": 600.0}[mapping.axis]
            assert client.latest_robot_x_m == pytest.approx(mapping.sign * axis_mm / 1000.0)
        finally:
            peer.shutdown()


@pytest.mark.parametrize("axis, sign, message", [
    ("x", 1, "must be one of bridge, trolley, hoist"), ("trolley", 0, "must be \\+1 or -1"),
    ("trolley", True, "must be \\+1 or -1"),
])
def test_bad_axis_mapping(axis, sign, message):
    with pytest.raises(ValueError, match=message):
        AxisMapping(axis, sign)
