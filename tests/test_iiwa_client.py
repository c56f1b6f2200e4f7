"""IiwaClient against a fake robot made of plain sockets (no emulator process): UDP 31100-31199."""

import math
import socket
import struct

import numpy as np
import pytest

from rcbench.controllers import kinematics as kin
from rcbench.harness.iiwa_client import IiwaClient, IiwaClientError
from rcbench.protocols.iiwa import HOME_POSE, CartesianPose

HOME_Q = kin.inverse((np.array(HOME_POSE.position_m), kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)))


def state_bytes(q, fx_N=0.0):
    return struct.pack("<27d", *q, *([0.0] * 14), fx_N, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.fixture
def robot_and_client():
    base = 31100
    robot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    robot.bind(("127.0.0.1", base))
    robot.settimeout(1.0)
    client = IiwaClient(robot=("127.0.0.1", base), bind=("127.0.0.1", base + 1))
    yield robot, client, ("127.0.0.1", base + 1)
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
        impostor.bind(("127.0.0.2", 31199))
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
    with IiwaClient(robot=("127.0.0.1", 31150), bind=("127.0.0.1", 31151), start_pose=HOME_POSE) as client:
        assert client.commanded_pose() == HOME_POSE
