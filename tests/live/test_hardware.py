"""The hardware path (issue 9.1, 9.3, 9.5): the bench file's keys, what hardware needs, and the dry-run
against a fake robot (a plain UDP socket on free ports) and a fake PLC (python-can's virtual bus, a thread
sending status and position frames).  The dry-run must send nothing on either wire."""

from __future__ import annotations

import itertools
import tempfile
import socket
import struct
import threading
from pathlib import Path

import can
import numpy as np
import pytest
from rich.console import Console

from rcbench.controllers import kinematics as kin
from rcbench.harness.live import hardware
from rcbench.harness.verdict.suite import SuiteError, load_bench
from rcbench.protocols import crane as proto
from rcbench.protocols.crane import CraneState, CraneStatus, FaultBits, LimitBits
from rcbench.protocols.iiwa import HOME_POSE

HOME = (np.array(HOME_POSE.position_m), kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad))
_channels = itertools.count()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

COMPLETE = '''
[robot]
ip = "127.0.0.1"
port = 30002
model = "iiwa7_r800"
flange = "media_flange_io"
tool = { name = "pusher", tcp_mm = [0, 0, 95.5] }
[pc]
ip = "127.0.0.1"
port = 30008
[crane]
channel = "pcan:PCAN_USBBUS1"
bitrate = 250000
rated_speed_mps = { bridge = 0.4, trolley = 0.6, hoist = 0.1 }
robot_x_axis = "bridge"
robot_x_sign = -1
[crane.bus_options]
state = "ACTIVE"
'''


def bench_file(tmp_path, text: str):
    p = tmp_path / "bench.toml"
    p.write_text(text)
    return p


def without(text: str, *keys: str) -> str:
    return "\n".join(line for line in text.splitlines() if not any(line.startswith(k) for k in keys))


# --- the bench file -------------------------------------------------------------------------------

def test_complete_bench_file_gives_every_parameter(tmp_path):
    b = load_bench(bench_file(tmp_path, COMPLETE))
    setup = hardware.resolve(False, b)
    assert setup.missing == ()
    assert setup.kinematics.model.name == "iiwa7_r800" and setup.kinematics.flange_offset_m == 0.035
    assert setup.kinematics.tool.tcp_m == pytest.approx((0.0, 0.0, 0.0955))
    assert setup.rated_speeds == proto.RatedSpeeds(0.4, 0.6, 0.1)
    assert (setup.robot_x.axis, setup.robot_x.sign) == ("bridge", -1)
    assert setup.crane_bitrate == 250000 and setup.crane_bus_options == {"state": "ACTIVE"}
    assert "LBR iiwa 7 R800, media_flange_io (+35.0 mm)" in setup.describe()[0]
    assert "-bridge = robot +x" in setup.describe()[1]


def test_example_bench_file_leaves_out_only_what_only_the_user_can_know():
    """A copy that was not filled in is refused, naming the three crane keys -- never run with guesses;
    with them added (uncommented) it is complete."""
    from importlib import resources

    path = resources.files("rcbench.harness").joinpath("benches", "example_real.toml")
    missing = hardware.resolve(False, load_bench(path)).missing
    assert len(missing) == 3 and all(k in " ".join(missing) for k in
                                     ("crane.rated_speed_mps", "crane.robot_x_axis", "crane.robot_x_sign"))
    filled = path.read_text().replace("# rated_speed_mps", "rated_speed_mps").replace(
        "# robot_x_axis", "robot_x_axis").replace("# robot_x_sign", "robot_x_sign")
    tmp = Path(tempfile.mkdtemp()) / "filled.toml"
    tmp.write_text(filled)
    assert hardware.resolve(False, load_bench(tmp)).missing == ()


def test_hardware_refuses_to_assume_every_absent_key(tmp_path):
    text = without(COMPLETE, "model", "flange", "rated_speed_mps", "robot_x_axis", "robot_x_sign")
    b = load_bench(bench_file(tmp_path, text))
    missing = hardware.resolve(False, b).missing
    assert [m.split(":")[0] for m in missing] == ["robot.model", "robot.flange", "crane.rated_speed_mps",
                                                  "crane.robot_x_axis", "crane.robot_x_sign"]
    # flags give the robot model and the flange; the crane's parameters only the bench file
    missing = hardware.resolve(False, b, "iiwa14_r820", None, 35.0).missing
    assert [m.split(":")[0] for m in missing] == ["crane.rated_speed_mps", "crane.robot_x_axis", "crane.robot_x_sign"]
    # flags only, no bench file: everything the crane needs is missing too
    assert len(hardware.resolve(False, None).missing) == 5
    # the emulated bench is known: nothing missing, the emulator's stock arm and mapping
    emulated = hardware.resolve(True, None)
    assert emulated.missing == () and emulated.kinematics == kin.DEFAULT_KINEMATICS
    assert str(emulated.robot_x) == "+trolley = robot +x" and emulated.rated_speeds == proto.DEFAULT_RATED_SPEEDS


def test_flags_override_the_bench_file(tmp_path):
    b = load_bench(bench_file(tmp_path, COMPLETE))
    setup = hardware.resolve(False, b, "iiwa14_r820", None, 61.0)
    assert setup.kinematics.model.name == "iiwa14_r820"
    assert setup.kinematics.flange_name == "media_flange_touch_pneumatic"
    assert setup.kinematics.tool.name == "pusher"                 # the tool stays the bench file's


@pytest.mark.parametrize("edit, message", [
    (('model = "iiwa7_r800"', 'model = "iiwa7"'), "robot: robot model 'iiwa7' unknown"),
    (('flange = "media_flange_io"', 'flange = "io"'), "robot: flange 'io' unknown"),
    (('flange = "media_flange_io"', 'flange = "none"\nflange_offset_mm = 35.0'), "either a flange"),
    (('flange = "media_flange_io"', 'flange_offset_mm = -3.0'), "robot.flange_offset_mm: expected a number >= 0"),
    (('tcp_mm = [0, 0, 95.5]', 'tcp_mm = [0, 0]'), "tool.tcp_mm: expected 3 finite numbers"),
    (('robot_x_axis = "bridge"', 'robot_x_axis = "x"'), "crane.robot_x_axis: expected one of bridge, trolley"),
    (('robot_x_sign = -1', 'robot_x_sign = 2'), "crane.robot_x_sign: expected \\+1 or -1"),
    (('bitrate = 250000', 'bitrate = 5'), "crane: CAN bitrate: expected an integer 10000..1000000"),
    (('state = "ACTIVE"', 'fd = true'), "crane: CAN bus option 'fd' cannot be set"),
    (('channel = "pcan:PCAN_USBBUS1"', 'channel = "nosuch:0"'), "crane.channel: unknown CAN channel spec"),
    (('hoist = 0.1 }', 'hoist = 0.0 }'), "crane.rated_speed_mps.hoist: expected a number > 0"),
    (('port = 30002', 'port = 30002\nspeed = 1'), "robot.speed: unknown key"),
])
def test_bad_bench_values_name_the_key(tmp_path, edit, message):
    with pytest.raises(SuiteError, match=message):
        load_bench(bench_file(tmp_path, COMPLETE.replace(*edit)))


# --- the dry-run ------------------------------------------------------------------------------------

class _FakeDevice:
    """A device in a background thread (``_run`` until ``stop`` is set) for the length of a ``with``."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=2.0)
        self._close()


class FakePlc(_FakeDevice):
    """Status and position frames every 20 ms on a virtual bus; records what it receives."""

    def __init__(self, channel: str, state=CraneState.READY, faults=FaultBits.NONE, bad_crc: bool = False,
                 remote: bool = True, drive_ready: bool = True, version: int = proto.INTERFACE_VERSION) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.state, self.faults, self.bad_crc = state, faults, bad_crc
        self.flags = {"remote": remote, "drive_ready": drive_ready, "interface_version": version}
        self.received: list[can.Message] = []
        super().__init__()

    def _run(self) -> None:
        counter = 0
        while not self.stop.is_set():
            status = proto.encode_status(CraneStatus(self.state, self.faults, LimitBits.NONE, 0, 0, False, counter,
                                                     **self.flags))
            if self.bad_crc:
                status = status[:-1] + bytes([status[-1] ^ 0xFF])
            frames = [(proto.STATUS_ID, status), *proto.encode_feedback(proto.CranePosition(0.0, 575.87, 1500.0, counter))]
            for can_id, data in frames:
                self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            counter = proto.next_counter(counter)
            msg = self.bus.recv(timeout=0.02)
            while msg is not None:
                self.received.append(msg)
                msg = self.bus.recv(timeout=0)

    def _close(self) -> None:
        self.bus.shutdown()


class FakeRobot(_FakeDevice):
    """Streams a state (the given joints) every 10 ms to 127.0.0.1:pc_port; records the datagrams it gets."""

    def __init__(self, pc_port: int, q) -> None:
        self.pc_port = pc_port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = self.sock.getsockname()
        self.sock.settimeout(0.01)
        self.payload = struct.pack("<27d", *q, *([0.0] * 20))
        self.received: list[bytes] = []
        super().__init__()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.sock.sendto(self.payload, ("127.0.0.1", self.pc_port))
            try:
                self.received.append(self.sock.recvfrom(2048)[0])
            except (socket.timeout, ConnectionRefusedError):
                pass

    def _close(self) -> None:
        self.sock.close()


def run_dry(tmp_path, *, robot_flange=None, bench_text=None, plc=None, channel=None, stream=True, **flags):
    """The dry-run against a fake robot holding the home with ``robot_flange`` and a fake PLC."""
    pc_port = free_udp_port()
    vchannel = f"rcbench-dry-{next(_channels)}"
    text = (bench_text or COMPLETE).replace("pcan:PCAN_USBBUS1", channel or f"virtual:{vchannel}")
    text = text.replace("bitrate = 250000", "").replace('state = "ACTIVE"', "")
    text = text.replace('flange = "media_flange_io"', 'flange = "none"').replace('model = "iiwa7_r800"',
                                                                              'model = "iiwa14_r820"')
    setup = hardware.resolve(False, load_bench(bench_file(tmp_path, text)), **flags)
    q = kin.make_kinematics(flange=robot_flange).inverse(HOME)
    console = Console(record=True, width=400)
    plc = plc or {}
    with FakePlc(vchannel, **plc) as fake_plc, FakeRobot(pc_port, q if stream else np.full(7, np.nan)) as robot:
        passed = hardware.dry_run(console, robot.address, ("127.0.0.1", pc_port),
                                  channel or f"virtual:{vchannel}", setup, listen_s=0.4)
    commands = [m for m in fake_plc.received if m.arbitration_id == proto.COMMAND_ID]
    assert robot.received == [] and commands == []                # nothing was sent on either wire
    return passed, console.export_text()


def test_dry_run_all_checks_pass_and_nothing_is_sent(tmp_path):
    passed, text = run_dry(tmp_path)
    assert passed, text
    for name in ("bench file complete", "robot state stream", "kinematics: held pose", "PLC status",
                 "PLC alive counter", "PLC CRC", "PLC position feedback", "PLC interface version", "PLC in Remote",
                 "PLC DriveReady", "PLC ready"):
        assert f"PASS {name}" in text
    assert "FAIL" not in text and "all 11 checks passed" in text
    assert "PASS PLC interface version: version 2 (rcbench crane PLC velocity interface 2.0)" in text


def test_dry_run_refuses_a_staged_flange_mismatch(tmp_path):
    passed, text = run_dry(tmp_path, robot_flange="media_flange_electric")
    assert not passed
    assert ("FAIL kinematics: held pose: differs by 35.0 mm along the tool axis: is a media flange fitted? "
            "set [robot] flange = \"media_flange_electric\"") in text
    assert "PASS PLC ready" in text                           # the other checks still ran


def test_dry_run_reports_every_failure_not_only_the_first(tmp_path):
    text = without(COMPLETE, "rated_speed_mps", "robot_x_sign")
    passed, out = run_dry(tmp_path, bench_text=text, robot_flange="media_flange_touch_pneumatic",
                          plc={"state": CraneState.FAULT, "faults": FaultBits.WATCHDOG, "bad_crc": True},
                          stream=False)
    assert not passed
    for line in ("FAIL bench file complete: missing crane.rated_speed_mps",
                 "FAIL bench file complete: missing crane.robot_x_sign",
                 "FAIL robot state stream: 0 state datagrams", "FAIL kinematics: held pose: no robot state",
                 "FAIL PLC CRC", "FAIL PLC status"):
        assert line in out, out


def test_dry_run_plc_in_fault_is_refused_with_how_to_clear_it(tmp_path):
    passed, text = run_dry(tmp_path, plc={"state": CraneState.FAULT, "faults": FaultBits.WATCHDOG})
    assert not passed
    assert ("FAIL PLC ready: state FAULT, faults WATCHDOG (latched: clear the cause, then a FaultReset pulse with "
            "Enable high and zero speed)") in text


def test_dry_run_refuses_a_plc_in_local_mode(tmp_path):
    passed, text = run_dry(tmp_path, plc={"remote": False})
    assert not passed
    assert "FAIL PLC in Remote: the PLC is in Local mode (Remote = 0): switch it to Remote at the panel" in text
    assert "PASS PLC ready" in text and "1 of 11 checks failed" in text


def test_dry_run_refuses_a_version_1_plc_and_drives_not_ready(tmp_path):
    passed, text = run_dry(tmp_path, plc={"version": 0, "remote": False, "drive_ready": False})
    assert not passed
    assert "FAIL PLC interface version: the PLC speaks interface version 0 (a version-1 PLC" in text
    # its other bits mean something else: not read as Local or drives off (that would send the operator
    # to the wrong switch)
    assert "FAIL PLC DriveReady: not reported by this interface version" in text
    assert "FAIL PLC in Remote: not reported by this interface version" in text and "Local mode" not in text


def test_dry_run_with_an_absent_can_driver_still_checks_the_robot(tmp_path):
    passed, text = run_dry(tmp_path, channel="pcan:PCAN_USBBUS1")
    assert not passed
    assert "FAIL CAN interface: CAN interface pcan:PCAN_USBBUS1 cannot be opened: it needs PEAK's PCAN-Basic" in text
    assert "PASS kinematics: held pose" in text
