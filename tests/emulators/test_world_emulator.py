"""The world emulator (arm, payload and drives in one loop): in-process on a synthetic clock, then as a
real subprocess driven over a real Zenoh backplane by a test session that plays the iiwa and the PLC."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from rcbench.controllers.plant import estimate_stiffness
from rcbench.emulators.world import PAUSE_DETECT_NS, WorldEmulator
from rcbench.protocols.backplane import (
    ARM_SETPOINT, CONTACT_FORCE, DRIVE_SETPOINT, PLANT_TRUTH, SAMPLE_SCHEDULE, TROLLEY_POSITION, WORLD_MEASUREMENT,
    BackplaneConfig, SampleScheduler, open_session, split_world_measurement,
)
from rcbench.protocols.iiwa import HOME_POSE
from rcbench.emulators.launcher import stop_processes

HOME_X = HOME_POSE.position_m[0]

PYTHON = sys.executable


def _wait_alive(session, key: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(key, timeout=0.5):
            if reply.ok is not None:
                return True
        time.sleep(0.1)
    return False


# --- in-process: the loop on a synthetic clock (no session) -------------------------------------------

def offline_world() -> WorldEmulator:
    world = WorldEmulator(BackplaneConfig(bench="world-offline", base_port=17990))
    world.t_ns = 10**12
    return world


def test_a_setpoint_acts_after_the_dead_time_on_the_step_grid():
    world = offline_world()
    t0 = world.t_ns
    world._arm_pending.push(t0 + world.arm.dead_time_ns, (HOME_X + 0.01, *HOME_POSE.position_m[1:], *HOME_POSE.abc_rad, 0))
    world.advance_to(t0 + world.arm.dead_time_ns - 1)
    assert world.arm.servo.target_position_m[0] == pytest.approx(HOME_X)       # not yet
    world.advance_to(t0 + world.arm.dead_time_ns + 1_000_000)
    assert world.arm.servo.target_position_m[0] == pytest.approx(HOME_X + 0.01)
    assert world._arm_pending.late == 0


def test_after_a_pause_the_world_integrates_the_elapsed_time_in_its_steps_inputs_held():
    world = offline_world()
    world._drive_pending.push(world.t_ns, (0.0, 0.1, 0.0))       # trolley asked 0.1 m/s
    start_x, steps0 = world.drives.trolley.x_m, world.steps
    world.advance_to(world.t_ns + 2_000_000_000)                 # "paused" 2 s: one call, 2000 steps
    assert world.steps - steps0 == 2000 and world.max_catchup_steps == 2000
    # ramp 0.2 s at 0.5 m/s^2, then 0.1 m/s less the 0.1 s lag: the same as 2000 wakes of one step
    reference = offline_world()
    reference._drive_pending.push(reference.t_ns, (0.0, 0.1, 0.0))
    for _ in range(2000):
        reference.advance_to(reference.t_ns + 1_000_000)
    assert world.drives.trolley.x_m == pytest.approx(reference.drives.trolley.x_m, abs=1e-12)
    assert world.drives.trolley.x_m - start_x == pytest.approx(0.1 * (2.0 - 0.1 - 0.1), abs=2e-3)
    assert world.pendulum.theta_rad == pytest.approx(reference.pendulum.theta_rad, abs=1e-12)


def test_a_late_setpoint_applies_at_the_next_step_and_is_counted():
    world = offline_world()
    t0 = world.t_ns
    world.advance_to(t0 + 50_000_000)
    world._arm_pending.push(t0 + world.arm.dead_time_ns, (HOME_X + 0.005, *HOME_POSE.position_m[1:], *HOME_POSE.abc_rad, 0))
    world.advance_to(world.t_ns + 1_000_000)
    assert world.arm.servo.target_position_m[0] == pytest.approx(HOME_X + 0.005)
    assert world._arm_pending.late == 1


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = self
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Inbox:
    """A subscriber's FIFO as the world reads it (``try_recv``), filled by the test."""

    def __init__(self) -> None:
        self.samples: list[_Sample] = []

    def put(self, data: bytes) -> None:
        self.samples.append(_Sample(data))

    def try_recv(self):
        return self.samples.pop(0) if self.samples else None


class _Sink:
    """A publisher / telemetry batch that keeps only what was put."""

    def __init__(self) -> None:
        self.puts: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.puts.append(data)

    def add(self, t_ns: int, data: bytes) -> None:
        pass


def wired_world() -> tuple[WorldEmulator, dict[str, _Inbox]]:
    """An offline world whose inputs are test-filled inboxes (tick() runs as in the process)."""
    world = offline_world()
    inboxes = {k: _Inbox() for k in ("arm", "drive", "iiwa_config", "crane_config", "control")}
    world._subs.update(inboxes)
    world._pubs["measurement"] = _Sink()
    world._batches_by_name.update({k: _Sink() for k in ("force", "truth", "ee", "trolley")})
    return world, inboxes


def _arm_setpoint(t_ns: int, x_m: float) -> bytes:
    return ARM_SETPOINT.pack(t_ns, x_m, *HOME_POSE.position_m[1:], *HOME_POSE.abc_rad, 0)


def test_after_its_own_pause_the_world_drains_the_setpoints_sent_meanwhile_before_integrating():
    """The set-points a device sent while the world was stopped come in through the Zenoh threads just
    after it resumes: integrated before they are read, the pause would hold the old target and then step
    (measured before this rule: 4 late arm set-points and a 33 N force peak after a 20 ms pause)."""
    world, inbox = wired_world()
    reference, ref_inbox = wired_world()
    t0 = world.t_ns
    sent = [(t0 + k * 4_000_000, HOME_X + 0.0004 * k) for k in range(1, 6)]     # 0.1 m/s, every 4 ms
    for t_ns, x_m in sent:                 # the reference world reads each one as it is sent
        ref_inbox["arm"].put(_arm_setpoint(t_ns, x_m))
        reference.tick(t_ns)
    # the paused world wakes 16 ms past the deadline it slept for, nothing read yet; the set-points
    # arrive 1 ms later
    world.wake_deadline_ns = t0 + 4_000_000
    world.tick(t0 + 20_000_000)
    assert world.t_ns == t0 and world.pauses_drained == 1, "nothing integrated before the inputs are drained"
    assert world.next_deadline_ns(t0 + 20_000_000) == t0 + 21_000_000
    for t_ns, x_m in sent:
        inbox["arm"].put(_arm_setpoint(t_ns, x_m))
    world.tick(t0 + 21_000_000)            # new set-points came: look once more
    assert world.t_ns == t0
    world.tick(t0 + 22_000_000)            # nothing new: integrate the whole pause, each set-point on time
    reference.tick(t0 + 22_000_000)
    assert world._arm_pending.late == 0 and world.arm_setpoints == 5
    assert world.t_ns == reference.t_ns
    assert world.arm.servo.position_m[0] == pytest.approx(reference.arm.servo.position_m[0], abs=1e-12)
    assert world.pendulum.force_N == pytest.approx(reference.pendulum.force_N, abs=1e-9)


def test_the_drain_after_a_pause_is_bounded_and_ordinary_wakes_do_not_drain():
    world, inbox = wired_world()
    t0 = world.t_ns
    world.tick(t0 + 4_000_000)                              # an ordinary wake: integrated at once
    assert world.t_ns == t0 + 4_000_000 and world.pauses_drained == 0
    now = t0 + 40_000_000                                   # a 36 ms pause, then a stream that never ends
    world.wake_deadline_ns = t0 + 4_000_000 + world._wake_ns
    for k in range(12):
        inbox["arm"].put(_arm_setpoint(now - 1_000_000, HOME_X))
        world.tick(now + k * 1_000_000)
        if world.t_ns != t0 + 4_000_000:
            break
    assert world.pauses_drained == 1 and k == 10, "at most 10 ms of draining, then the pause is integrated"
    assert world.t_ns == now + 10_000_000


def test_a_stop_that_ends_on_time_is_drained_too():
    """A SIGSTOP that ends just before the deadline the loop slept for makes no late wake: the SIGCONT
    handler tells the loop, which drains as after a late one."""
    world, inbox = wired_world()
    t0 = world.t_ns
    world.wake_deadline_ns = t0 + 20_000_000
    world._sigconts += 1                                    # what the SIGCONT handler does
    world.tick(t0 + 20_000_000)
    assert world.pauses_drained == 1 and world.t_ns == t0
    world.tick(t0 + 21_000_000)                             # nothing came: integrated, and the flag is spent
    assert world.t_ns == t0 + 21_000_000
    world.wake_deadline_ns = t0 + 41_000_000
    world.tick(t0 + 41_000_000)
    assert world.pauses_drained == 1 and world.t_ns == t0 + 41_000_000


def test_a_wake_on_its_deadline_after_a_long_sleep_does_not_drain():
    """20 ms asleep (the world's time 20 ms behind the wall clock) is no pause when the wake is on time, nor
    is a tick that itself ran past the deadline (the base loop then records the later of the two)."""
    world, inbox = wired_world()
    t0 = world.t_ns
    world.wake_deadline_ns = t0 + 20_000_000
    world.tick(t0 + 20_000_000 + PAUSE_DETECT_NS - 1)
    assert world.pauses_drained == 0 and world.t_ns == t0 + 27_000_000


def test_a_read_before_the_loops_next_wake_wakes_it_through_its_pipe():
    """A robot's fresh read 3 ms ahead must not wait for the world's next planned wake (up to 20 ms)."""
    world, _ = wired_world()
    world._wake_r, world._wake_w = os.pipe()
    os.set_blocking(world._wake_r, False)
    try:
        t0 = world.t_ns
        world.next_deadline_ns(t0)                        # planned: the idle wake, 20 ms ahead
        callback = world._schedule_callback("iiwa")
        callback(_Sample(_schedule(t0, 1, t0 + 30_000_000, 0)))      # after the planned wake: no signal
        with pytest.raises(BlockingIOError):
            os.read(world._wake_r, 16)
        callback(_Sample(_schedule(t0, 1, t0 + 3_000_000, 0)))       # before it: the loop is woken
        assert os.read(world._wake_r, 16) == b"!"
        world.tick(t0)
        lead_ns = world._lead_ns
        assert world.next_deadline_ns(t0) == t0 + 3_000_000 - lead_ns and len(world._schedule_inbox) == 0
    finally:
        os.close(world._wake_r)
        os.close(world._wake_w)


def _schedule(t_ns: int, stream: int, next_ns: int, period_ns: int) -> bytes:
    return SAMPLE_SCHEDULE.pack(t_ns, stream, next_ns, period_ns)


def test_a_periodic_reader_gets_one_measurement_the_lead_before_each_read_and_none_between():
    world, inbox = wired_world()
    lead_ns = int(world.config.emulator.measurement_lead_s * 1e9)
    t0 = world.t_ns
    first, period = t0 + 20_000_000, 20_000_000
    world._schedule_callback("crane")(_Sample(_schedule(t0, 0, first, period)))
    world.tick(t0)
    sent = world._pubs["measurement"].puts
    assert sent == [] and world.next_deadline_ns(t0) == first - lead_ns
    world.tick(t0 + 5_000_000)                   # a wake for something else: no measurement
    assert sent == []
    for k in range(3):
        due = world.next_deadline_ns(world.t_ns)
        assert due == first + k * period - lead_ns
        world.tick(due)
        assert len(sent) == k + 1
        stamp = WORLD_MEASUREMENT.unpack(sent[-1])[0]
        assert due - 1_000_000 < stamp <= due                     # the world's state at the wake
    assert world.measurements_sent == 3 and world.schedules_received == 1
    world._schedule_callback("crane")(_Sample(_schedule(world.t_ns, 0, 0, 0)))   # cancelled: the idle wake is left
    world.tick(world.t_ns + 1_000_000)
    assert world._reads == {} and world.next_deadline_ns(world.t_ns) == world.t_ns + world._wake_ns


def test_a_single_read_is_served_once_and_a_stale_schedule_is_counted_not_served():
    world, inbox = wired_world()
    lead_ns = int(world.config.emulator.measurement_lead_s * 1e9)
    t0 = world.t_ns
    world._schedule_callback("iiwa")(_Sample(_schedule(t0, 0, t0 + 12_000_000, 0)))
    world._schedule_callback("iiwa")(_Sample(_schedule(t0, 0, t0 + 3600 * 10**9, 0)))   # an hour ahead: not believed
    world._schedule_callback("iiwa")(_Sample(b"\x00" * 5))                               # not a schedule
    world.tick(t0)
    assert world.bad_samples == 2 and world.next_deadline_ns(t0) == t0 + 12_000_000 - lead_ns
    world.tick(t0 + 12_000_000 - lead_ns)
    assert len(world._pubs["measurement"].puts) == 1 and world._reads == {}
    world.tick(t0 + 40_000_000)
    assert len(world._pubs["measurement"].puts) == 1


def test_the_device_scheduler_puts_only_when_its_grid_starts_or_moves():
    sink = _Sink()
    reads = SampleScheduler(sink)
    reads.periodic(0, 1_000_000_000, 20_000_000)
    reads.periodic(0, 1_020_000_000, 20_000_000)          # the next read on the same grid: nothing sent
    reads.periodic(0, 1_100_000_000, 20_000_000)
    assert len(sink.puts) == 1
    reads.periodic(0, 1_105_000_000, 20_000_000)          # resynced after falling behind: told again
    reads.one_off(1, 2_000_000_000)
    now = time.monotonic_ns()
    origin = now - 1_005_000_000                          # a grid announced a second ago ...
    reads.periodic(2, origin, 20_000_000)
    reads.reannounce()                                    # ... told again from its next read (a world started late)
    reads.cancel(0)
    reads.cancel(0)                                       # (nothing left to cancel)
    got = [SAMPLE_SCHEDULE.unpack(p)[1:] for p in sink.puts]
    assert got[:4] == [(0, 1_000_000_000, 20_000_000), (0, 1_105_000_000, 20_000_000), (1, 2_000_000_000, 0),
                       (2, origin, 20_000_000)]
    after = time.monotonic_ns()
    for (stream, next_ns, period_ns), grid_ns in zip(got[4:6], (1_105_000_000, origin)):
        assert period_ns == 20_000_000 and now <= next_ns < after + period_ns and (next_ns - grid_ns) % period_ns == 0
    assert [g[0] for g in got[4:6]] == [0, 2]
    assert got[6:] == [(0, 0, 0)]


# --- the process ------------------------------------------------------------------------------------

def drain(sub, layout) -> list[tuple]:
    """Every sample on a subscriber, batches split."""
    out = []
    while (sample := sub.try_recv()) is not None:
        out += layout.unpack_many(sample.payload.to_bytes())
    return out


class PlantProcess:
    """A world emulator subprocess plus a test-side session that plays the iiwa and the PLC."""

    def __init__(self, tmp_path, base_port: int, *extra: str) -> None:
        import zenoh

        self.backplane = BackplaneConfig(bench=f"plant-test-{base_port}", base_port=base_port)
        self.keys = self.backplane.keys
        self.stderr_path = tmp_path / "plant.stderr"
        self._stderr = self.stderr_path.open("wb")
        self.proc = subprocess.Popen(
            [PYTHON, "-m", "rcbench.emulators.plant", "--bench", self.backplane.bench,
             "--base-port", str(base_port), *extra],
            stdout=subprocess.DEVNULL, stderr=self._stderr)
        self.session = open_session(self.backplane, None)
        self.force_sub = self.session.declare_subscriber(self.keys.contact_force, zenoh.handlers.FifoChannel(100_000))
        self.truth_sub = self.session.declare_subscriber(self.keys.plant_truth, zenoh.handlers.FifoChannel(100_000))
        self.trolley_sub = self.session.declare_subscriber(self.keys.trolley_position,
                                                           zenoh.handlers.FifoChannel(100_000))
        self.measurement_sub = self.session.declare_subscriber(self.keys.world_measurement,
                                                               zenoh.handlers.RingChannel(1))
        self.arm_pub = self.session.declare_publisher(self.keys.arm_setpoint)

        self.drive_pub = self.session.declare_publisher(self.keys.drive_setpoint)
        if not _wait_alive(self.session, self.keys.alive("plant"), 15.0):
            self.close()
            raise AssertionError(f"plant did not come up: {self.stderr_path.read_text()[-2000:]}")
        # read the world as the PLC does, every 20 ms: it sends a measurement just before each read
        self.session.put(self.keys.sample_schedule("crane"),
                         SAMPLE_SCHEDULE.pack(time.monotonic_ns(), 0, time.monotonic_ns() + 20_000_000, 20_000_000))

    def arm(self, x_m: float) -> None:
        y, z = HOME_POSE.position_m[1:]
        self.arm_pub.put(ARM_SETPOINT.pack(time.monotonic_ns(), x_m, y, z, *HOME_POSE.abc_rad, 0))

    def drive(self, trolley_mps: float) -> None:
        self.drive_pub.put(DRIVE_SETPOINT.pack(time.monotonic_ns(), 0.0, trolley_mps, 0.0))

    def hold(self, duration_s: float, ee_x, period_s: float = 0.004) -> None:
        """Arm set-points at 250 Hz for ``duration_s``; ``ee_x`` may be a function of elapsed time."""
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < duration_s:
            self.arm(ee_x(elapsed) if callable(ee_x) else ee_x)
            time.sleep(period_s)

    def measurement(self) -> tuple[tuple, tuple]:
        sample = self.measurement_sub.try_recv()
        assert sample is not None, "no world measurement"
        return split_world_measurement(WORLD_MEASUREMENT.unpack(sample.payload.to_bytes()))

    def close(self) -> None:
        stop_processes([self.proc])
        self.session.close()
        self._stderr.close()


@pytest.fixture
def plant_factory(tmp_path, closing):
    return lambda base_port, *extra: closing(PlantProcess(tmp_path, base_port, *extra))


def test_aligned_at_start_zero_force_and_telemetry_in_batches(plant_factory):
    plant = plant_factory(17200)
    time.sleep(0.5)
    forces = drain(plant.force_sub, CONTACT_FORCE)
    assert len(forces) > 20 and max(abs(f[1]) for f in forces) < 1e-9     # 100 Hz, in contact, no force
    stamps = [f[0] for f in forces]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    arm, drive = plant.measurement()
    assert arm[1] == pytest.approx(HOME_X) and drive[8] == pytest.approx(0.57587)   # ee x, trolley x


def test_push_two_cm_gives_ke_times_displacement(plant_factory):
    plant = plant_factory(17210)
    plant.hold(0.3, HOME_X)
    # push 2 cm along +x, smoothly over 1 s, hold, then look at the settled force
    ramp = lambda t: HOME_X + 0.02 * min(1.0, t) ** 2 * (3 - 2 * min(1.0, t))
    plant.hold(2.0, ramp)
    drain(plant.force_sub, CONTACT_FORCE)
    drain(plant.truth_sub, PLANT_TRUTH)
    plant.hold(0.3, HOME_X + 0.02)
    forces = drain(plant.force_sub, CONTACT_FORCE)
    truths = drain(plant.truth_sub, PLANT_TRUTH)
    mean_force = sum(f[1] for f in forces) / len(forces)
    K_e = estimate_stiffness(10.0, 0.5)
    assert mean_force == pytest.approx(K_e * 0.02, rel=0.03)      # ≈ 3.9 N
    assert all(f[2] == 0.0 and f[3] == 0.0 for f in forces)
    arm, _ = plant.measurement()
    assert arm[1] == pytest.approx(HOME_X + 0.02, abs=1e-5) and arm[19] == pytest.approx(K_e * 0.02, rel=0.03)
    # truth: payload pushed ≈ 2 cm along +x, sway ≈ asin(0.02/0.5), in contact
    t_ns, payload_x, payload_z, sway, _rate, trolley_x, ee_x, contact = truths[-1]
    assert payload_x == pytest.approx(0.57587 + 0.02, abs=5e-4)
    assert sway == pytest.approx(math.asin(0.02 / 0.5), rel=0.03)
    assert trolley_x == pytest.approx(0.57587) and ee_x == pytest.approx(HOME_X + 0.02)
    assert payload_z == pytest.approx(1.5 - 0.5 * math.cos(sway))
    assert contact == 1

    # the operator's re-alignment zeroes the force where the robot stands
    plant.session.put(plant.keys.control("plant"), json.dumps({"align": True}))
    plant.hold(0.3, HOME_X + 0.02)
    drain(plant.force_sub, CONTACT_FORCE)
    plant.hold(0.2, HOME_X + 0.02)
    forces = drain(plant.force_sub, CONTACT_FORCE)
    assert max(abs(f[1]) for f in forces) < 1e-6


def test_a_stopped_world_goes_on_in_wall_clock_time(plant_factory):
    """SIGSTOP for 0.3 s while the trolley runs: after SIGCONT the world has integrated the pause in its
    steps (the trolley is where the wall clock says), and its telemetry has no gap in world time."""
    plant = plant_factory(17220)
    plant.drive(0.1)
    time.sleep(0.5)
    drain(plant.trolley_sub, TROLLEY_POSITION)
    t_stop = time.monotonic_ns()
    plant.proc.send_signal(signal.SIGSTOP)
    time.sleep(0.3)
    plant.proc.send_signal(signal.SIGCONT)
    time.sleep(0.5)
    plant.drive(0.0)
    time.sleep(0.1)
    samples = drain(plant.trolley_sub, TROLLEY_POSITION)
    t = [s[0] for s in samples]
    gaps_ms = [(b - a) / 1e6 for a, b in zip(t, t[1:])]
    # every 10 ms of world time, through the pause: the first sample after the drain may lie a telemetry
    # period past the stop (the world's time trails the wall clock by up to a wake period)
    assert max(gaps_ms) <= 10.0 + 1e-6 and t[0] <= t_stop + 15_000_000 and t[-1] > t_stop + 300_000_000
    x = {s[0]: s[1] for s in samples}
    steady = [(a, x[a]) for a in t if a > t_stop - 200_000_000 and a < t_stop + 600_000_000]
    (ta, xa), (tb, xb) = steady[0], steady[-1]
    assert (xb - xa) / ((tb - ta) / 1e9) == pytest.approx(0.1, rel=0.01)  # 0.1 m/s, pause included


def test_freeze_stops_publication_but_keeps_token(plant_factory):
    plant = plant_factory(17225)
    deadline = time.monotonic() + 3.0
    while not drain(plant.force_sub, CONTACT_FORCE):
        assert time.monotonic() < deadline, "no force sample within 3 s"
        time.sleep(0.1)
    plant.session.put(plant.keys.fault("plant"), json.dumps({"freeze": True}))
    time.sleep(0.3)
    drain(plant.force_sub, CONTACT_FORCE)
    time.sleep(0.5)
    assert drain(plant.force_sub, CONTACT_FORCE) == []
    assert _wait_alive(plant.session, plant.keys.alive("plant"), 2.0)
    plant.session.put(plant.keys.fault("plant"), json.dumps({"freeze": False}))
    resumed, deadline = [], time.monotonic() + 3.0      # (a loaded machine: the batches come late, not never)
    while len(resumed) <= 20 and time.monotonic() < deadline:
        time.sleep(0.1)
        resumed += drain(plant.force_sub, CONTACT_FORCE)
    assert len(resumed) > 20


def test_sigterm_exits_cleanly_and_drops_token(plant_factory):
    plant = plant_factory(17230)
    time.sleep(0.2)
    import zenoh

    tokens = plant.session.liveliness().declare_subscriber(plant.keys.alive("plant"),
                                                           zenoh.handlers.FifoChannel(16), history=True)
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.proc.wait(timeout=10) == 0
    kinds = []
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and zenoh.SampleKind.DELETE not in kinds:
        sample = tokens.try_recv()
        if sample is None:
            time.sleep(0.05)
        else:
            kinds.append(sample.kind)
    assert zenoh.SampleKind.DELETE in kinds
    stderr = plant.stderr_path.read_text()
    assert "SIGTERM received" in stderr and "Traceback" not in stderr


def test_bad_config_is_one_clear_line(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text("[pendulum]\nmass_kg = -1.0\n")
    proc = subprocess.run([PYTHON, "-m", "rcbench.emulators.plant", "--config", str(bad),
                           "--base-port", "17240", "--bench", "plant-test-badcfg"],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert "mass_kg must be > 0" in proc.stderr and "[pendulum]" in proc.stderr
    assert "Traceback" not in proc.stderr
