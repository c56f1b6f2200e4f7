"""iiwa emulator: configuration and servo units, then end-to-end as a subprocess over real sockets.

The subprocess tests talk to the emulator with plain ``socket`` + ``struct`` (not the codec), UDP ports
31200-31299, Zenoh base ports 17000-17090, benches ``iiwa-test-*``.  Figures (state period, lag,
force noise) are printed (run with ``-s``), not asserted tightly.
"""

import json
import math
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from rcbench.controllers import kinematics as kin
from rcbench.emulators import iiwa as emu
from rcbench.emulators.iiwa import CartesianServo, IiwaConfig
from rcbench.emulators.launcher import stop_processes
from rcbench.protocols.backplane import (ARM_SETPOINT, SAMPLE_SCHEDULE, WIRE_EVENT, WORLD_MEASUREMENT, BackplaneConfig,
                                         SampleScheduler, open_session)
from rcbench.protocols.iiwa import HOME_POSE
from samples import world_command

DOWN = kin.euler_zyx_to_matrix(math.pi, 0.0, math.pi)
HOME_P = np.array(HOME_POSE.position_m)


# --- units (no processes) ---------------------------------------------------------------------------

def test_packaged_toml_is_the_dataclass_defaults():
    assert IiwaConfig.from_toml() == IiwaConfig()
    assert IiwaConfig().resolved_state_period_s == 0.036
    assert IiwaConfig(profile="fast").resolved_state_period_s == 0.004
    # dead time + lag: the mean delay of a linear move over the minimum execution time (half of it)
    direct, smart = IiwaConfig(), IiwaConfig(servo="smartservo")
    assert direct.resolved_servo_dead_time_s + direct.resolved_servo_tau_s == pytest.approx(0.020)
    assert smart.resolved_servo_dead_time_s + smart.resolved_servo_tau_s == pytest.approx(0.0025)
    assert direct.resolved_servo_dead_time_s == 0.005
    assert IiwaConfig().no_command_timeout_s == 10.0


@pytest.mark.parametrize("data,key", [({"bogus": 1}, "bogus"), ({"profile": "turbo"}, "profile"),
                                      ({"command_port": 0}, "command_port"), ({"bind": "localhost"}, "bind"),
                                      ({"hazard_step_mm": -1.0}, "hazard_step_mm"),
                                      ({"robot_model": "iiwa_r2d2"}, "robot model"),
                                      ({"flange": "media_flange_gold"}, "flange"),
                                      ({"flange_offset_mm": -3.0}, "flange_offset_mm"),
                                      ({"joint_torque_bias_Nm": [1.0, 2.0]}, "joint_torque_bias_Nm"),
                                      ({"faults": {"loss_pct": 150}}, "loss_pct")])
def test_config_errors_name_the_key(data, key):
    with pytest.raises(ValueError, match=key):
        IiwaConfig.from_dict(data, "test.toml")


def test_flags_override_the_toml():
    parser = __import__("argparse").ArgumentParser()
    emu.add_arguments(parser)
    args = parser.parse_args(["--profile", "fast", "--servo", "smartservo", "--command-port", "31299",
                              "--joint-torque-noise-nm", "0.7", "--loss-pct", "5", "--freeze"])
    config = emu.config_from_args(args)
    assert (config.profile, config.servo, config.command_port, config.joint_torque_noise_Nm) == \
        ("fast", "smartservo", 31299, 0.7)
    assert config.faults.loss_pct == 5.0 and config.faults.freeze
    assert config.state_port == 30008     # untouched: the TOML's value


@pytest.mark.parametrize("model, flange_mm", [("iiwa14_r820", 0.0), ("iiwa14_r820", 35.0), ("iiwa7_r800", 61.0)])
def test_the_application_holds_the_cartesian_home_in_its_own_flange_frame(model, flange_mm):
    """Joints at start: the inverse kinematics of the Cartesian home with the robot's own model and media
    flange, so a harness that assumes another flange computes another pose from the same joints."""
    config = IiwaConfig(robot_model=model, flange_offset_mm=flange_mm)
    robot = emu.IiwaEmulator(BackplaneConfig("iiwa-test-units"), config)
    p, r = kin.make_kinematics(model, flange_offset_mm=flange_mm).forward(robot.q)
    assert p == pytest.approx(HOME_P, abs=1e-9) and r == pytest.approx(DOWN, abs=1e-9)
    assumed, _ = kin.DEFAULT_KINEMATICS.forward(robot.q)         # iiwa 14, no media flange
    if (model, flange_mm) != ("iiwa14_r820", 0.0):
        assert np.linalg.norm(assumed - HOME_P) > 0.01
    flags = __import__("argparse").ArgumentParser()
    emu.add_arguments(flags)
    from_flags = emu.config_from_args(flags.parse_args(["--robot-model", model, "--flange-offset-mm", str(flange_mm)]))
    assert from_flags.kinematics == config.kinematics


class _Collect:
    """Stands in for a publisher: keeps what is put."""

    def __init__(self):
        self.items = []

    def put(self, payload):
        self.items.append(payload)

    add = lambda self, t_ns, payload: self.items.append(payload)   # noqa: E731  (the batch's interface)


def _offline_robot(**config):
    robot = emu.IiwaEmulator(BackplaneConfig("iiwa-test-units"), IiwaConfig(seed=1, **config))
    robot._rx_pub, robot._setpoint_pub = _Collect(), _Collect()
    return robot


class _NoSample:
    def try_recv(self):
        return None


@pytest.mark.parametrize("age_ms, waits", [(2, False), (50, True), (2000, False)])
def test_a_state_due_with_a_stale_measurement_waits_once_for_a_fresh_one(age_ms, waits):
    """Paused past its read, the robot asks the world for a measurement now (its own stream, so a fast
    profile's grid stays announced) and sends the state 3 ms later -- once; a fresh one (2 ms, the world's
    lead) or a world silent for 2 s (stopped: waiting would only slow the states) sends it at once."""
    robot = _offline_robot(profile="fast")
    puts = _Collect()
    robot._reads, robot._meas_sub = SampleScheduler(puts), _NoSample()
    robot._reads.periodic(emu.READ_STREAM_STATES, 10**12, 4_000_000)
    now = 10**12 + 40_000_000
    robot.next_state_ns, robot.meas_t_ns = now - 1_000_000, now - age_ms * 1_000_000
    assert robot._defer_for_fresh_measurement(now) is waits
    if waits:
        assert robot.next_state_ns == now + emu.FRESH_READ_NS and robot._deferred_due_ns == now - 1_000_000
        assert SAMPLE_SCHEDULE.unpack(puts.items[-1])[1:] == (emu.READ_STREAM_FRESH, now + emu.FRESH_READ_NS, 0)
        assert robot._defer_for_fresh_measurement(now + emu.FRESH_READ_NS) is False      # once
        assert robot.stale_reads == 1
    assert robot._reads._grids == {emu.READ_STREAM_STATES: (10**12, 4_000_000)}


def test_every_48_byte_destination_is_executed_and_a_far_one_is_a_hazard():
    robot = _offline_robot()
    source = ("127.0.0.1", 1)
    for dx_mm in (0.0, 1.0, 2.0, 102.0, 103.0):
        robot._handle_command(10, command(HOME_POSE.x_mm + dx_mm), source)
        robot._forward_setpoint()
    verdicts = [WIRE_EVENT.unpack(p)[4] for p in robot._rx_pub.items]
    assert verdicts == [emu.CommandVerdict.VALID] * 3 + [emu.CommandVerdict.HAZARD_STEP, emu.CommandVerdict.VALID]
    assert robot.hazards == 1 and robot.largest_step_mm == pytest.approx(100.0)
    assert ARM_SETPOINT.unpack(robot._setpoint_pub.items[-1])[1] * 1000.0 == pytest.approx(HOME_POSE.x_mm + 103.0)
    assert not robot.stopped and len(robot._setpoint_pub.items) == 5        # all five went to the servo
    # a turn of the flange beyond 0.05 rad is a hazard too
    robot._handle_command(10, command(HOME_POSE.x_mm + 103.0, abc=(math.pi + 0.2, 0.0, math.pi)), source)
    assert WIRE_EVENT.unpack(robot._rx_pub.items[-1])[4] == emu.CommandVerdict.HAZARD_STEP and robot.hazards == 2


@pytest.mark.parametrize("datagram, reason", [
    (struct.pack("<6d", HOME_POSE.x_mm, math.inf, *HOME_POSE.as_tuple()[2:]), "non_finite"),
    (struct.pack("<6d", 1500.0, *HOME_POSE.as_tuple()[1:]), "unreachable")])
def test_a_non_finite_or_unreachable_destination_ends_the_application_offline(datagram, reason):
    robot = _offline_robot()
    robot._handle_command(10, command(HOME_POSE.x_mm + 2.0), ("127.0.0.1", 1))
    robot._handle_command(20, datagram, ("127.0.0.1", 1))      # before the set-point was forwarded
    assert robot.stopped and robot.end_reason.startswith(reason) and robot._exit_code == emu.EXIT_APPLICATION_ERROR
    hold = ARM_SETPOINT.unpack(robot._setpoint_pub.items[-1])
    assert hold[-1] == 1 and len(robot._setpoint_pub.items) == 1   # the arm holds where it is; nothing else
    robot._handle_command(30, command(HOME_POSE.x_mm), ("127.0.0.1", 1))
    assert WIRE_EVENT.unpack(robot._rx_pub.items[-1])[4] == emu.CommandVerdict.STOPPED


def _servo(tau=0.02, vmax=0.5, amax=5.0):
    return CartesianServo(HOME_P, DOWN, tau, vmax, amax, 1.0)


def test_servo_is_a_first_order_lag_for_small_steps():
    servo = _servo(amax=1e6)   # no acceleration limit: pure first-order lag
    servo.set_target(HOME_P + [0.002, 0, 0], DOWN)
    for _ in range(20):        # one tau at 1 ms
        servo.step(0.001)
    assert servo.position_m[0] - HOME_P[0] == pytest.approx(0.002 * (1 - math.exp(-1)), rel=1e-6)


def test_servo_limits_speed_and_acceleration_without_overshoot():
    servo = _servo(vmax=0.2, amax=2.0)
    servo.set_target(HOME_P + [0.02, 0, 0], DOWN)
    speeds, accels, last_v = [], [], 0.0
    for _ in range(500):
        servo.step(0.001)
        v = servo.velocity_mps[0]
        speeds.append(v)
        accels.append((v - last_v) / 0.001)
        last_v = v
        assert servo.position_m[0] <= HOME_P[0] + 0.02 + 1e-6   # no overshoot (to a micrometre)
    assert max(speeds) <= 0.2 + 1e-12
    assert max(abs(a) for a in accels) <= 2.0 + 1e-9
    assert servo.position_m[0] == pytest.approx(HOME_P[0] + 0.02, abs=1e-5)


def test_servo_tracks_a_ramp_with_its_time_constant():
    for tau in (0.02, 0.0025):
        servo = _servo(tau=tau)
        for k in range(1, 1000):
            servo.set_target(HOME_P + [0.15 * k * 0.001, 0, 0], DOWN)   # 0.15 m/s, updated every ms
            servo.step(0.001)
        lag_s = (0.15 * 0.999 - (servo.position_m[0] - HOME_P[0])) / 0.15
        assert lag_s == pytest.approx(tau, abs=0.0005)


def test_servo_rotates_towards_the_target_orientation():
    servo = _servo()
    target = DOWN @ kin.rot_z(0.05)
    servo.set_target(HOME_P, target)
    for _ in range(300):
        servo.step(0.001)
    assert kin.rotation_angle_between(servo.rotation, target) < 1e-4


def test_wrench_estimate_inverts_the_joint_torques_with_the_sign_rule():
    q = kin.DEFAULT_SEED
    jac = kin.jacobian(q)
    torques = emu.external_torques_Nm(jac, np.array([20.0, 0.0, 0.0]))   # robot pushes the payload along +x
    wrench = emu.estimate_wrench(jac, torques)
    assert wrench == pytest.approx([-20.0, 0, 0, 0, 0, 0], abs=1e-9)      # reads Fx < 0
    assert torques == pytest.approx(kin.jacobian(q)[0] * -20.0)


def test_one_pass_jacobian_and_gravity_are_the_separate_ones():
    for q in (np.zeros(7), np.array([0.3, -0.5, 0.2, 1.1, -0.4, 0.9, 0.1]), np.array([-1.0, 1.2, -0.7, -1.5, 2.0, -1.0, 2.5])):
        jac, gravity = emu.jacobian_and_gravity(q)
        assert jac == pytest.approx(kin.jacobian(q), abs=1e-12)
        assert gravity == pytest.approx(emu.gravity_torques_Nm(q), abs=1e-9)


def test_gravity_torques_of_the_horizontal_arm():
    q = np.array([0, math.pi / 2, 0, 0, 0, 0, 0])
    tau = emu.gravity_torques_Nm(q)
    # links 2..7 lie along +x from the shoulder; holding them takes torque about +y = -sum(m g x)
    seg = [(0.0, 0.0), (0.0, 0.42), (0.42, 0.42), (0.42, 0.82), (0.82, 0.82), (0.82, 0.946)]
    expected = -sum(m * 9.81 * (a + b) / 2 for m, (a, b) in zip(emu.LINK_MASSES_KG[1:], seg))
    assert tau[1] == pytest.approx(expected)
    assert tau[0] == pytest.approx(0.0) and tau[2] == pytest.approx(0.0)
    assert emu.gravity_torques_Nm(np.zeros(7)) == pytest.approx(np.zeros(7), abs=1e-12)


# --- end to end -------------------------------------------------------------------------------------

def wait_world_alive(bench: str, base_port: int, timeout_s: float = 15.0) -> None:
    """Until the world process's liveliness token is declared (its set-point subscriber is up)."""
    config = BackplaneConfig(bench, base_port)
    session = open_session(config, None)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(reply.ok is not None for reply in session.liveliness().get(config.keys.alive("plant"), timeout=0.5)):
                return
            time.sleep(0.05)
        raise AssertionError("the world process did not come up")
    finally:
        session.close()


class Running:
    def __init__(self, tag, udp_base, zenoh_base, *extra):
        self.bench = f"iiwa-test-{tag}"
        self.robot = ("127.0.0.1", udp_base)
        self.pc = ("127.0.0.1", udp_base + 1)
        self.zenoh_base = zenoh_base
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(self.pc)
        self.sock.settimeout(3.0)
        self.world = subprocess.Popen([sys.executable, "-m", *world_command(self.bench, zenoh_base)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rcbench.emulators.iiwa", "--bench", self.bench, "--base-port", str(zenoh_base),
             "--command-port", str(udp_base), "--state-port", str(udp_base + 1), *extra],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        wait_world_alive(self.bench, zenoh_base)
        self.flush()

    def flush(self):
        """Forget the states that queued up while this test was not reading."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(4096)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(3.0)

    def recv_state(self):
        data, source = self.sock.recvfrom(4096)
        return time.monotonic_ns(), data, source

    def latest_state(self):
        """Drain what queued up in the socket and return the newest state datagram."""
        data = self.recv_state()[1]
        self.sock.setblocking(False)
        try:
            while True:
                data = self.sock.recvfrom(4096)[0]
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(3.0)
        return data

    def send(self, payload):
        self.sock.sendto(payload, self.robot)

    def close(self):
        stop_processes((self.proc, self.world))
        self.sock.close()


@pytest.fixture
def start_emulator(closing):
    return lambda *args: closing(Running(*args))


def joints_fk(data):
    values = struct.unpack("<27d", data)
    return kin.forward(values[0:7])


def command(x_mm, y_mm=HOME_POSE.y_mm, z_mm=HOME_POSE.z_mm, abc=HOME_POSE.abc_rad):
    return struct.pack("<6d", x_mm, y_mm, z_mm, *abc)


def period_stats(stamps_ns):
    d = np.diff(np.array(stamps_ns)) / 1e6
    return d.mean(), np.percentile(np.abs(d - d.mean()), 99), d.max()


@pytest.mark.slow
def test_home_state_step_response_and_stock_period(start_emulator):
    r = start_emulator("stock", 31200, 17000)
    t, data, source = r.recv_state()
    assert len(data) == 216 and source == r.robot       # state leaves from the robot's address
    p, rot = joints_fk(data)
    assert p == pytest.approx(HOME_P, abs=1e-6)
    assert rot == pytest.approx(DOWN, abs=1e-9)
    stamps = [t]
    while len(stamps) < 30:
        stamps.append(r.recv_state()[0])
    mean, p99, worst = period_stats(stamps)
    print(f"\nstock state period: mean {mean:.2f} ms, p99 |jitter| {p99:.2f} ms, max {worst:.2f} ms")
    assert 35.0 < mean < 40.0

    # +5 mm step in x, commanded at 100 Hz; record the flange x from the joints in each state
    target = HOME_POSE.x_mm + 5.0
    t0 = time.monotonic_ns()
    trace = []
    next_send = t0
    r.sock.settimeout(0.005)
    while time.monotonic_ns() - t0 < 0.6e9:
        if time.monotonic_ns() >= next_send:
            r.send(command(target))
            next_send += 10_000_000
        try:
            t, data, _ = r.recv_state()
        except socket.timeout:
            continue
        trace.append(((t - t0) / 1e9, joints_fk(data)[0][0] * 1000.0 - HOME_POSE.x_mm))
    xs = np.array([x for _, x in trace])
    assert trace[0][0] < 0.045 and xs[0] < 4.5          # the first state after the command: not there yet
    assert xs[-1] == pytest.approx(5.0, abs=0.05)       # settles on the command
    # monotonic, no overshoot (to a micrometre, as the servo's own test)
    assert np.all(np.diff(xs) > -1e-3) and xs.max() < 5.0 + 1e-3
    # apparent first-order time constant from each sample on the way (includes wire and tick delays)
    taus = [-t / math.log(1 - x / 5.0) for t, x in trace if 0.05 < x < 4.95]
    print(f"5 mm step (DirectServo, stock state): apparent tau {np.median(taus) * 1000:.1f} ms "
          f"(samples at {[round(t * 1000) for t, _ in trace[:4]]} ms: {[round(x, 2) for x in xs[:4]]} mm)")


@pytest.mark.slow
def test_fast_profile_period_and_force_sign(start_emulator):
    r = start_emulator("fast", 31210, 17010, "--profile", "fast", "--servo", "smartservo")
    stamps = [r.recv_state()[0] for _ in range(200)]
    mean, p99, worst = period_stats(stamps)
    print(f"\nfast state period: mean {mean:.2f} ms, p99 |jitter| {p99:.2f} ms, max {worst:.2f} ms")
    assert 3.5 < mean < 6.0

    # step lag at the fast state rate (SmartServo)
    target = HOME_POSE.x_mm + 3.0
    t0 = time.monotonic_ns()
    r.send(command(target))
    t63 = None
    while time.monotonic_ns() - t0 < 0.3e9:
        t, data, _ = r.recv_state()
        x = joints_fk(data)[0][0] * 1000 - HOME_POSE.x_mm
        if t63 is None and x >= 3.0 * (1 - math.exp(-1)):
            t63 = (t - t0) / 1e9
    assert t63 is not None
    print(f"3 mm step (SmartServo, fast state): 63 % reached after {t63 * 1000:.1f} ms")

    # a measurement says the robot pushes the payload along +x with 25 N (the world stopped meanwhile)
    session = open_session(BackplaneConfig(r.bench, 17010), None)
    r.world.send_signal(signal.SIGSTOP)             # only this test's measurements from here on
    try:
        pub = session.declare_publisher(session_keys(r.bench).world_measurement)
        x = HOME_P + [0.003, 0, 0]
        measurement = WORLD_MEASUREMENT.pack(0, *x, 0.0, 0.0, 0.0, *DOWN.ravel(), *x, 25.0, 0.0, 0.0, *[0.0] * 12, 0)
        fx = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and len(fx) < 300:
            pub.put(measurement)
            r.send(command(target))     # keep the watchdog fed
            t, data, _ = r.recv_state()
            values = struct.unpack("<27d", data)
            if values[21] < -10.0:      # the force has arrived
                fx.append(values[21])
                ext = np.array(values[14:21])
    finally:
        r.world.send_signal(signal.SIGCONT)
        session.close()
    fx = np.array(fx)
    assert len(fx) >= 100
    assert fx.mean() == pytest.approx(-25.0, abs=1.0)        # ON the robot: Fx < 0
    assert fx.std() > 0.0                                    # noisy estimate
    q = np.array(values[0:7])
    assert ext == pytest.approx(kin.jacobian(q)[0] * -25.0, abs=3.0)   # Jᵀ·w plus 0.3 Nm noise
    print(f"wrench estimate at 25 N, 0.3 Nm joint noise: Fx mean {fx.mean():.2f} N, std {fx.std():.2f} N")


def session_keys(bench):
    return BackplaneConfig(bench).keys


@pytest.mark.slow
def test_datagrams_of_another_length_are_ignored_counted_and_cause_no_motion(start_emulator):
    r = start_emulator("flood", 31220, 17020, "--profile", "fast")
    session = open_session(BackplaneConfig(r.bench, 17020), None)
    import zenoh
    try:
        keys = session_keys(r.bench)
        status_sub = session.declare_subscriber(keys.status("iiwa"), zenoh.handlers.RingChannel(1))
        rx_sub = session.declare_subscriber(keys.wire_rx("iiwa"), zenoh.handlers.FifoChannel(4096))
        r.recv_state()
        time.sleep(0.5)       # let the Zenoh subscribers connect
        for n in range(301):
            if n != 48:
                r.send(bytes(n))
            if n % 100 == 99:
                time.sleep(0.01)   # a flood, but within the socket buffer (the count must be exact)
        time.sleep(0.3)
        p, _ = joints_fk(r.latest_state())
        assert p == pytest.approx(HOME_P, abs=1e-6)   # no motion
        time.sleep(0.3)
        status = json.loads(bytes(status_sub.try_recv().payload.to_bytes()))
        assert r.proc.poll() is None
        assert status["rx_verdicts"]["wrong_length"] == 300 and status["rx_verdicts"]["valid"] == 0
        assert status["connected"] is False
        events = []
        while (s := rx_sub.try_recv()) is not None:
            events += WIRE_EVENT.unpack_many(bytes(s.payload.to_bytes()))
        assert sorted(e[2] for e in events if e[4] == 1) == [n for n in range(301) if n != 48]
        assert len(events) == 300
        # and a command is still taken after the flood
        r.send(command(HOME_POSE.x_mm, z_mm=HOME_POSE.z_mm, abc=(math.pi, 0.0, math.pi)))
        time.sleep(0.3)
        status = json.loads(bytes(status_sub.try_recv().payload.to_bytes()))
        assert status["rx_verdicts"]["valid"] == 1 and status["connected"] is True
    finally:
        session.close()


@pytest.mark.slow
def test_a_far_destination_is_executed_at_the_servos_limits_and_recorded_as_a_hazard(start_emulator):
    """The Sunrise application copies any 48-byte datagram into the servo's destination: a 100 mm jump
    is executed (at the 0.5 m/s Cartesian limit: ~0.2 s), not refused; the hazard is in the events."""
    r = start_emulator("jump", 31225, 17025, "--profile", "fast")
    r.recv_state()
    r.send(command(HOME_POSE.x_mm))                   # connected, where it stands
    time.sleep(0.05)
    t0 = time.monotonic()
    r.send(command(HOME_POSE.x_mm + 100.0))
    trace = []
    while time.monotonic() - t0 < 0.6:
        t, data, _ = r.recv_state()
        trace.append((time.monotonic() - t0, joints_fk(data)[0][0] * 1000.0 - HOME_POSE.x_mm))
    xs = np.array([x for _, x in trace])
    assert xs[-1] == pytest.approx(100.0, abs=0.05)  # executed
    t_half = next(t for t, x in trace if x >= 50.0)
    assert 0.08 < t_half < 0.3                       # at the servo's speed limit, not one step
    r.proc.terminate()
    r.proc.wait(5)
    stderr = r.proc.stderr.read().decode()
    hazard = next(json.loads(line[line.index("{"):]) for line in stderr.splitlines() if "HAZARD" in line)
    assert hazard["kind"] == "hazard" and hazard["step_mm"] == pytest.approx(100.0, abs=0.01)
    assert hazard["hazard_step_mm"] == 5.0


@pytest.mark.slow
@pytest.mark.parametrize("what, datagram", [
    ("non_finite", struct.pack("<6d", HOME_POSE.x_mm, math.nan, *HOME_POSE.as_tuple()[2:])),
    ("unreachable", command(1200.0))])
def test_a_non_finite_or_unreachable_destination_ends_the_application(start_emulator, what, datagram):
    """As the exception handler of the robot's loop: the motion stops, state stops, exit code 4."""
    r = start_emulator(f"end-{what}", 31230 if what == "unreachable" else 31235,
                       17030 if what == "unreachable" else 17035, "--profile", "fast")
    r.recv_state()
    r.send(command(HOME_POSE.x_mm + 1.0))
    time.sleep(0.2)
    r.send(datagram)
    assert r.proc.wait(5) == emu.EXIT_APPLICATION_ERROR
    stderr = r.proc.stderr.read().decode()
    ended = next(json.loads(line[line.index("{"):]) for line in stderr.splitlines() if "application ended" in line)
    assert ended["reason"] == what and ended["exit_code"] == emu.EXIT_APPLICATION_ERROR
    r.sock.settimeout(0.2)
    with pytest.raises(socket.timeout):              # no state after the end (the last queued ones drained)
        while True:
            r.sock.recvfrom(4096)


@pytest.mark.slow
def test_no_command_watchdog_shortened(start_emulator):
    r = start_emulator("wd", 31240, 17040, "--no-command-timeout-s", "1.0")
    r.recv_state()
    t0 = time.monotonic()
    for _ in range(5):                # connect, then fall silent
        r.send(command(HOME_POSE.x_mm))
        time.sleep(0.1)
    rc = r.proc.wait(10)
    elapsed = time.monotonic() - t0
    assert rc == 3
    assert 1.0 < elapsed < 4.0
    stderr = r.proc.stderr.read().decode()
    assert "no_command_timeout" in stderr and "first valid command" in stderr


@pytest.mark.slow
def test_no_command_timeout_is_reset_by_any_datagram_as_the_sockets_receive_timeout_is(start_emulator):
    """The Sunrise application's timeout is a socket receive timeout: a datagram of any length, valid or
    not, resets it.  1.5 s of 5-byte garbage every 0.1 s keeps a 1 s timeout from expiring; silence then
    ends the application about 1 s later."""
    r = start_emulator("wdany", 31245, 17045, "--no-command-timeout-s", "1.0")
    r.recv_state()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        r.send(b"hello")
        time.sleep(0.1)
    assert r.proc.poll() is None, "ended although a datagram came every 0.1 s"
    t_silent = time.monotonic()
    rc = r.proc.wait(10)
    assert rc == 3 and 0.8 < time.monotonic() - t_silent < 3.0
    stderr = r.proc.stderr.read().decode()
    assert "no datagram for 1 s" in stderr and '"verdict": "wrong_length"' in stderr


@pytest.mark.slow
def test_no_command_watchdog_counts_from_start(start_emulator):
    """Never a datagram: the timeout runs from the start (1 s here; the 10 s default is the TOML's,
    `test_packaged_toml_is_the_dataclass_defaults`)."""
    r = start_emulator("wd10", 31250, 17050, "--no-command-timeout-s", "1.0")
    r.recv_state()
    t0 = time.monotonic()
    rc = r.proc.wait(20)
    elapsed = time.monotonic() - t0
    assert rc == 3
    assert 0.5 < elapsed < 2.5
    assert '"connected": false' in r.proc.stderr.read().decode()


@pytest.mark.slow
def test_state_loss_fault(start_emulator):
    r = start_emulator("loss", 31260, 17060, "--profile", "fast", "--loss-pct", "50")
    r.recv_state()
    t0 = time.monotonic()
    n = 0
    r.sock.settimeout(0.1)
    while time.monotonic() - t0 < 1.0:
        try:
            r.recv_state()
            n += 1
        except socket.timeout:
            pass
    print(f"\n50 % loss: {n} states in 1 s (~{1000 / 4.1:.0f} without loss)")
    assert 60 < n < 190


@pytest.mark.slow
def test_help_and_bad_flag():
    out = subprocess.run([sys.executable, "-m", "rcbench.emulators.iiwa", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--profile" in out.stdout and "--loss-pct" in out.stdout
    out = subprocess.run([sys.executable, "-m", "rcbench.emulators.iiwa", "--loss-pct", "120"],
                         capture_output=True, text=True, timeout=20)
    assert out.returncode == 2 and "loss_pct" in out.stderr
