"""The trial runtime: one control loop that hosts both admittance controllers and talks to the robot and
the crane only through their clients (UDP and CAN), exactly as it would to real hardware.

Every cycle (absolute-deadline schedule, default 4 ms):
  1. drain the iiwa state socket and the CAN bus (non-blocking), record the raw traffic;
  2. update the measurements: x_r from the forward kinematics of the measured joints, F from the
     reported wrench (scheme sign), v_xr by differencing, x_c / v_c from the PLC's position feedback;
  3. the phase computes the robot velocity command and the crane velocity command (a trial: the two
     admittances; a move between trials: a trapezoid for the robot, the crane at zero);
  4. limits, then the safety supervisor — before anything is sent;
  5. send the absolute pose (the increment integrated onto the start pose) and, every crane command
     period, the CAN command; record the cycle and its timing.

On a supervisor stop the robot holds its last commanded pose and the crane is commanded to zero, then
disabled; the trial's outcome names the reason.

The crane PLC (DBC 2.0) has a dead-man Enable, a Run request and a FaultReset, and accepts an edge of
any of them only at zero speed reference.  Every phase starts with the crane running: a latched fault
is cleared by a FaultReset pulse at zero speed (:meth:`ControlRuntime.reenable_crane`), then the
start-up handshake (:meth:`ControlRuntime.start_crane`): Enable at zero speed until the PLC shows
ENABLED, then Run at zero speed until REMOTE_ACTIVE.  A PLC in Local mode, or of another interface
version, is refused at connect (:class:`CranePlcRefused`), and the supervisor stops a phase whose
crane is not running.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

from rcbench.controllers.admittance import CraneAdmittance, RobotAdmittance
from rcbench.controllers.limits import ForceFilter, VelocityLimiter
from rcbench.controllers.trajectory import Trapezoid
from rcbench.harness.live.crane_client import interface_problems
from rcbench.harness.live.scheduler import REAL_CLOCK, Clock, CommandCadence, PeriodicScheduler, Wake, cycle_overrun_flags
from rcbench.harness.verdict.suite import Suite, TrialSpec
from rcbench.harness.live.supervisor import CycleInputs, Stop, Supervisor
from rcbench.protocols.crane import COMMAND_PERIOD_S, STATUS_PERIOD_S, CraneState, FaultBits, crane_state_name

#: the PLC faults that stay latched until a FaultReset edge at standstill
LATCHED_FAULTS = FaultBits.WATCHDOG | FaultBits.ESTOP
#: the start-up handshake gives each of its steps at most this long, and tries this often in all
CRANE_START_STEP_S = 0.5
CRANE_START_ATTEMPTS = 3
#: ... after waiting at most this long for a booting PLC (OFF: an Enable edge then would be consumed)
CRANE_BOOT_TIMEOUT_S = 10.0


class CranePlcRefused(ConnectionError):
    """The crane PLC must not be commanded (Local mode, another interface version): the message says why."""

PROGRESS_PERIOD_S = 0.25
VXR_BASELINE_NS = 30_000_000     # robot velocity from positions at least 30 ms apart
PROGRESS_MARGIN_NS = 300_000     # slack kept free beyond the spin and the slowest refresh seen
MOVE_SPEED_MPS = 0.2            # robot speed between trials (returns to the start pose), < supervisor 0.25
MOVE_RAMP_S = 0.3               # 0.67 m/s^2: gentle for the iiwa (its servo allows 5 m/s^2)


class Progress(Protocol):
    def update(self, phase: str, t_s: float, duration_s: float, info: str) -> None: ...


@dataclass
class Measurements:
    x_r_m: float = math.nan
    v_xr_mps: float = 0.0
    force_N: float = 0.0
    last_state_ns: int | None = None
    x_c_m: float = math.nan
    v_c_mps: float = 0.0
    last_crane_status_ns: int | None = None
    crane_state: int = 0
    crane_faults: int = 0
    crane_fault_names: str = ""
    crane_remote: bool = True
    crane_interlock: bool = False
    _state_history: deque = field(default_factory=lambda: deque(maxlen=32))   # (t_ns, x_m) of recent states
    _prev_crane: tuple[int, float] | None = None


@dataclass
class TrialOutcome:
    name: str
    completed: bool
    stop_code: int = 0
    reason: str = ""
    duration_s: float = 0.0
    cycles: int = 0
    late_wakeups: int = 0            # wake-ups that skipped deadlines (whatever made them late)
    overruns: int = 0                # cycles over the period + deadlines skipped (the analysis's loop_overruns)
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"completed": self.completed, "stop_code": self.stop_code, "stop_reason": self.reason or None,
                "duration_s": self.duration_s, "cycles": self.cycles, "late_wakeups": self.late_wakeups,
                "overruns": self.overruns, **self.extra}


class Phase(Protocol):
    name: str
    duration_s: float

    def commands(self, dt_s: float, t_s: float, m: Measurements) -> tuple[float, float, dict]: ...

    def done(self, t_s: float, m: Measurements) -> bool: ...


class TrialPhase:
    """The collaboration scheme: robot v = v_xd - v_ar(F); crane v_ac = crane admittance(F)."""

    def __init__(self, suite: Suite, spec: TrialSpec, method: str = "euler") -> None:
        self.name = spec.name
        self.profile: Trapezoid = spec.trapezoid
        self.duration_s = self.profile.duration_s
        self.robot = RobotAdmittance(suite.robot, method)
        self.crane = CraneAdmittance(suite.crane, method)
        self.force_filter = ForceFilter(0.0)

    def commands(self, dt_s, t_s, m):
        force = self.force_filter.step(dt_s, m.force_N)
        v_xd = self.profile.velocity(t_s)
        v_cmd, v_ar = self.robot.command(dt_s, v_xd, force)
        v_ac = self.crane.step(dt_s, force)
        return v_cmd, v_ac, {"v_xd": v_xd, "v_ar": v_ar, "force_filtered": force, "v_ac": v_ac}

    def done(self, t_s, m):
        return t_s >= self.duration_s


class MovePhase:
    """Robot to ``x_target_m`` on a trapezoid at ``speed_mps``; the crane at zero speed."""

    def __init__(self, name: str, x_from_m: float, x_target_m: float, speed_mps: float = MOVE_SPEED_MPS,
                 settle_s: float = 0.1) -> None:
        self.name = name
        distance = x_target_m - x_from_m
        speed = min(speed_mps, max(abs(distance) / MOVE_RAMP_S, 1e-4))
        ramp = min(MOVE_RAMP_S, abs(distance) / speed) if distance else 0.0
        cruise = max(abs(distance) / speed - ramp, 0.0)
        self.profile = Trapezoid(math.copysign(speed, distance) if distance else 0.0, rest_s=0.0, ramp_up_s=ramp,
                                 cruise_s=cruise, ramp_down_s=ramp, duration_s=2 * ramp + cruise + settle_s)
        self.duration_s = self.profile.duration_s

    def commands(self, dt_s, t_s, m):
        v = self.profile.velocity(t_s)
        return v, 0.0, {"v_xd": v, "v_ar": 0.0, "force_filtered": m.force_N, "v_ac": 0.0}

    def done(self, t_s, m):
        return t_s >= self.duration_s


class HoldPhase:
    """Robot holds, crane at zero speed (enabled): between trials and while waiting (for ``duration_s``, or
    until ``until()`` says so)."""

    def __init__(self, name: str, duration_s: float, until: Callable[[], bool] | None = None) -> None:
        self.name = name
        self.duration_s = duration_s
        self.until = until

    def commands(self, dt_s, t_s, m):
        return 0.0, 0.0, {"v_xd": 0.0, "v_ar": 0.0, "force_filtered": m.force_N, "v_ac": 0.0}

    def done(self, t_s, m):
        return t_s >= self.duration_s or (self.until is not None and self.until())


class ControlRuntime:
    """Hosts the controllers and the clients; runs phases on the real-time schedule."""

    def __init__(self, suite: Suite, iiwa, crane, recorder, *, dead_emulators: Callable[[], tuple[str, ...]] | None = None,
                 align_plant: Callable[[], None] | None = None, progress: Progress | None = None,
                 method: str = "euler", spin_s: float = 0.0003, clock: Clock = REAL_CLOCK) -> None:
        self.suite = suite
        self.iiwa = iiwa
        self.crane = crane
        self.rec = recorder
        self.dead_emulators = dead_emulators or (lambda: ())
        self.align_plant = align_plant
        self.progress = progress
        self.method = method
        self.period_s = suite.period_s
        self.spin_s = spin_s
        self.clock = clock
        self.m = Measurements()
        self.robot_limiter = VelocityLimiter(suite.supervisor.max_robot_speed_mps)
        self.crane_limiter = VelocityLimiter(suite.supervisor.max_crane_speed_mps)
        self.crane_cadence = CommandCadence(suite.crane_command_period_s, suite.period_s)
        self.robot_cadence = CommandCadence(suite.robot_command_period_s, suite.period_s)
        self._unsent_dx_m = 0.0
        self.cycle = 0
        self.x_cmd_m = math.nan
        self.v_ac_sent = 0.0
        # True once the start-up handshake brought the PLC to REMOTE_ACTIVE; False again after a safe
        # stop or a fault reset -- the status read then may predate the change, so it is not asked
        self.crane_running = False
        self._progress_cost_ns = 2_000_000    # until measured, assume a refresh costs 2 ms

    # --- connection ---------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> None:
        """Wait for the robot's state stream and the crane's status; start holding the robot's pose."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._drain(time.monotonic_ns())
            if self.iiwa.latest is not None and self.m.last_crane_status_ns is not None:
                break
            if self.iiwa.latest is None:
                time.sleep(0.005)
                continue
            self.iiwa.check_held_pose()   # before anything is sent to either device
            self._send_crane(0.0, enable=False, run=False)     # zero, Enable low: arms the Enable edge
            time.sleep(0.01)
        else:
            missing = [n for n, ok in (("robot state", self.iiwa.latest is not None),
                                       ("crane status", self.m.last_crane_status_ns is not None)) if not ok]
            raise ConnectionError(f"no {' and no '.join(missing)} within {timeout_s:g} s")
        self.iiwa.check_held_pose()       # refuses (naming the misconfiguration) before any robot datagram
        problems = interface_problems(self.crane.latest_status)
        if problems:                      # e.g. Local mode: refused before any robot datagram, crane not enabled
            raise CranePlcRefused("refusing to command the crane: " + "; ".join(problems))
        self.iiwa.reset_increments()      # start pose = FK of the measured joints
        self.x_cmd_m = self.iiwa.commanded_pose().position_m[0]
        first = self.hold(0.0, "first datagram")   # the held pose, through the limiter and the supervisor
        if not first.completed:
            raise ConnectionError(f"first datagram refused by the supervisor: {first.reason}")
        self.rec.event("info", f"connected: robot at x = {self.x_cmd_m:.4f} m, crane state {self.m.crane_state}")

    # --- phases --------------------------------------------------------------------------------------
    def run_trial(self, spec: TrialSpec, attempt: int = 1) -> TrialOutcome:
        """One attempt of one trial (the caller decides on another attempt from the analysis)."""
        if self.align_plant is not None:
            self.align_plant()
        self._reset_trial_measurements()
        self.rec.trial_start(spec.name, spec.to_dict() | {"x_start_m": self.x_cmd_m, "period_s": self.period_s,
                                                         "method": self.method, "attempt": attempt})
        outcome = self.run_phase(TrialPhase(self.suite, spec, self.method))
        outcome.extra["attempt"] = attempt
        self.rec.trial_end(spec.name, outcome.as_dict())
        return outcome

    def move_to_start(self) -> TrialOutcome:
        """Robot back to the suite's start x, away from the payload; the crane stays where it is.

        Moving the crane back too would swing the payload into the retreating robot.  The next trial
        starts by bringing payload and end-effector into contact again: the plant emulator's ``align``
        (on a real bench: the operator).
        """
        return self.run_phase(MovePhase("move to start", self.x_cmd_m, self.suite.start_x_m))

    def hold(self, duration_s: float, name: str = "hold", until: Callable[[], bool] | None = None) -> TrialOutcome:
        return self.run_phase(HoldPhase(name, duration_s, until))

    def run_phase(self, phase: Phase) -> TrialOutcome:
        if self.m.crane_faults & LATCHED_FAULTS:
            # an earlier stop left the PLC's fault latched: every phase starts with it cleared (an ESTOP
            # still open stays latched, and the supervisor stops the phase naming it)
            self.reenable_crane()
        if not self.m.crane_faults & LATCHED_FAULTS:
            self.start_crane()            # nothing if running; if it does not start, the supervisor stops the phase
        dt = self.period_s
        supervisor = Supervisor(self.suite.supervisor, dt)
        scheduler = PeriodicScheduler(dt, self.spin_s, self.clock)
        clock, rec = self.clock, self.rec
        next_progress = 0.0
        t = 0.0
        cycles = overruns = 0
        stop: Stop | None = None
        x_r0, x_c0 = self.m.x_r_m, self.m.x_c_m
        # The caller keeps the garbage collector off for the whole suite (scheduler.GcPause).
        scheduler.start()
        while True:
            wake: Wake = scheduler.wait()
            now = wake.wake_ns
            cpu_start = clock.thread_time_ns()
            t = wake.last_cycle * dt          # the latest deadline this cycle covers (skipped ones included)
            stop = self._cycle(phase, supervisor, now, t, dt * (1 + wake.missed), cycles)
            compute_ns = clock.monotonic_ns() - now
            overrun = cycle_overrun_flags(wake, compute_ns, scheduler.period_ns)
            rec.timing(cycle=self.cycle, scheduled_ns=wake.scheduled_ns, wake_ns=now, compute_ns=compute_ns,
                       cpu_ns=clock.thread_time_ns() - cpu_start, overrun=overrun)
            overruns += wake.missed + (compute_ns > scheduler.period_ns)
            self.cycle += 1 + wake.missed
            cycles += 1
            if stop is not None or phase.done(t, self.m):
                break
            if self.progress is not None and t >= next_progress:
                next_progress = self._update_progress(scheduler, phase, t, next_progress)
        if stop is not None:
            self.safe_stop(stop)
        outcome = TrialOutcome(phase.name, stop is None, int(stop.code) if stop else 0, stop.reason if stop else "",
                               t, cycles, scheduler.late_wakeups, overruns,
                               {"x_r_travel_m": self.m.x_r_m - x_r0, "x_c_travel_m": self.m.x_c_m - x_c0})
        if stop is not None:
            self.rec.event("error", f"{phase.name}: supervisor stop: {stop.reason}", stop_code=int(stop.code))
        return outcome

    def _cycle(self, phase: Phase, supervisor: Supervisor, now: int, t: float, dt_s: float, cycles: int) -> Stop | None:
        """One control cycle's work: read, compute, supervise, send, record.  ``dt_s``: the time since the
        previous cycle's deadline (more than a period after skipped deadlines)."""
        self._drain(now)
        m = self.m
        v_cmd, v_crane, extra = phase.commands(dt_s, t, m)
        v_cmd = self.robot_limiter.step(self.period_s, v_cmd)
        v_crane = self.crane_limiter.step(self.period_s, v_crane)
        x_next = self.x_cmd_m + v_cmd * dt_s
        dead = self.dead_emulators() if cycles % 10 == 0 else ()
        stop = supervisor.check(CycleInputs(now, m.force_N, v_cmd, x_next, v_crane, m.last_state_ns,
                                            m.last_crane_status_ns, m.crane_faults, m.crane_fault_names, dead,
                                            m.crane_state, m.crane_remote, m.crane_interlock))
        if stop is None:
            self._unsent_dx_m += x_next - self.x_cmd_m
            self.x_cmd_m = x_next
            if self.robot_cadence.due(self.cycle):
                # the increments since the last datagram; the wire carries the absolute pose
                self._record_udp_tx(self.iiwa.send_increment(self._unsent_dx_m))
                self._unsent_dx_m = 0.0
            if self.crane_cadence.due(self.cycle):
                self._send_crane(v_crane, enable=True, run=True)
                self.v_ac_sent = v_crane
        else:
            v_cmd = 0.0
        self.rec.cycle(t_ns=now, cycle=self.cycle, trial_time_s=t, v_xd_mps=extra["v_xd"], v_ar_mps=extra["v_ar"],
                       v_cmd_mps=v_cmd, x_cmd_m=self.x_cmd_m, x_r_m=m.x_r_m, v_xr_mps=m.v_xr_mps, force_N=m.force_N,
                       force_filtered_N=extra["force_filtered"], v_ac_mps=extra["v_ac"], v_ac_sent_mps=self.v_ac_sent,
                       x_c_m=m.x_c_m, v_c_mps=m.v_c_mps,
                       state_age_s=(now - m.last_state_ns) / 1e9 if m.last_state_ns else math.nan,
                       crane_state=m.crane_state, crane_faults=m.crane_faults, supervisor=int(stop.code) if stop else 0)
        return stop

    def _update_progress(self, scheduler: PeriodicScheduler, phase: Phase, t: float, next_progress: float) -> float:
        """Refresh the progress display only in slack that outlasts the slowest refresh seen so far.

        Rendering takes a millisecond or more; done at the wrong moment it would make the next wake-up
        late.  Returns the trial time of the next attempt.
        """
        margin_ns = scheduler.spin_ns + PROGRESS_MARGIN_NS
        if scheduler.time_to_next_deadline_ns() < self._progress_cost_ns + margin_ns:
            return next_progress                      # no room in this cycle: try the next one
        m = self.m
        t0 = self.clock.monotonic_ns()
        self.progress.update(phase.name, t, phase.duration_s,
                             f"F {m.force_N:6.1f} N  v_xr {m.v_xr_mps:+.3f}  v_c {m.v_c_mps:+.3f} m/s")
        cost = self.clock.monotonic_ns() - t0
        # remember the slowest refresh, forgetting slowly so one outlier does not silence the display
        self._progress_cost_ns = max(cost, int(self._progress_cost_ns * 0.95))
        return t + PROGRESS_PERIOD_S

    # --- safety ----------------------------------------------------------------------------------------
    def safe_stop(self, stop: Stop | None = None) -> None:
        """Robot holds its last commanded pose; crane to zero, then disabled (recorded, like every frame).
        Also the orderly end of a suite (``stop`` None)."""
        running = self.crane_running      # Run stays as it was: a stop never gives the PLC a Run edge
        for _ in range(5):
            try:
                self._record_udp_tx(self.iiwa.hold())
            except OSError:
                pass
            self._send_crane(0.0, enable=True, run=running)
            time.sleep(self.suite.crane_command_period_s)
        self._send_crane(0.0, enable=False, run=False)
        self.v_ac_sent = 0.0
        self.crane_running = False

    def reenable_crane(self, timeout_s: float = 5.0) -> None:
        """A FaultReset pulse at zero speed (Enable high, Run low) clears a latched PLC fault -- once the
        crane stands still: a PLC that is still stopping ignores the edge (and the fault stays latched), so
        the pulse waits until the status leaves STOPPING (or ``timeout_s``); it is held for two command
        periods, then released until a status frame shows the fault cleared (at most 10 status periods),
        so the next phase never judges the frame from before it.  The PLC is then ENABLED (not running):
        :meth:`start_crane` gives the Run edge.  Each wait starts with a few status periods: the status
        read just after the change may predate it."""
        self.crane_running = False
        self._feed_crane(True, lambda: self.m.crane_state != CraneState.STOPPING, 3 * STATUS_PERIOD_S, timeout_s)
        self._feed_crane(True, lambda: True, 2 * COMMAND_PERIOD_S, 2 * COMMAND_PERIOD_S, reset=True)
        self._feed_crane(True, lambda: not self.m.crane_faults, 2 * STATUS_PERIOD_S, 10 * STATUS_PERIOD_S)

    def start_crane(self, step_timeout_s: float = CRANE_START_STEP_S, attempts: int = CRANE_START_ATTEMPTS) -> bool:
        """The PLC's start-up handshake, at zero speed reference throughout (after its boot, if it is OFF):
        Enable low until the PLC is
        READY (at least three command periods, so that Enable has an edge; skipped when it is ENABLED
        already), Enable high until it shows ENABLED, Run low for two command periods (so that Run has an
        edge), then Run high until it shows REMOTE_ACTIVE.  A step that times out (frames lost) is tried
        again, ``attempts`` times in all; a PLC in Local, or one whose status is stale (a cut link, a
        dead PLC), is not.  True if the crane runs; otherwise the
        supervisor stops the phase naming the state.  A positive answer cannot come from a status older
        than the step (the state it waits for is not the one before it), so those waits need no minimum
        beyond a command period."""
        if self.crane_running:            # started, and no stop or reset since
            return True
        m = self.m
        stale_ns = int(self.suite.supervisor.crane_status_timeout_s * 1e9)

        def stale() -> bool:
            return m.last_crane_status_ns is None or time.monotonic_ns() - m.last_crane_status_ns > stale_ns

        if m.crane_state == CraneState.OFF:
            self._feed_crane(False, lambda: m.crane_state != CraneState.OFF or stale(), COMMAND_PERIOD_S,
                             CRANE_BOOT_TIMEOUT_S)
        for _ in range(attempts):
            # never "running already" from the status alone: after a safe stop the latest status may
            # still show REMOTE_ACTIVE from before the disable; the handshake is always gone through
            if not m.crane_remote or stale():
                break
            if m.crane_state != CraneState.ENABLED:
                self._feed_crane(False, lambda: m.crane_state == CraneState.READY, 3 * COMMAND_PERIOD_S,
                                 step_timeout_s, run=False)
                self._feed_crane(True, lambda: m.crane_state == CraneState.ENABLED, COMMAND_PERIOD_S,
                                 step_timeout_s, run=False)
                if m.crane_state != CraneState.ENABLED:
                    continue
            self._feed_crane(True, lambda: True, 2 * COMMAND_PERIOD_S, 2 * COMMAND_PERIOD_S, run=False)
            self._feed_crane(True, lambda: m.crane_state == CraneState.REMOTE_ACTIVE, COMMAND_PERIOD_S,
                             step_timeout_s, run=True)
            if m.crane_state == CraneState.REMOTE_ACTIVE:
                self.crane_running = True
                return True
        self.rec.event("error", f"crane PLC did not start: state {crane_state_name(m.crane_state)}"
                       + ("" if m.crane_remote else ", Local")
                       + (", zero-reference interlock" if m.crane_interlock else ""))
        return False

    def _feed_crane(self, enable: bool, done: Callable[[], bool], min_s: float, max_s: float, *,
                    run: bool = False, reset: bool = False) -> None:
        """Zero speed with ``enable``, ``run``, ``reset`` at the command period, the status read each time,
        until ``done()`` after at least ``min_s`` (or ``max_s``)."""
        t0 = time.monotonic()
        while True:
            self._send_crane(0.0, enable=enable, run=run, reset=reset)
            time.sleep(self.suite.crane_command_period_s)
            self._drain(time.monotonic_ns())
            waited_s = time.monotonic() - t0
            if waited_s >= min_s and done() or waited_s > max_s:
                return

    # --- I/O -------------------------------------------------------------------------------------------
    def _reset_trial_measurements(self) -> None:
        self.robot_limiter.reset()
        self.crane_limiter.reset()

    def _drain(self, now_ns: int) -> None:
        m = self.m
        for received in self.iiwa.poll():
            self.rec.wire("/wire/udp/rx", received.t_ns, received.source[1], received.payload)
            x = float(self.iiwa.measured_position_m()[0]) if received is self.iiwa.latest else None
            if x is None:
                continue
            # v_xr over a baseline of at least VXR_BASELINE_S: one stock state period (36 ms); with the
            # fast profile (4 ms) a single difference would amplify the emulator's 1 ms tick grid.
            history = m._state_history
            older = [s for s in history if received.t_ns - s[0] >= VXR_BASELINE_NS]
            t_old, x_old = older[-1] if older else (history[0] if history else (None, None))
            if t_old is not None and received.t_ns - t_old > 100_000:
                m.v_xr_mps = (x - x_old) / ((received.t_ns - t_old) / 1e9)
            history.append((received.t_ns, x))
            m.x_r_m = x
            m.force_N = self.iiwa.measured_force_N()
            m.last_state_ns = received.t_ns
        for frame in self.crane.poll():
            self.rec.wire("/wire/can/rx", frame.stamp_ns, frame.can_id, frame.data)   # bus (kernel) stamp
        status = self.crane.latest_status
        if status is not None and self.crane.latest_status_ns is not None:
            m.last_crane_status_ns = self.crane.latest_status_ns
            m.crane_state = int(status.state)
            m.crane_faults = int(status.faults)
            m.crane_fault_names = (status.faults.name or str(status.faults)) if status.faults else ""
            m.crane_remote = bool(status.remote)
            m.crane_interlock = bool(status.interlock_zero_ref)
        x_c = self.crane.latest_robot_x_m
        if x_c is not None and self.crane.latest_position_ns is not None:
            t_c = self.crane.latest_position_ns
            if m._prev_crane is not None and t_c != m._prev_crane[0]:
                dt = (t_c - m._prev_crane[0]) / 1e9
                if dt > 1e-4:
                    m.v_c_mps = (x_c - m._prev_crane[1]) / dt
            if m._prev_crane is None or t_c != m._prev_crane[0]:
                m._prev_crane = (t_c, x_c)
            m.x_c_m = x_c

    def _send_crane(self, v_mps: float, enable: bool, run: bool, reset: bool = False) -> None:
        sent = self.crane.send_robot_x(v_mps, enable=enable, run=run, fault_reset=reset)
        self.rec.wire("/wire/can/tx", sent.t_ns, sent.can_id, sent.data)

    def _record_udp_tx(self, sent) -> None:
        self.rec.wire("/wire/udp/tx", sent.t_ns, self.iiwa.robot[1], sent.payload)


