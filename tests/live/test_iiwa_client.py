"""IiwaClient against a fake robot made of plain sockets (no emulator process): ephemeral UDP ports, so
that parallel runs of the suite (several worktrees) never collide."""

import math
import socket
import struct

import numpy as np
import pytest

from rcbench.controllers import kinematics as kin
from rcbench.harness.live.iiwa_client import IiwaClient, IiwaClientError
from rcbench.protocols.iiwa import HOME_POSE, CartesianPose

HOME_Q = kin.inverse((np.array(HOME_POSE.position_m), kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)))


def state_bytes(q, fx_N=0.0):
    return struct.pack("<27d", *q, *([0.0] * 14), fx_N, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture
def robot_and_client():
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", 0))
    robot.settimeout(1.0)
    client = IiwaClient(robot=robot.getsockname(), bind=("127.0.0.1", 0))
    yield robot, client, client.sock.getsockname()
    client.close()
    robot.close()


def wait_poll(client, n, tries=200):
    import time
    out = []
    for _ in range(tries):
        out += client.poll()
        if len(out) >= n:
            break
        time.sleep(0.002)
    return out


def test_poll_never_blocks_and_start_pose_is_fk_of_first_state(robot_and_client):
    robot, client, client_addr = robot_and_client
    assert client.poll() == []
    with pytest.raises(IiwaClientError):
        client.send_increment(0.001)
    with pytest.raises(IiwaClientError):
        client.measured_position_m()
    robot.sendto(state_bytes(HOME_Q, fx_N=-12.0), client_addr)
    robot.sendto(state_bytes(HOME_Q, fx_N=-13.0), client_addr)
    got = wait_poll(client, 2)
    assert len(got) == 2 and got[0].t_ns <= got[1].t_ns
    assert got[0].payload == state_bytes(HOME_Q, fx_N=-12.0)
    assert client.latest is got[1]
    assert client.start_pose.as_tuple()[:3] == pytest.approx(HOME_POSE.as_tuple()[:3], abs=1e-6)
    assert kin.euler_zyx_to_matrix(*client.start_pose.abc_rad) == pytest.approx(
        kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad), abs=1e-9)
    assert client.measured_position_m() == pytest.approx(HOME_POSE.position_m, abs=1e-9)
    # Fx = -13 N on the robot: the robot pushes the payload towards +x with 13 N
    assert client.measured_force_N() == pytest.approx(13.0)


def test_increments_are_integrated_onto_the_start_pose(robot_and_client):
    robot, client, client_addr = robot_and_client
    robot.sendto(state_bytes(HOME_Q), client_addr)
    wait_poll(client, 1)
    start = client.start_pose
    for _ in range(10):
        sent = client.send_increment(0.001, dz_m=-0.0005)
    data, source = robot.recvfrom(2048)
    for _ in range(9):
        data, source = robot.recvfrom(2048)
    assert source == client_addr           # commands leave from the bound state port
    assert data == sent.payload and len(data) == 48
    values = struct.unpack("<6d", data)
    assert values[0] == pytest.approx(start.x_mm + 10.0)
    assert values[2] == pytest.approx(start.z_mm - 5.0)
    assert values[3:] == start.abc_rad
    assert client.commanded_pose().x_mm == pytest.approx(start.x_mm + 10.0)
    client.hold()
    assert struct.unpack("<6d", robot.recvfrom(2048)[0]) == pytest.approx(values)
    client.reset_increments()
    client.hold()
    assert struct.unpack("<6d", robot.recvfrom(2048)[0]) == pytest.approx(start.as_tuple())


def test_non_finite_commands_are_refused_and_nothing_is_sent(robot_and_client):
    robot, client, client_addr = robot_and_client
    client.start_pose = HOME_POSE
    with pytest.raises(ValueError, match="x_mm"):
        client.send_pose(CartesianPose(math.nan, 0, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="non-finite"):
        client.send_increment(math.inf)
    assert client.commanded_pose() == HOME_POSE     # the offset was not corrupted
    assert client.sent == 0
    robot.settimeout(0.1)
    with pytest.raises(socket.timeout):
        robot.recvfrom(2048)


def test_malformed_states_are_rejected_and_counted(robot_and_client):
    robot, client, client_addr = robot_and_client
    for n in (0, 1, 48, 215, 217, 300):
        robot.sendto(bytes(n), client_addr)
    robot.sendto(struct.pack("<27d", *([math.nan] * 27)), client_addr)
    robot.sendto(state_bytes(HOME_Q), client_addr)
    got = wait_poll(client, 1)
    assert len(got) == 1
    assert client.rejected_malformed == 7
    assert client.counters()["received"] == 1


def test_state_from_another_source_is_rejected(robot_and_client):
    robot, client, client_addr = robot_and_client
    impostor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        impostor.bind(("127.0.0.2", 0))
        impostor.sendto(state_bytes(np.zeros(7), fx_N=-500.0), client_addr)
    finally:
        impostor.close()
    robot.sendto(state_bytes(HOME_Q), client_addr)
    got = wait_poll(client, 1)
    assert len(got) == 1 and got[0].source[0] == "127.0.0.1"
    assert client.rejected_wrong_source == 1
    assert client.measured_position_m() == pytest.approx(HOME_POSE.position_m, abs=1e-9)


def test_explicit_start_pose_and_bad_arguments():
    with pytest.raises(ValueError):
        IiwaClient(robot=("not-an-ip", 31150), bind=("127.0.0.1", 31151))
    with pytest.raises(ValueError, match="not finite"):
        IiwaClient(robot=("127.0.0.1", 31150), bind=("127.0.0.1", 31151),
                   start_pose=CartesianPose(0, 0, math.inf, 0, 0, 0))
    with IiwaClient(robot=("127.0.0.1", 31150), bind=("127.0.0.1", 0), start_pose=HOME_POSE) as client:
        assert client.commanded_pose() == HOME_POSE


# --- the connect-time check: the held pose, before the first datagram -------------------------------

from rcbench.harness.live.iiwa_client import HeldPoseMismatch, diagnose_held_pose  # noqa: E402

HOME_P = np.array(HOME_POSE.position_m)
HOME_R = kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)


def joints_holding_home(**config):
    """The joints of a robot of this configuration holding the application's home in its flange frame."""
    return kin.make_kinematics(**config).inverse((HOME_P, HOME_R))


def assert_nothing_sent(robot):
    robot.settimeout(0.05)
    with pytest.raises(socket.timeout):
        robot.recvfrom(2048)


def test_check_passes_on_the_stock_configuration_and_sends_nothing(robot_and_client):
    robot, client, client_addr = robot_and_client
    with pytest.raises(IiwaClientError, match="no state"):
        client.check_held_pose()
    robot.sendto(state_bytes(HOME_Q), client_addr)
    wait_poll(client, 1)
    check = client.check_held_pose()
    assert check.ok and check.distance_mm < 1e-6 and check.angle_deg < 1e-6
    assert client.start_pose.as_tuple() == pytest.approx(HOME_POSE.as_tuple(), abs=1e-6)
    assert client.sent == 0
    assert_nothing_sent(robot)


def test_staged_media_flange_is_refused_naming_the_flange(robot_and_client):
    """The robot has a 35 mm media flange and holds the home in *its* flange frame; the bench is
    configured without one: refused, nothing sent, the message says what to set."""
    robot, client, client_addr = robot_and_client
    robot.sendto(state_bytes(joints_holding_home(flange="media_flange_electric")), client_addr)
    wait_poll(client, 1)
    with pytest.raises(HeldPoseMismatch) as info:
        client.check_held_pose()
    message = str(info.value)
    assert "differs by 35.0 mm along the tool axis: is a media flange fitted?" in message
    assert 'flange = "media_flange_electric"' in message and "--flange-offset-mm 35.0" in message
    assert isinstance(info.value, ValueError)         # the CLI prints it as one line, exit 2
    assert client.sent == 0
    assert_nothing_sent(robot)


def test_configured_media_flange_makes_the_first_datagram_the_held_pose():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot:
        robot.bind(("127.0.0.1", 0))
        robot.settimeout(1.0)
        arm = kin.make_kinematics(flange="media_flange_electric")
        with IiwaClient(robot=robot.getsockname(), bind=("127.0.0.1", 0), kinematics=arm) as client:
            robot.sendto(state_bytes(joints_holding_home(flange="media_flange_electric")), client.sock.getsockname())
            wait_poll(client, 1)
            assert client.measured_position_m() == pytest.approx(HOME_P, abs=1e-9)
            client.check_held_pose()
            client.hold()
            values = struct.unpack("<6d", robot.recvfrom(2048)[0])
            assert values[:3] == pytest.approx((HOME_POSE.x_mm, HOME_POSE.y_mm, HOME_POSE.z_mm), abs=1e-6)
            assert kin.euler_zyx_to_matrix(*values[3:]) == pytest.approx(HOME_R, abs=1e-9)


@pytest.mark.parametrize("robot_config, bench_config, expected", [
    ({"flange": "media_flange_touch_pneumatic"}, {}, ["61.0 mm along the tool axis", '"media_flange_touch_pneumatic"']),
    ({}, {"flange": "media_flange_io"}, ["35.0 mm along the tool axis", 'flange = "none"']),
    ({"model": "iiwa7_r800", "flange_offset_mm": 26.0}, {},
     ['model = "iiwa7_r800" (--robot-model iiwa7_r800)', "flange_offset_mm = 26.0"]),
    ({"model": "iiwa7_r800"}, {}, ['is it an LBR iiwa 7 R800? set [robot] model = "iiwa7_r800"']),
    ({}, {"model": "iiwa7_r800"}, ['model = "iiwa14_r820"']),
])
def test_mismatch_messages_name_the_misconfiguration(robot_config, bench_config, expected):
    check = diagnose_held_pose(kin.make_kinematics(**bench_config), joints_holding_home(**robot_config), HOME_POSE)
    assert not check.ok
    for text in expected:
        assert text in check.message


@pytest.mark.parametrize("dx_mm, ok", [(0.9, True), (1.1, False)])
def test_position_tolerance_is_1_mm(dx_mm, ok):
    check = diagnose_held_pose(kin.DEFAULT_KINEMATICS, HOME_Q, HOME_POSE.translated_m(dx_mm / 1000.0))
    assert check.ok is ok and check.distance_mm == pytest.approx(dx_mm, abs=1e-6)
    if not ok:
        assert "is the robot at the application's home pose" in check.message


@pytest.mark.parametrize("dq_deg, ok", [(0.4, True), (0.6, False)])
def test_orientation_tolerance_is_half_a_degree(dq_deg, ok):
    q = HOME_Q.copy()
    q[6] += math.radians(dq_deg)        # joint 7 turns the flange about its own axis: no translation
    check = diagnose_held_pose(kin.DEFAULT_KINEMATICS, q, HOME_POSE)
    assert check.ok is ok and check.angle_deg == pytest.approx(dq_deg, abs=1e-6) and check.distance_mm < 1e-6
    if not ok:
        assert "orientation differs by 0.6 deg" in check.message
