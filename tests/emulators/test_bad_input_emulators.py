"""Bad input over real sockets and buses (issue 5): nothing crashes, nothing moves.

The emulators run as subprocesses and are attacked through their real wires: the iiwa's UDP command
port (oversized, truncated, spliced, NaN/inf datagrams, replays, spoofed sources), the crane's CAN bus
(remote, error, extended-id and FD frames, DLC mismatches, non-frames, stale and replayed counters),
and every emulator's Zenoh fault key and the plant's control key (garbage JSON).  Each test checks
that the emulator stays alive (process running, liveliness token present), counts the rejections
(status JSON, wire_rx events, event log) and does not move unless a valid command says so.
The client side (iiwa state from spoofed addresses, crane frames with bad CRCs and stale counters)
runs in-process on real sockets / python-can's virtual bus.

What the iiwa does with a 48-byte datagram is what the robot does (issue 9.2): it is the servo's new
destination, whatever it is -- a non-finite or unreachable one ends the application (state stops, exit
code 4), a far one is executed and recorded as a hazard event.  So the iiwa's flood here is of datagrams
that are not commands (other lengths: ignored and counted), and the replay test shows the hazard: the
protocol has no sequence number, so a replayed pose is a new destination, executed, and a far one is
in the events.  A CAN frame replayed with a repeated or older alive counter is stale and rejected; the
4-bit counter cannot tell a replay with a fresh counter from the genuine next frame (CAN has no
authentication; the alive counter detects repeated and delayed frames, not a deliberate injection).

Ports of this file: Zenoh base 17900-17950, UDP 37000-37199, CAN multicast 43700-43719, benches fuzz-*.
"""

from __future__ import annotations

import json
import random
import socket
import struct
import subprocess
import sys
import threading
import time

import can
import msgpack
import numpy as np
import pytest
from can.interfaces.udp_multicast.utils import pack_message

from rcbench.controllers import kinematics as kin
from rcbench.emulators.launcher import EmulatorSet
from samples import split_samples, world_command
from rcbench.harness.live.crane_client import CraneClient
from rcbench.harness.live.iiwa_client import IiwaClient
from rcbench.protocols import crane as crane_proto
from rcbench.protocols import iiwa as iiwa_proto
from rcbench.protocols.backplane import EE_POSITION, TROLLEY_POSITION, WIRE_EVENT, BackplaneConfig, open_session
from rcbench.protocols.crane import CraneState, FaultBits, LimitBits, WireVerdict
from rcbench.protocols.iiwa import HOME_POSE, CommandVerdict, IiwaState

GROUP = "239.74.163.2"
HOME_P = np.array(HOME_POSE.position_m)
NON_FINITE_PATTERNS = tuple(struct.pack("<Q", bits) for bits in (
    0x7FF8000000000000, 0xFFF8000000000000, 0x7FF0000000000001, 0x7FF4000000000000,
    0x7FFFFFFFFFFFFFFF, 0xFFFFFFFFFFFFFFFF, 0x7FF0000000000000, 0xFFF0000000000000))


# --- helpers -----------------------------------------------------------------------------------------

class Backplane:
    """A test's own Zenoh session on one bench: collects what it is told to, checks liveliness."""

    def __init__(self, bench: str, base_port: int, **keys: str) -> None:
        self.config = BackplaneConfig(bench, base_port)
        self.keys = self.config.keys
        self.session = open_session(self.config, None)
        self._lock = threading.Lock()
        self._samples: dict[str, list[bytes]] = {name: [] for name in keys}
        self._subs = [self.session.declare_subscriber(key, self._collector(name)) for name, key in keys.items()]

    def _collector(self, name: str):
        def collect(sample) -> None:
            samples = split_samples(self.config.bench, str(sample.key_expr), bytes(sample.payload.to_bytes()))
            with self._lock:
                self._samples[name].extend(samples)
        return collect

    def taken(self, name: str) -> list[bytes]:
        with self._lock:
            return list(self._samples[name])

    def clear(self, name: str) -> None:
        with self._lock:
            self._samples[name].clear()

    def json(self, name: str) -> list[dict]:
        return [json.loads(s) for s in self.taken(name)]

    def fresh_status(self, name: str = "status", timeout_s: float = 3.0) -> dict:
        """A status JSON published after this call (the emulators publish at 5 Hz)."""
        seen = len(self.taken(name))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            samples = self.taken(name)
            if len(samples) > seen:
                return json.loads(samples[-1])
            time.sleep(0.02)
        raise AssertionError(f"no fresh {name} within {timeout_s} s")

    def status_until(self, name: str, condition, timeout_s: float = 10.0) -> dict:
        """The first fresh status JSON that meets ``condition`` (the last one seen if none does in time)."""
        end = time.monotonic() + timeout_s
        status = self.fresh_status(name)
        while not condition(status) and time.monotonic() < end:
            status = self.fresh_status(name)
        return status

    def put(self, key: str, payload: bytes) -> None:
        """Put that is never dropped for congestion (a test counts on every one arriving)."""
        import zenoh

        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def alive(self, emulator: str) -> bool:
        return any(reply.ok is not None for reply in self.session.liveliness().get(self.keys.alive(emulator),
                                                                                  timeout=1.0))

    def wait_alive(self, emulator: str, timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.alive(emulator):
                return
            time.sleep(0.1)
        raise AssertionError(f"{emulator} never came alive")

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def udp_socket(address: tuple[str, int], timeout_s: float = 3.0) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(address)
    sock.settimeout(timeout_s)
    return sock


def drain(sock: socket.socket) -> list[bytes]:
    """Everything queued in ``sock`` (non-blocking)."""
    out = []
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(65535))
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(3.0)
    return out


def command_at(dx_mm: float) -> bytes:
    """A valid command: the home pose moved ``dx_mm`` along x."""
    return iiwa_proto.encode_command(HOME_POSE.translated_m(dx_mm / 1000.0))


def flange_x_mm(state_payload: bytes) -> float:
    return kin.forward(iiwa_proto.decode_state(state_payload).joint_pos_rad)[0][0] * 1000.0


def iiwa_args(bench: str, base_port: int, udp_base: int, *extra: str) -> list[str]:
    return ["rcbench.emulators.iiwa", "--bench", bench, "--base-port", str(base_port), "--command-port", str(udp_base),
            "--state-port", str(udp_base + 1), "--profile", "fast", "--no-command-timeout-s", "60", *extra]


def iiwa_backplane(bench: str, base_port: int) -> Backplane:
    keys = BackplaneConfig(bench).keys
    return Backplane(bench, base_port, status=keys.status("iiwa"), events=keys.events("iiwa"),
                     ee=keys.ee_position, rx=keys.wire_rx("iiwa"), truth=keys.truth("iiwa"))


# --- iiwa: malformed, oversized, non-finite and spoofed datagrams --------------------------------------

def iiwa_flood() -> list[tuple[CommandVerdict, bytes]]:
    """(expected verdict, datagram) of the flood; valid commands are not among them."""
    home = command_at(0.0)
    other = command_at(3.0)
    rng = random.Random(3)
    flood = [(CommandVerdict.WRONG_LENGTH, home[:n]) for n in range(48)]                    # truncated
    flood += [(CommandVerdict.WRONG_LENGTH, home + home[:k]) for k in (1, 8, 47, 48)]        # extended, doubled
    flood.append((CommandVerdict.WRONG_LENGTH, bytes(iiwa_proto.STATE_SIZE)))               # a state to the robot
    for _ in range(12):                                                                       # spliced
        data = home[:rng.randint(0, 48)] + other[rng.randint(0, 48):]
        if len(data) != 48:
            flood.append((CommandVerdict.WRONG_LENGTH, data))
    # oversized, up to the largest UDP payload; the emulator reads into a 2048-byte buffer, so wire_rx
    # logs the longer ones with length 2048 -- still not 48
    flood += [(CommandVerdict.WRONG_LENGTH, home * (n // 48) + bytes(n % 48))
              for n in (1500, 2047, 2048, 2049, 9000, 32768, 65507)]
    return flood


@pytest.mark.slow
def test_iiwa_flood_from_the_pc_and_a_spoofed_source_is_counted_and_never_moves_until_a_command(spawn, closing):
    bench, base, udp = "fuzz-iiwa-flood", 17900, 37000
    spawn(*world_command(bench, base))
    proc = spawn(*iiwa_args(bench, base, udp))
    pc = udp_socket(("127.0.0.1", udp + 1))
    spoofer = udp_socket(("127.0.0.2", udp + 2))          # another host's address on the loopback net
    bp = iiwa_backplane(bench, base)
    for thing in (pc, spoofer, bp):
        closing(thing)
    bp.wait_alive("iiwa")
    pc.recv(4096)                                         # the robot streams state
    time.sleep(0.5)                                       # let the subscriptions reach the emulator
    bp.clear("ee")

    flood = iiwa_flood()
    for i, (_, datagram) in enumerate(flood):
        (pc if i % 2 else spoofer).sendto(datagram, ("127.0.0.1", udp))
        if len(datagram) > 4096 or i % 20 == 19:
            time.sleep(0.005)                             # within the socket buffer: the counts must be exact
    time.sleep(0.5)
    states_during_flood = drain(pc)

    status = bp.fresh_status()
    assert proc.poll() is None and bp.alive("iiwa")
    expected = {v.name.lower(): sum(1 for verdict, _ in flood if verdict == v) for v in CommandVerdict}
    assert status["rx_datagrams"] == len(flood)
    assert status["rx_verdicts"] == expected and status["rx_rejected"] == len(flood)
    assert status["connected"] is False and status["client"] is None
    rx = [WIRE_EVENT.unpack(s) for s in bp.taken("rx")]
    assert sorted(e[4] for e in rx) == sorted(int(v) for v, _ in flood)
    # no motion: every flange sample of the world (100 Hz) and every state datagram sent meanwhile is home
    ee = np.array([EE_POSITION.unpack(s)[1:] for s in bp.taken("ee")])
    assert len(ee) > 10 and np.abs(ee - HOME_P).max() < 1e-9
    assert len(states_during_flood) > 30
    assert all(abs(flange_x_mm(s) - HOME_POSE.x_mm) < 1e-6 for s in states_during_flood)
    truth = [iiwa_proto.IIWA_TRUTH.unpack(s) for s in bp.taken("truth")]
    assert {t[-1] for t in truth} == {0} and all(t[1] == HOME_P[0] for t in truth)   # target untouched
    rejected_events = [e for e in bp.json("events") if e["message"].startswith("command ignored")]
    assert rejected_events and {e["source"].split(":")[0] for e in rejected_events} == {"127.0.0.1", "127.0.0.2"}
    assert drain(spoofer) == []                           # state goes to the configured PC only

    # The wire has no authentication (design.md §2.2): a VALID command is valid from any source.  The robot
    # follows it, but still streams state to the configured PC address, not to the sender.
    for _ in range(20):
        spoofer.sendto(command_at(2.0), ("127.0.0.1", udp))
        time.sleep(0.01)
    time.sleep(0.2)
    status = bp.fresh_status()
    assert status["rx_verdicts"]["valid"] == 20 and status["client"] == f"127.0.0.2:{udp + 2}"
    assert flange_x_mm(drain(pc)[-1]) == pytest.approx(HOME_POSE.x_mm + 2.0, abs=0.01)
    assert drain(spoofer) == []
    # ... and so is a non-finite one: from any source it ends the application (the robot loop's handler)
    nan_pose = command_at(2.0)[:8] + NON_FINITE_PATTERNS[0] + command_at(2.0)[16:]
    spoofer.sendto(nan_pose, ("127.0.0.1", udp))
    assert proc.wait(10) == 4
    assert "application ended" in proc.stderr.read()
    print(f"\niiwa flood: {len(flood)} datagrams (up to 65507 bytes) from 127.0.0.1 and 127.0.0.2 "
          f"rejected as {expected}; {len(states_during_flood)} state datagrams sent meanwhile")


@pytest.mark.slow
def test_iiwa_replayed_command_is_executed_and_a_far_one_is_recorded_as_a_hazard(spawn, closing):
    """No sequence number on the wire: a replay is a new destination, executed as the robot would.  A
    stale pose replayed after the robot has moved on is a far step: it moves the arm back, and the hazard
    (the step, in mm) is in the events -- the bench's safety is the harness's, not the robot's."""
    bench, base, udp = "fuzz-iiwa-replay", 17910, 37010
    spawn(*world_command(bench, base))
    proc = spawn(*iiwa_args(bench, base, udp))
    pc = udp_socket(("127.0.0.1", udp + 1))
    attacker = udp_socket(("127.0.0.1", udp + 2))
    bp = iiwa_backplane(bench, base)
    for thing in (pc, attacker, bp):
        closing(thing)
    bp.wait_alive("iiwa")
    pc.recv(4096)
    time.sleep(0.5)

    recorded = {}
    for k in range(41):                                   # the controller moves +40 mm at 0.1 m/s
        datagram = command_at(float(k))
        pc.sendto(datagram, ("127.0.0.1", udp))
        if k in (0, 30):
            recorded[k] = datagram                        # what a listener on the wire recorded
        time.sleep(0.01)
    for _ in range(30):                                   # and holds there
        pc.sendto(command_at(40.0), ("127.0.0.1", udp))
        time.sleep(0.01)
    time.sleep(0.1)
    assert flange_x_mm(drain(pc)[-1]) == pytest.approx(HOME_POSE.x_mm + 40.0, abs=0.01)
    before = bp.fresh_status()
    assert before["rx_verdicts"]["valid"] == 71 and before["hazards"] == 0

    # the pose recorded at the start, replayed 40 mm away: executed (the arm goes back), one hazard
    for _ in range(10):
        attacker.sendto(recorded[0], ("127.0.0.1", udp))
        time.sleep(0.01)
    time.sleep(0.4)
    after = bp.fresh_status()
    assert after["rx_verdicts"]["hazard_step"] == 1 and after["rx_verdicts"]["valid"] == 71 + 9
    assert after["largest_step_mm"] == pytest.approx(40.0, abs=0.01)
    assert flange_x_mm(drain(pc)[-1]) == pytest.approx(HOME_POSE.x_mm, abs=0.05)
    hazards = [e for e in bp.json("events") if e.get("kind") == "hazard"]
    assert len(hazards) == 1 and hazards[0]["step_mm"] == pytest.approx(40.0, abs=0.01)
    assert hazards[0]["source"] == f"127.0.0.1:{udp + 2}"

    # the pose recorded at +30 mm: another far step, executed and recorded
    attacker.sendto(recorded[30], ("127.0.0.1", udp))
    time.sleep(0.4)
    assert bp.fresh_status()["hazards"] == 2
    assert flange_x_mm(drain(pc)[-1]) == pytest.approx(HOME_POSE.x_mm + 30.0, abs=0.05)
    assert proc.poll() is None and bp.alive("iiwa")


# --- crane: frames that are not valid commands ----------------------------------------------------------

def crane_backplane(bench: str, base_port: int) -> Backplane:
    keys = BackplaneConfig(bench).keys
    return Backplane(bench, base_port, status=keys.status("crane"), events=keys.events("crane"),
                     position=keys.trolley_position, rx=keys.wire_rx("crane"), truth=keys.truth("crane"))


def wait_crane_state(bp: Backplane, state: str, timeout_s: float = 15.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if bp.taken("status") and json.loads(bp.taken("status")[-1])["state"] == state:
            return
        time.sleep(0.05)
    raise AssertionError(f"crane never {state}")


TRUTH_STATE, TRUTH_TROLLEY_CMD, TRUTH_TROLLEY_V = 1, 4, 7     # CRANE_TRUTH indices


@pytest.mark.slow
def test_crane_bus_garbage_and_replayed_counters_are_counted_and_never_move(spawn, closing):
    bench, base, port = "fuzz-crane", 17920, 43700
    spawn(*world_command(bench, base))
    proc = spawn("rcbench.emulators.crane", "--channel", f"udp_multicast:{GROUP}:{port}", "--bench", bench,
                 "--base-port", str(base))
    bus = can.Bus(interface="udp_multicast", channel=GROUP, port=port, hop_limit=0, fd=False)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)     # never off this host
    bp = crane_backplane(bench, base)
    for thing in (bus, raw, bp):
        closing(thing)
    bp.wait_alive("crane")
    wait_crane_state(bp, "READY")
    start = json.loads(bp.taken("status")[-1])["position_m"]

    def send(can_id: int, data: bytes = b"", **kw) -> None:
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw))

    def send_raw(message: can.Message | None = None, datagram: bytes | None = None) -> None:
        raw.sendto(pack_message(message) if message is not None else datagram, (GROUP, port))

    fresh = crane_proto.encode_command(0, 10000, 0, True, 1)         # full speed, counter 1: would be valid
    send(crane_proto.COMMAND_ID, crane_proto.encode_command(0, 0, 0, False, 0))   # counter 0, Enable low
    time.sleep(0.05)
    rng = random.Random(9)
    n = 40
    for _ in range(n):
        # CAN format violations carrying a valid fresh payload: judged FORMAT, never a command
        send(crane_proto.COMMAND_ID, is_remote_frame=True, dlc=8)
        send(crane_proto.COMMAND_ID, fresh, is_error_frame=True)
        send(crane_proto.COMMAND_ID, fresh, is_extended_id=True)
        # datagrams that are no CAN frame for python-can: undecodable
        send_raw(can.Message(arbitration_id=crane_proto.COMMAND_ID, dlc=8, data=fresh[:3], is_extended_id=False,
                             check=False))                                         # DLC 8, 3 data bytes
        send_raw(can.Message(arbitration_id=0x920, data=fresh, is_extended_id=False, check=False))  # 12-bit id
        send_raw(datagram=msgpack.packb([1, 2, 3]))
        send_raw(datagram=msgpack.packb({"arbitration_id": "0x120", "data": "x"}))
        send_raw(datagram=rng.randbytes(4500))                  # noise beyond python-can's 4096-byte buffer
        # CAN FD on a classic bus: python-can drops it before the emulator sees it (not counted)
        send_raw(can.Message(arbitration_id=crane_proto.COMMAND_ID, data=fresh, is_fd=True, is_extended_id=False))
        time.sleep(0.005)          # the flood stays within the socket buffer: the counts must be exact
    time.sleep(0.5)
    status = bp.fresh_status()
    assert proc.poll() is None and bp.alive("crane")
    assert (status["rx_valid"], status["rx_format"], status["rx_undecodable"]) == (1, 3 * n, 5 * n)
    assert status["state"] == "READY" and status["rx_crc"] == status["rx_stale"] == 0
    rx_verdicts = [WIRE_EVENT.unpack(s)[4] for s in bp.taken("rx")]
    assert rx_verdicts.count(WireVerdict.FORMAT) == 3 * n and rx_verdicts.count(WireVerdict.VALID) == 1

    # REMOTE_ACTIVE at zero speed (the start-up handshake: Enable, then Run, at zero reference); after
    # every genuine command a recorded full-speed frame is replayed twice: with the counter just used (a
    # repeat) and with one 3 steps back (an old frame).  Both stale.
    counter, genuine = 1, 0
    deadline = time.monotonic()
    while genuine < 150:
        run = genuine >= 5
        send(crane_proto.COMMAND_ID, crane_proto.encode_command(0, 0, 0, True, counter, run=run))
        send(crane_proto.COMMAND_ID, crane_proto.encode_command(0, 10000, 0, True, counter, run=True))
        send(crane_proto.COMMAND_ID, crane_proto.encode_command(0, 10000, 0, True, (counter - 3) % 16, run=True))
        counter, genuine = (counter + 1) % 16, genuine + 1
        deadline += 0.01
        time.sleep(max(0.0, deadline - time.monotonic()))
    time.sleep(0.3)
    status = bp.fresh_status()
    assert proc.poll() is None and bp.alive("crane")
    assert status["rx_stale"] == 2 * genuine and status["rx_valid"] == 1 + genuine
    truth = [crane_proto.CRANE_TRUTH.unpack(s) for s in bp.taken("truth")]
    assert any(t[TRUTH_STATE] == CraneState.REMOTE_ACTIVE for t in truth)
    assert all(t[TRUTH_TROLLEY_CMD] == 0.0 and t[TRUTH_TROLLEY_V] == 0.0 for t in truth)
    positions = {TROLLEY_POSITION.unpack(s)[1:] for s in bp.taken("position")}
    assert positions == {(start["trolley"], start["bridge"], start["hoist"])}
    assert any(e["message"] == "frame rejected: stale" for e in bp.json("events"))
    print(f"\ncrane: {3 * n} format violations, {5 * n} non-frames, {n} FD frames (dropped by python-can), "
          f"{2 * genuine} replayed stale frames among {genuine} genuine: state {status['state']}, "
          f"watchdog trips {status['watchdog_trips']}, trolley never moved")


# --- every emulator's fault key, the plant's control key: garbage JSON -----------------------------------

DEEP = b"[" * 200_000 + b"]" * 200_000
GARBAGE_FAULTS = [
    b"", b"\xff\xfe\x00", b"not json", b"{", b'{"loss_pct": 5', b"[1, 2]", b"42", b"null", b'"loss_pct"', DEEP,
    b'{"loss_pct": ' + DEEP + b"}", b'{"loss_pct": 1e999}', b'{"loss_pct": NaN}', b'{"loss_pct": -Infinity}',
    b'{"loss_pct": 1' + b"0" * 400 + b"}", b'{"loss_pct": 150}', b'{"delay_s": -1}', b'{"loss_pct": "5"}',
    b'{"loss_pct": [5]}', b'{"delay_s": {"a": 1}}', b'{"estop": 1}', b'{"freeze": "yes"}', b'{"bogus": 1}',
    b'{"loss_pct": 5, "bogus": 1}', b'{"loss_pct": "' + b"x" * 200_000 + b'"}',
]
GARBAGE_CONTROLS = GARBAGE_FAULTS[:11] + [b'{"align": 1}', b'{"align": "true"}', b'{"align": true, "x": 1}',
                                          b'{"realign": true}', b'{"align": null}']


@pytest.mark.slow
def test_garbage_json_on_every_fault_key_and_the_plant_control_key(tmp_path, closing):
    bench, base, udp, port = "fuzz-json", 17930, 37020, 43710
    backplane = BackplaneConfig(bench, base)
    emulators = EmulatorSet(backplane, ["plant", "iiwa", "crane"], {
        "iiwa": ["--command-port", str(udp), "--state-port", str(udp + 1), "--profile", "fast",
                 "--no-command-timeout-s", "60"],
        "crane": ["--channel", f"udp_multicast:{GROUP}:{port}"]}, log_dir=tmp_path)
    keys = backplane.keys
    bp = Backplane(bench, base, **{f"events_{n}": keys.events(n) for n in ("plant", "iiwa", "crane")},
                   **{f"status_{n}": keys.status(n) for n in ("plant", "iiwa", "crane")},
                   ee=keys.ee_position, position=keys.trolley_position)
    closing(bp)
    try:
        emulators.start(timeout_s=30.0)
        time.sleep(0.5)
        plant_before = bp.status_until("status_plant", lambda st: st["aligns"] >= 1)   # both inputs arrived
        bp.clear("ee")
        bp.clear("position")
        for name in ("plant", "iiwa", "crane"):
            for payload in GARBAGE_FAULTS:
                bp.put(keys.fault(name), payload)
        for payload in GARBAGE_CONTROLS:
            bp.put(keys.control("plant"), payload)
        all_rejected = lambda st: st["rejected_fault_updates"] >= len(GARBAGE_FAULTS)  # noqa: E731
        statuses = {name: bp.status_until(f"status_{name}", all_rejected) for name in ("plant", "iiwa", "crane")}
        plant = bp.status_until("status_plant", lambda st: st["rejected_controls"] >= len(GARBAGE_CONTROLS))
        assert all(emulators.alive().values()) and all(code is None for code in emulators.exit_codes().values())
        for name, status in statuses.items():
            assert status["rejected_fault_updates"] == len(GARBAGE_FAULTS) and status["faults"] == {}
            events = bp.json(f"events_{name}")      # the event log (best effort: Zenoh may drop under load)
            rejected = [e for e in events if e["message"].startswith("rejected fault update")]
            assert rejected and max(len(e["message"]) for e in rejected) < 500   # the 200 kB value is not echoed
            assert not any(e["message"] == "faults changed" for e in events)
        assert plant["rejected_controls"] == plant_before["rejected_controls"] + len(GARBAGE_CONTROLS)
        assert plant["aligns"] == plant_before["aligns"] and plant["divergences"] == 0
        # nothing moved: the flange and the trolley sat still the whole time
        ee = np.array([EE_POSITION.unpack(s)[1:] for s in bp.taken("ee")])
        assert len(ee) > 20 and np.abs(ee - HOME_P).max() < 1e-9
        trolley = {TROLLEY_POSITION.unpack(s)[1:] for s in bp.taken("position")}
        assert len(trolley) == 1
        # and the keys still work: a valid update is applied and confirmed
        for name in ("plant", "iiwa", "crane"):
            bp.put(keys.fault(name), json.dumps({"force_bias_N": 0.5}).encode())
        for name in ("plant", "iiwa", "crane"):
            status = bp.status_until(f"status_{name}", lambda st: st["faults"] == {"force_bias_N": 0.5})
            assert status["rejected_fault_updates"] == len(GARBAGE_FAULTS)
    finally:
        emulators.stop()


# --- client side: spoofed state, bad frames ----------------------------------------------------------------

HOME_Q = kin.inverse((HOME_P, kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)))


def state_bytes(q, fx_N: float) -> bytes:
    return iiwa_proto.encode_state(IiwaState(tuple(q), (0.0,) * 7, (0.0,) * 7, (fx_N, 0.0, 0.0, 0.0, 0.0, 0.0)))


def test_iiwa_client_takes_state_only_from_the_robot_address_at_rate(closing):
    """Two spoofers (127.0.0.2, .3) interleave well-formed states with the robot's at ~1 kHz; the robot
    also sends malformed ones.  Exactly the robot's valid states arrive, in order; the rest is counted."""
    udp = 37100
    robot = udp_socket(("127.0.0.1", udp))
    spoofers = [udp_socket(("127.0.0.2", udp + 2)), udp_socket(("127.0.0.3", udp + 3))]
    client = IiwaClient(robot=("127.0.0.1", udp), bind=("127.0.0.1", udp + 1))
    for thing in (robot, *spoofers, client):
        closing(thing)
    to_client = ("127.0.0.1", udp + 1)
    impostor_q = np.zeros(7)
    for spoofer in spoofers:                              # the spoofers talk first
        for _ in range(25):
            spoofer.sendto(state_bytes(impostor_q, -500.0), to_client)
    time.sleep(0.05)
    assert client.poll() == [] and client.start_pose is None and client.latest is None

    received, n = [], 300
    for i in range(n):
        for spoofer in spoofers:
            spoofer.sendto(state_bytes(impostor_q, -500.0), to_client)
        robot.sendto(state_bytes(HOME_Q, -float(i)), to_client)         # fx marks the order
        if i % 3 == 0:
            robot.sendto(state_bytes(HOME_Q, 0.0)[:215], to_client)     # malformed, right address
        if i % 10 == 9:
            received += client.poll()
            time.sleep(0.001)
    time.sleep(0.05)
    received += client.poll()
    assert [r.state.wrench[0] for r in received] == [-float(i) for i in range(n)]
    assert all(r.source == ("127.0.0.1", udp) for r in received)
    assert client.counters() == {"received": n, "rejected_wrong_source": 50 + 2 * n,
                                 "rejected_malformed": n // 3, "sent": 0}
    assert client.measured_position_m() == pytest.approx(HOME_POSE.position_m, abs=1e-9)
    assert client.start_pose.as_tuple()[:3] == pytest.approx(HOME_POSE.as_tuple()[:3], abs=1e-6)
    assert client.measured_force_N() == pytest.approx(n - 1.0)


def test_crane_client_bad_frames_never_update_the_latest_status_or_position(closing):
    """Seeded mutations (bit flips: bad CRC) and replays (repeated and older counters: stale) of status
    and position frames, interleaved with valid ones: only the valid ones are ever latest."""
    channel = "fuzz-crane-client"
    client = CraneClient(f"virtual:{channel}")
    peer = can.Bus(interface="virtual", channel=channel)
    closing(client)
    closing(peer)
    rng = random.Random(31)

    def status(counter: int, state: CraneState) -> bytes:
        return crane_proto.encode_status(crane_proto.CraneStatus(state, FaultBits.NONE, LimitBits.NONE, 0, 0,
                                                                 True, counter))

    def bt(counter: int, trolley_mm: float) -> bytes:
        return crane_proto.encode_feedback(crane_proto.CranePosition(0.0, trolley_mm, 1500.0, counter))[0][1]

    def h(counter: int) -> bytes:
        return crane_proto.encode_feedback(crane_proto.CranePosition(0.0, 0.0, 1500.0, counter))[1][1]

    def send(can_id: int, data: bytes) -> None:
        peer.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def flipped(data: bytes) -> bytes:
        out = bytearray(data)
        for bit in rng.sample(range(64), rng.randint(1, 2)):       # CRC-8 catches every 1- and 2-bit error
            out[bit // 8] ^= 1 << (bit % 8)
        return bytes(out)

    expected = {"crc": 0, "stale": 0}
    history: list[tuple[int, bytes]] = []          # every valid frame sent: the replay material
    for cycle in range(200):
        c = cycle % 16
        good = [(crane_proto.STATUS_ID, status(c, CraneState.READY if cycle % 2 else CraneState.REMOTE_ACTIVE)),
                (crane_proto.POSITION_BT_ID, bt(c, 100.0 + cycle)), (crane_proto.POSITION_H_ID, h(c))]
        for can_id, data in good:
            send(can_id, data)
        history += good
        bad = [(can_id, flipped(data)) for can_id, data in good]                       # corrupted copies
        bad += [good[rng.randrange(3)]]                                                  # a repeat: stale
        old = [f for f in history[-45:-3] if not crane_proto.counter_advanced(c, f[1][6] >> 4)]   # older
        if old:
            bad.append(rng.choice(old))
        for can_id, data in bad:
            send(can_id, data)
            try:
                crane_proto.decode_status(data) if can_id == crane_proto.STATUS_ID else \
                    crane_proto.decode_feedback(can_id, data)
                expected["stale"] += 1
            except crane_proto.CraneFrameError:
                expected["crc"] += 1
        frames = client.poll()
        assert [f.error for f in frames[:3]] == [None, None, None]
        assert all(f.error in ("crc", "stale") for f in frames[3:])
        assert client.latest_status == crane_proto.decode_status(good[0][1])
        assert client.latest_status_ns == frames[0].stamp_ns
        assert client.latest_position.trolley_mm == pytest.approx(100.0 + cycle)
        assert client.latest_position.counter == c
    counters = client.counters
    assert (counters["rx_crc"], counters["rx_stale"]) == (expected["crc"], expected["stale"])
    assert counters["rx_status"] == 200 and counters["rx_position"] == 400
    assert expected["crc"] >= 600 and expected["stale"] >= 200


# --- the emulators' configuration files (one loader: rcbench.tomlfile) ------------------------------------

_HUGE = "9" * 400


@pytest.mark.parametrize("emulator, text, expected", [
    ("iiwa", f"servo_tau_s = {_HUGE}\n", "int too large"),
    ("iiwa", "a = " + "[" * 2000 + "]" * 2000 + "\n", "not valid TOML: nested too deeply"),
    ("iiwa", "servo_tau = 0.01\n", "servo_tau: unknown key"),
    ("plant", f"[emulator]\ntick_s = {_HUGE}\n", "[emulator] int too large"),
    ("plant", "a = " + "[" * 2000 + "]" * 2000 + "\n", "not valid TOML: nested too deeply"),
    ("plant", "[emulator]\ntick = 0.001\n", "emulator.tick: unknown key"),
    ("crane", f"[plc]\nboot_s = {_HUGE}\n", "int too large"),
    ("crane", "a = " + "[" * 2000 + "]" * 2000 + "\n", "not valid TOML: nested too deeply"),
    ("crane", "[plc]\nwatchdog_s = 0.03\n", "plc.watchdog_s: unknown key"),
    ("crane", "[axes]\ntrolley = 3\n", "axes.trolley: expected a table"),
    ("crane", b"\xff\xfe not text", "not UTF-8"),
])
def test_an_emulator_config_file_that_cannot_be_used_is_one_error_line_and_exit_2(tmp_path, emulator, text, expected):
    path = tmp_path / f"{emulator}.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    proc = subprocess.run([sys.executable, "-m", f"rcbench.emulators.{emulator}", "--config", str(path),
                           "--bench", "fuzz-config", "--base-port", "17940"],
                          capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert expected in lines[0] and str(path) in lines[0], lines[0]
