"""ControlRuntime.connect with the held-pose check (issue 9.1): a real IiwaClient against a fake robot made
of a plain socket, a fake crane object (no CAN), a recorder stub.  Ephemeral UDP ports.

Refused: nothing at all reaches the robot.  Accepted: the first datagram is the held pose, and it went
through the limiter and the supervisor (one recorded control cycle with supervisor 0)."""

import socket
import struct
import time
from types import SimpleNamespace

import numpy as np
import pytest

from rcbench.controllers import kinematics as kin
from rcbench.harness.live.iiwa_client import HeldPoseMismatch, IiwaClient
from rcbench.harness.live.runtime import ControlRuntime
from rcbench.harness.verdict.suite import load_suite
from rcbench.protocols.crane import INTERFACE_VERSION, CraneState
from rcbench.protocols.iiwa import HOME_POSE

HOME = (np.array(HOME_POSE.position_m), kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad))


class FakeCrane:
    """Always a fresh, fault-free status in Remote; its state follows the last command's Enable and Run
    as the PLC's start-up handshake wants them (READY, ENABLED, REMOTE_ACTIVE); commands are counted."""

    def __init__(self) -> None:
        self.latest_robot_x_m = None
        self.latest_position_ns = None
        self.sent = []

    @property
    def latest_status(self):
        enable, run = self.sent[-1][1:] if self.sent else (False, False)
        state = CraneState.REMOTE_ACTIVE if enable and run else CraneState.ENABLED if enable else CraneState.READY
        return SimpleNamespace(state=state, faults=0, remote=True, interlock_zero_ref=False,
                               interface_version=INTERFACE_VERSION)

    @property
    def latest_status_ns(self) -> int:
        return time.monotonic_ns()

    def poll(self):
        return []

    def send_robot_x(self, v_mps, enable=True, run=False, fault_reset=False):
        self.sent.append((v_mps, enable, run))
        return SimpleNamespace(t_ns=time.monotonic_ns(), can_id=0x100, data=b"\0" * 8)


class RecorderStub:
    def __init__(self) -> None:
        self.calls = []

    def __getattr__(self, name):
        return lambda *args, **kwargs: self.calls.append((name, args, kwargs))

    def named(self, name):
        return [c for c in self.calls if c[0] == name]


def state_bytes(q):
    return struct.pack("<27d", *q, *([0.0] * 20))


@pytest.fixture
def bench():
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(0.05)
    yield robot, robot.getsockname()[1]
    robot.close()


def connect(robot, base, robot_config, bench_config):
    q = kin.make_kinematics(**robot_config).inverse(HOME)
    iiwa = IiwaClient(("127.0.0.1", base), ("127.0.0.1", 0), kinematics=kin.make_kinematics(**bench_config))
    rec = RecorderStub()
    runtime = ControlRuntime(load_suite(), iiwa, FakeCrane(), rec)
    robot.sendto(state_bytes(q), iiwa.sock.getsockname())
    try:
        runtime.connect(timeout_s=2.0)
    finally:
        iiwa.close()
    return runtime, rec


def received(robot) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(robot.recvfrom(2048)[0])
        except socket.timeout:
            return out


def test_mismatch_refuses_before_any_datagram(bench):
    robot, base = bench
    with pytest.raises(HeldPoseMismatch, match="35.0 mm along the tool axis: is a media flange fitted"):
        connect(robot, base, {"flange": "media_flange_electric"}, {})
    assert received(robot) == []


def test_first_datagram_is_the_held_pose_through_the_supervisor(bench):
    robot, base = bench
    runtime, rec = connect(robot, base, {"flange": "media_flange_touch_pneumatic"},
                           {"flange": "media_flange_touch_pneumatic"})
    datagrams = received(robot)
    assert len(datagrams) == 1
    values = struct.unpack("<6d", datagrams[0])
    assert values[:3] == pytest.approx((HOME_POSE.x_mm, HOME_POSE.y_mm, HOME_POSE.z_mm), abs=1e-6)
    cycles = rec.named("cycle")
    assert len(cycles) == 1 and cycles[0][2]["supervisor"] == 0          # one control cycle, supervisor: running
    assert runtime.x_cmd_m == pytest.approx(HOME_POSE.x_mm / 1000.0, abs=1e-9)
