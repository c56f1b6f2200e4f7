"""The emulated world: every piece of physics that must stay consistent, integrated in ONE loop.

The arm's motion (the iiwa servo following its set-points), the payload (pendulum and contact) and the
crane's drives (ramp generator, velocity lag, position, limit switches) advance together in fixed steps
(``tick_s``, 1 ms) of one process.  The iiwa and PLC emulators are *protocol* processes: they speak UDP
and CAN with the harness, and exchange set-points and measurements with this world over Zenoh
(:attr:`Keys.arm_setpoint`, :attr:`Keys.drive_setpoint` in; :attr:`Keys.arm_measurement`,
:attr:`Keys.drive_measurement` out, outside the recorded key space).

Time is the wall clock (CLOCK_MONOTONIC).  The loop wakes when a device is about to read the world
(below), at least every ``wake_period_s`` (20 ms), and integrates the steps up to now; after a pause of
this process (SIGSTOP, the host stealing the CPU: a wake :data:`PAUSE_DETECT_NS` past the deadline it
slept for, or a SIGCONT) it integrates the elapsed time in the same fixed steps with the last inputs
held — as the real world goes on while a link is silent — never one big step and never frozen.  Before
it integrates its own pause it drains the set-points the devices sent meanwhile (they come in through
Zenoh's receive thread just after it resumes), so each one acts at its own time
(:data:`PAUSE_DETECT_NS`).  Only a pause beyond ``max_catchup_s`` (a debugger) loses the older time.  A
set-point carries the time its device received it and is applied after the device's dead time (the arm
servo's 5 ms, the drive's), so the Zenoh hop and this loop's wake period do not change the physics,
however long the loop slept (every set-point read at a wake was received after the previous one, so its
apply time lies ahead of the world's time); a set-point that arrives later than that (its device was
paused) is applied at the next step: to the world, a paused device is a link delay.  A device that sent
no set-point holds its last.

Outputs: the measurements to the devices (one :data:`WORLD_MEASUREMENT` for both), each sent
``measurement_lead_s`` (2 ms) before a device reads it: a device tells the world when it samples
(:data:`SAMPLE_SCHEDULE`: the iiwa application each state, the PLC its status and feedback cycles), so
the measurements cross the backplane at the devices' own rates (≈ 80 a second with the stock profiles)
instead of on every wake.  The recorded telemetry: ``Keys.contact_force`` every ``telemetry_period_s``
of world time and with every measurement (the force the devices were sent, same stamp);
``Keys.plant_truth``, ``Keys.ee_position`` and ``Keys.trolley_position`` (same layouts as before) every
``telemetry_period_s`` of world time; all sent in batches of :data:`TELEMETRY_BATCH_S` (one Zenoh put
per batch: :class:`SampleBatch`).  The world keeps the backplane name ``plant`` (keys ``rcbench/<bench>/plant/...``,
its liveliness token, the ``align`` control): it is the plant grown into the world, and a harness that
knows the plant needs no change.  ``rcbench emulate world`` and ``rcbench emulate plant`` start it.

Devices send their physical parameters (:meth:`Keys.device_config`: the servo's lag, limits and dead time;
the drives' ramps, lag, limits and start position) when they start and then twice a second; the world
starts from the packaged defaults and takes a device's start pose / position when a new device instance
appears (and re-aligns the payload then).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
from collections import deque
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.controllers import kinematics as kin
from rcbench.controllers.plant import CONTACT_MODES, DynamicPendulum, PendulumParams
from rcbench.emulators.base import Emulator, clip, decode_json_object, process_main
from rcbench.tomlfile import ConfigError, no_unknown, read_toml, table
from rcbench.emulators.faults import FaultSettings, add_fault_arguments, faults_from_args
from rcbench.protocols.backplane import (
    ARM_SETPOINT, CONTACT_FORCE, DEFAULT_BASE_PORT, DEFAULT_BENCH, DRIVE_SETPOINT, EE_POSITION, PLANT_TRUTH,
    SAMPLE_SCHEDULE, TELEMETRY_BATCH_S, TROLLEY_POSITION, WORLD_MEASUREMENT, BackplaneConfig,
)
from rcbench.protocols.crane import AXES

DEFAULT_CONFIG_PATH = Path(__file__).with_name("plant.toml")
#: A wake this far past the deadline it slept for -- or any wake after a SIGCONT -- follows a pause of this
#: process (SIGSTOP, the host): the set-points the devices sent meanwhile are still on their way in through
#: the Zenoh threads, which resumed with it.
PAUSE_DETECT_NS = 8_000_000          # this far past the deadline the loop slept for
#: ... so the world drains them first: it looks again every DRAIN_POLL_NS until one look brings nothing
#: new (at most DRAIN_MAX_NS), and only then integrates the pause -- each set-point at its own time.
DRAIN_POLL_NS = 1_000_000
DRAIN_MAX_NS = 10_000_000
MIN_MEASUREMENT_LEAD_S = 0.0005
MAX_MEASUREMENT_LEAD_S = 0.01
#: a device's read is believed only this close to the world's clock (a stale or corrupt schedule is counted)
SCHEDULE_WINDOW_NS = 10_000_000_000
#: the devices whose reads the world serves (the key chunk of :meth:`Keys.sample_schedule`)
SCHEDULED_DEVICES = ("iiwa", "crane")

#: fault settings that have no meaning for the world (it has no wire and no sensor)
_NOT_APPLICABLE_FAULTS = ("loss_pct", "delay_s", "jitter_s", "duplicate_pct", "force_noise_N",
                          "force_bias_N", "force_spike_N", "force_spike_rate_hz", "estop", "local")


# --- configuration -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantEmulatorSettings:
    """The ``[emulator]`` table of plant.toml (the world loop)."""

    tick_s: float = 0.001                # the fixed integration step
    wake_period_s: float = 0.02          # the longest the loop sleeps (it wakes for every device read)
    measurement_lead_s: float = 0.002    # a measurement is sent this long before its device reads it
    telemetry_period_s: float = 0.01     # recorded telemetry (contact force, truth, ee, trolley)
    max_catchup_s: float = 5.0           # a pause longer than this loses the older time
    max_extrapolation_s: float = 0.05    # kept for old plant.toml files; the world needs no extrapolation

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if not (0.0 < self.tick_s <= 0.001):
            raise ValueError(f"tick_s must be in (0, 0.001] s (the world steps at >= 1 kHz), got {self.tick_s}")
        if not (self.tick_s <= self.wake_period_s <= TELEMETRY_BATCH_S):
            raise ValueError(f"wake_period_s must be in [tick_s, {TELEMETRY_BATCH_S:g}] s (the telemetry "
                             f"batches' period), got {self.wake_period_s}")
        if not (MIN_MEASUREMENT_LEAD_S <= self.measurement_lead_s <= MAX_MEASUREMENT_LEAD_S):
            raise ValueError(f"measurement_lead_s must be in [{MIN_MEASUREMENT_LEAD_S:g}, {MAX_MEASUREMENT_LEAD_S:g}] "
                             f"s (at least the Zenoh hop), "
                             f"got {self.measurement_lead_s}")
        if self.telemetry_period_s < self.tick_s:
            raise ValueError(f"telemetry_period_s must be >= tick_s, got {self.telemetry_period_s}")
        if self.max_extrapolation_s < 0.0:
            raise ValueError(f"max_extrapolation_s must be >= 0, got {self.max_extrapolation_s}")
        if self.max_catchup_s < self.tick_s:
            raise ValueError(f"max_catchup_s must be >= tick_s, got {self.max_catchup_s}")


@dataclass(frozen=True)
class PlantConfig:
    pendulum: PendulumParams = PendulumParams()
    emulator: PlantEmulatorSettings = PlantEmulatorSettings()

    @classmethod
    def from_toml(cls, path: str | Path = DEFAULT_CONFIG_PATH) -> "PlantConfig":
        """Load plant.toml; an unknown table or key, or a bad value, is a ConfigError naming it."""
        path = Path(path)
        doc = read_toml(path)                 # FileNotFoundError names the path
        tables = {"pendulum": PendulumParams, "emulator": PlantEmulatorSettings}
        built: dict[str, Any] = {}
        try:
            no_unknown(doc, tables, "")
            for name, kind in tables.items():
                values = table(doc.get(name, {}), name)
                no_unknown(values, {f.name for f in fields(kind)}, name)
                try:
                    built[name] = kind(**values)
                except (ValueError, TypeError, OverflowError) as exc:   # (OverflowError: a 400-digit integer)
                    raise ConfigError(f"[{name}] {exc}") from None
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        return cls(**built)


# --- the arm and the drives as the world integrates them -------------------------------------------

def _arm_defaults() -> dict[str, Any]:
    from rcbench.emulators.iiwa import IiwaConfig

    return IiwaConfig().world_arm_config(instance=0)


def _drive_defaults() -> dict[str, Any]:
    from rcbench.emulators.crane import CraneConfig

    return CraneConfig().world_drive_config(instance=0)


class _Delayed:
    """Set-points waiting for their apply time (``t_ns`` + dead time), in arrival order."""

    def __init__(self) -> None:
        self.items: deque[tuple[int, tuple]] = deque()
        self.late = 0              # applied after their due time (the device or the link was paused)

    def push(self, apply_ns: int, values: tuple) -> None:
        self.items.append((apply_ns, values))

    def due(self, step_ns: int):
        """The set-points due by ``step_ns`` (those due earlier than the step count as late)."""
        while self.items and self.items[0][0] <= step_ns:
            apply_ns, values = self.items.popleft()
            if step_ns - apply_ns >= 1_000_000:
                self.late += 1
            yield values


class WorldArm:
    """The flange, servoed to its set-points after the dead time (a :class:`CartesianServo`)."""

    def __init__(self, config: dict[str, Any]) -> None:
        self.instance = None
        self._abc: tuple | None = None          # the last set-point's orientation and its matrix
        self._rotation: np.ndarray | None = None
        self.configure(config, reset=True)

    def configure(self, config: dict[str, Any], reset: bool) -> None:
        from rcbench.emulators.iiwa import CartesianServo

        self.dead_time_ns = int(config["dead_time_s"] * 1e9)
        if reset:
            x, y, z, a, b, c = config["home"]
            self.servo = CartesianServo(np.array([x, y, z]), kin.euler_zyx_to_matrix(a, b, c),
                                        config["servo_tau_s"], config["max_speed_mps"], config["max_accel_mps2"],
                                        config["max_angular_speed_radps"])
            self.instance = config["instance"]
        else:
            s = self.servo
            s.tau_s, s.max_speed_mps = config["servo_tau_s"], config["max_speed_mps"]
            s.max_accel_mps2, s.max_angular_speed_radps = config["max_accel_mps2"], config["max_angular_speed_radps"]

    def apply(self, setpoint: tuple) -> None:
        x, y, z, a, b, c, hold = setpoint
        if hold:
            self.servo.hold()
        else:
            if (a, b, c) != self._abc:      # set-points mostly keep their orientation: convert it once
                self._abc, self._rotation = (a, b, c), kin.euler_zyx_to_matrix(a, b, c)
            self.servo.set_target((x, y, z), self._rotation)


class WorldDrives:
    """The crane's three drives (:class:`rcbench.emulators.crane.AxisDrive`), asked speeds held."""

    def __init__(self, config: dict[str, Any]) -> None:
        self.instance = None
        self.targets_mps = [0.0, 0.0, 0.0]
        self.configure(config, reset=True)

    def configure(self, config: dict[str, Any], reset: bool) -> None:
        from rcbench.emulators.crane import AxisConfig, AxisDrive

        self.dead_time_ns = int(config["dead_time_s"] * 1e9)
        axes = {a: AxisConfig(**config["axes"][a]) for a in AXES}
        if reset:
            self.drives = [AxisDrive(a, axes[a], config["start_m"][a]) for a in AXES]
            self.targets_mps = [0.0, 0.0, 0.0]
            self.instance = config["instance"]
        else:
            for drive in self.drives:
                drive.config = axes[drive.name]

    def apply(self, setpoint: tuple) -> None:
        self.targets_mps = [float(v) for v in setpoint]

    def step(self, dt_s: float) -> None:
        for drive, target in zip(self.drives, self.targets_mps):
            drive.step(dt_s, target)

    @property
    def trolley(self):
        return self.drives[1]

    @property
    def bridge(self):
        return self.drives[0]

    @property
    def hoist(self):
        return self.drives[2]


# --- the emulator ------------------------------------------------------------------------------------

class WorldEmulator(Emulator):
    name = "plant"        # the backplane name of the world: the plant grown into it (see the module doc)

    def __init__(self, backplane: BackplaneConfig, config: PlantConfig | None = None,
                 faults: FaultSettings | None = None, seed: int | None = None) -> None:
        self.config = config or PlantConfig()
        super().__init__(backplane, faults, tick_s=self.config.emulator.tick_s, seed=seed)
        settings = self.config.emulator
        self._step_ns = int(round(settings.tick_s * 1e9))
        self._wake_ns = int(round(settings.wake_period_s * 1e9))
        self._lead_ns = int(round(settings.measurement_lead_s * 1e9))
        self._telemetry_ns = int(round(settings.telemetry_period_s * 1e9))
        self._max_catchup_steps = int(settings.max_catchup_s * 1e9) // self._step_ns
        self.pendulum = DynamicPendulum(self.config.pendulum)
        self.arm = WorldArm(_arm_defaults())
        self.drives = WorldDrives(_drive_defaults())
        self._arm_pending = _Delayed()
        self._drive_pending = _Delayed()
        self.t_ns: int | None = None          # the world's time: the end of the last step
        self._drain_since_ns: int | None = None   # draining the inputs after a pause (since then)
        self._drain_seen = 0                   # set-points received when the drain last looked
        self._next_telemetry_ns = 0
        self._last_force_ns: int | None = None
        self._align_requested = False          # (the first step aligns anyway)
        self._subs: dict[str, Any] = {}
        self._pubs: dict[str, Any] = {}
        self._batches_by_name: dict[str, Any] = {}
        #: (device, stream) -> [next read ns, period ns (0: that read only)]: when to send a measurement
        self._reads: dict[tuple[str, int], list[int]] = {}
        self._last_wake_ns: int | None = None
        self._planned_wake_ns = 0              # the loop's own next deadline (read by the schedule callback)
        #: (device, SAMPLE_SCHEDULE values, or None for a payload that is not one), from the callback
        self._schedule_inbox: deque[tuple[str, tuple | None]] = deque()
        self._wake_r: int | None = None
        self._wake_w: int | None = None
        self._sigconts = 0                     # SIGCONTs received (the signal handler counts) ...
        self._sigconts_seen = 0                # ... and those the loop has acted on
        # counters
        self.aligns = 0
        self.steps = 0
        self.wakes = 0
        self.bad_samples = 0
        self.rejected_controls = 0
        self.rejected_configs = 0
        self.catchup_gaps = 0                  # pauses longer than max_catchup_s (time lost)
        self.pauses_drained = 0                # pauses whose inputs were drained before integrating them
        self.max_catchup_steps = 0             # the most steps one wake integrated
        self.divergences = 0
        self.arm_setpoints = 0
        self.drive_setpoints = 0
        self.drive_moves = 0                   # drive set-points asking for motion
        self.measurements_sent = 0
        self.schedules_received = 0

    # --- Emulator interface -------------------------------------------------------------------
    def setup(self) -> None:
        import zenoh

        fifo = zenoh.handlers.FifoChannel
        s, k = self.session, self.keys
        self._subs["arm"] = s.declare_subscriber(k.arm_setpoint, fifo(4096))
        self._subs["drive"] = s.declare_subscriber(k.drive_setpoint, fifo(4096))
        self._subs["iiwa_config"] = s.declare_subscriber(k.device_config("iiwa"), fifo(16))
        self._subs["crane_config"] = s.declare_subscriber(k.device_config("crane"), fifo(16))
        self._subs["control"] = s.declare_subscriber(k.control(self.name), fifo(16))
        # the devices' reads: a callback (Zenoh's receive thread) queues each and wakes the loop through a
        # pipe only when the read falls before the loop's own next wake (a robot's fresh read, 3 ms ahead)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        for device in SCHEDULED_DEVICES:
            self._subs[f"{device}_schedule"] = s.declare_subscriber(k.sample_schedule(device),
                                                                    self._schedule_callback(device))
        self._pubs["measurement"] = s.declare_publisher(k.world_measurement, express=True)
        for name, key in (("force", k.contact_force), ("truth", k.plant_truth), ("ee", k.ee_position),
                          ("trolley", k.trolley_position)):
            self._pubs[name] = s.declare_publisher(key)
            self._batches_by_name[name] = self.batch(self._pubs[name])
        self._warn_ignored_faults(self.faults)

    def teardown(self) -> None:
        for sub in self._subs.values():
            sub.undeclare()
        self._subs.clear()
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
        for fd in (self._wake_r, self._wake_w):
            if fd is not None:
                os.close(fd)
        self._wake_r = self._wake_w = None

    def wait_fds(self) -> list[int]:
        return [] if self._wake_r is None else [self._wake_r]

    def _schedule_callback(self, device: str):
        inbox, lead_ns = self._schedule_inbox, self._lead_ns

        def on_schedule(sample) -> None:        # (Zenoh's receive thread)
            try:
                values = SAMPLE_SCHEDULE.unpack(sample.payload.to_bytes())
            except ValueError:
                inbox.append((device, None))    # counted by the loop
                return
            inbox.append((device, values))
            next_ns = values[2]
            if next_ns and next_ns - lead_ns < self._planned_wake_ns and self._wake_w is not None:
                try:
                    os.write(self._wake_w, b"!")
                except (BlockingIOError, OSError):
                    pass                        # already signalled (a full pipe) or closing
        return on_schedule

    def on_faults_changed(self, old: FaultSettings, new: FaultSettings) -> None:
        self._warn_ignored_faults(new)

    def install_signal_handlers(self) -> None:
        """Also SIGCONT: the process was stopped (SIGSTOP, a debugger), however its wake fell -- a stop
        that ends just before or after the deadline the loop slept for makes no late wake."""
        super().install_signal_handlers()

        def resumed(_signum, _frame) -> None:
            self._sigconts += 1                 # (a counter: an increment is never lost to a reset)

        signal.signal(signal.SIGCONT, resumed)
        signal.siginterrupt(signal.SIGCONT, False)    # the other threads' system calls restart

    def next_deadline_ns(self, now_ns: int) -> int:
        if self._drain_since_ns is not None:
            return now_ns + DRAIN_POLL_NS
        deadline = (now_ns if self._last_wake_ns is None else self._last_wake_ns) + self._wake_ns
        for next_ns, _ in self._reads.values():
            deadline = min(deadline, next_ns - self._lead_ns)
        self._planned_wake_ns = deadline = max(deadline, now_ns)
        return deadline

    def tick(self, now_ns: int) -> None:
        self.wakes += 1
        self._last_wake_ns = now_ns
        self._poll_configs()
        self._poll_control()
        self._poll_setpoints()
        self._poll_schedules(now_ns)
        if self.t_ns is None:
            self.t_ns = self._next_telemetry_ns = now_ns - now_ns % self._step_ns
        if self._draining(now_ns):
            return
        self.advance_to(now_ns)
        if self._reads_due(now_ns):
            self._publish_measurements()

    def _draining(self, now_ns: int) -> bool:
        """True while the inputs sent during a pause of this process are still coming in (see
        :data:`PAUSE_DETECT_NS`): integrating the pause before they are read would hold the old set-points
        through it and then apply the new ones at once -- a physical step, where the devices saw none."""
        received = self.arm_setpoints + self.drive_setpoints
        sigconts = self._sigconts
        resumed, self._sigconts_seen = sigconts != self._sigconts_seen, sigconts   # (one drain covers them)
        if self._drain_since_ns is None:
            late = self.wake_deadline_ns is not None and now_ns - self.wake_deadline_ns >= PAUSE_DETECT_NS
            if not (resumed or late):
                return False
            self._drain_since_ns, self._drain_seen = now_ns, received
            self.pauses_drained += 1
            return True
        if received != self._drain_seen and now_ns - self._drain_since_ns < DRAIN_MAX_NS:
            self._drain_seen = received
            return True
        self._drain_since_ns = None
        return False

    def advance_to(self, now_ns: int) -> None:
        """Integrate the fixed steps up to ``now_ns`` (the last inputs held between set-points)."""
        n = (now_ns - self.t_ns) // self._step_ns
        if n > self._max_catchup_steps:
            self.catchup_gaps += 1
            self.event("warning", f"world paused {(now_ns - self.t_ns) / 1e9:.3f} s: more than max_catchup_s; "
                       "the older time is skipped")
            self.t_ns += (n - self._max_catchup_steps) * self._step_ns
            n = self._max_catchup_steps
        self.max_catchup_steps = max(self.max_catchup_steps, n)
        dt_s = self._step_ns / 1e9
        for _ in range(n):
            self._step(dt_s)

    def status(self) -> dict[str, Any]:
        p = self.pendulum
        servo = self.arm.servo
        return {
            "contact_mode": p.params.contact, "mass_kg": p.params.mass_kg, "rope_m": p.params.rope_m,
            "aligned": self.aligns > 0, "aligns": self.aligns, "steps": self.steps, "wakes": self.wakes,
            "force_N": round(p.force_N, 6), "sway_rad": round(p.theta_rad, 6), "in_contact": p.in_contact,
            "arm_setpoints": self.arm_setpoints, "drive_setpoints": self.drive_setpoints,
            "late_arm_setpoints": self._arm_pending.late, "late_drive_setpoints": self._drive_pending.late,
            "bad_samples": self.bad_samples, "rejected_controls": self.rejected_controls,
            "rejected_configs": self.rejected_configs,
            "catchup_gaps": self.catchup_gaps, "max_catchup_steps": self.max_catchup_steps,
            "pauses_drained": self.pauses_drained,
            "measurements_sent": self.measurements_sent, "schedules_received": self.schedules_received,
            "reads_scheduled": sorted(f"{device}/{stream}" for device, stream in self._reads),
            "divergences": self.divergences,
            "ee_m": [round(float(v), 6) for v in servo.position_m],
            "trolley_m": round(self.drives.trolley.x_m, 6),
            "ignored_faults": sorted(k for k in self.faults.active if k in _NOT_APPLICABLE_FAULTS),
        }

    # --- the step -----------------------------------------------------------------------------
    def _step(self, dt_s: float) -> None:
        step_end = self.t_ns + self._step_ns
        for setpoint in self._arm_pending.due(step_end):
            self.arm.apply(setpoint)
        for setpoint in self._drive_pending.due(step_end):
            self.drives.apply(setpoint)
        servo = self.arm.servo
        servo.step(dt_s)
        self.drives.step(dt_s)
        self.t_ns = step_end
        self.steps += 1
        self._integrate_payload()
        if step_end >= self._next_telemetry_ns and self._pubs:
            # on the world's time grid, so a caught-up pause is recorded as the world lived it
            self._next_telemetry_ns += self._telemetry_ns
            if self._next_telemetry_ns <= step_end:
                self._next_telemetry_ns = step_end + self._telemetry_ns
            self._publish_telemetry()
            self._record_force()

    def _integrate_payload(self) -> None:
        dt_s = self._step_ns / 1e9
        servo = self.arm.servo
        ee_x, ee_v = servo.x_m, servo.vx_mps
        trolley = self.drives.trolley
        if self._align_requested or self.aligns == 0:
            self._align(ee_x, trolley.x_m)
            return
        try:
            self.pendulum.step(dt_s, ee_x, trolley.x_m, ee_v_mps=ee_v, trolley_v_mps=trolley.v_mps)
        except ValueError as exc:
            # An input jump the contact cannot absorb (e.g. a teleported end-effector): start again.
            self.divergences += 1
            self.event("warning", f"plant diverged ({exc}); re-aligning")
            self._align(ee_x, trolley.x_m)

    def _align(self, ee_x: float, trolley_x: float) -> None:
        self.pendulum.align(ee_x, trolley_x)
        self._align_requested = False
        self.aligns += 1
        self.event("info", "plant aligned", ee_x_m=ee_x, trolley_x_m=trolley_x)

    # --- inputs -------------------------------------------------------------------------------
    def _poll_setpoints(self) -> None:
        for key, layout, pending, dead_ns in (("arm", ARM_SETPOINT, self._arm_pending, self.arm.dead_time_ns),
                                              ("drive", DRIVE_SETPOINT, self._drive_pending,
                                               self.drives.dead_time_ns)):
            sub = self._subs[key]
            while (sample := sub.try_recv()) is not None:
                try:
                    values = layout.unpack(sample.payload.to_bytes())
                except ValueError:
                    self.bad_samples += 1
                    continue
                pending.push(values[0] + dead_ns, values[1:])
                if key == "arm":
                    self.arm_setpoints += 1
                else:
                    self.drive_setpoints += 1
                    self.drive_moves += any(values[1:])

    def _poll_schedules(self, now_ns: int) -> None:
        if self._wake_r is not None:
            try:
                while os.read(self._wake_r, 4096):
                    pass
            except BlockingIOError:
                pass
        inbox = self._schedule_inbox
        while inbox:
            device, values = inbox.popleft()
            if values is None:
                self.bad_samples += 1
                continue
            _, stream, next_ns, period_ns = values
            if next_ns == 0:
                self._reads.pop((device, stream), None)        # the device no longer reads this stream
            elif abs(next_ns - now_ns) > SCHEDULE_WINDOW_NS or not (
                    period_ns == 0 or self._step_ns <= period_ns <= SCHEDULE_WINDOW_NS):
                self.bad_samples += 1
            else:
                self._reads[(device, stream)] = [next_ns, period_ns]
                self.schedules_received += 1

    def _reads_due(self, now_ns: int) -> bool:
        """True if a device reads within the lead from now (then a measurement goes out); each read served
        moves to its next one (a periodic reader's) or is forgotten (a single read)."""
        due_by = now_ns + self._lead_ns
        due = False
        for key, read in list(self._reads.items()):
            next_ns, period_ns = read
            if next_ns > due_by:
                continue
            due = True
            if period_ns == 0:
                del self._reads[key]
            else:
                read[0] = next_ns + period_ns * ((due_by - next_ns) // period_ns + 1)
        return due

    def _poll_configs(self) -> None:
        for key, model in (("iiwa_config", self.arm), ("crane_config", self.drives)):
            sub = self._subs[key]
            while (sample := sub.try_recv()) is not None:
                try:
                    config = decode_json_object(bytes(sample.payload.to_bytes()), key)
                    # a new device instance brings its start state, unless it already sent set-points
                    # (its first config was lost while this world came up: keep the motion)
                    commanded = self.arm_setpoints if key == "iiwa_config" else self.drive_moves
                    new_instance = config.get("instance") != model.instance and commanded == 0
                    model.configure(config, reset=new_instance)
                    model.instance = config.get("instance")
                except (ValueError, TypeError, KeyError) as exc:
                    self.rejected_configs += 1
                    self.event("warning", f"rejected {key}: {clip(str(exc))}")
                    continue
                if new_instance:
                    self.event("info", f"{key.split('_')[0]} instance {config['instance']}: its start state "
                               "taken, payload re-aligned")
                    self._align_requested = True

    def _poll_control(self) -> None:
        while True:
            sample = self._subs["control"].try_recv()
            if sample is None:
                return
            try:
                command = decode_json_object(bytes(sample.payload.to_bytes()), "control command")
                if set(command) - {"align"} or not isinstance(command.get("align", False), bool):
                    raise ValueError('expected {"align": true}')
            except ValueError as exc:
                self.rejected_controls += 1
                self.event("warning", f"rejected control command: {clip(str(exc))}")
                continue
            if command.get("align"):
                self._align_requested = True

    # --- outputs ------------------------------------------------------------------------------
    def _publish_measurements(self) -> None:
        servo = self.arm.servo
        p, v, r, tgt = servo.position_m, servo.velocity_mps, servo.rotation, servo.target_position_m
        values = [float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2]),
                  *(float(x) for x in r.ravel()), float(tgt[0]), float(tgt[1]), float(tgt[2]),
                  self.pendulum.force_N, 0.0, 0.0]
        for d in self.drives.drives:
            values += [d.cmd_mps, d.setpoint_mps, d.v_mps, d.x_m]
        values.append(int(self.drives.instance or 0))
        self._pubs["measurement"].put(WORLD_MEASUREMENT.pack(self.t_ns, *values))
        self.measurements_sent += 1
        # every force the devices are sent is recorded, with the same stamp: a state datagram's force
        # can be traced to its world sample (bench/_force_to_crane.py)
        self._record_force()

    def _record_force(self) -> None:
        if self._pubs and self.t_ns != self._last_force_ns:     # (one sample per world time)
            self._last_force_ns = self.t_ns
            self._batches_by_name["force"].add(self.t_ns, CONTACT_FORCE.pack(self.t_ns, self.pendulum.force_N, 0.0, 0.0))

    def _publish_telemetry(self) -> None:
        p, t = self.pendulum, self.t_ns
        ee = self.arm.servo.position_m
        d = self.drives
        b = self._batches_by_name
        b["truth"].add(t, PLANT_TRUTH.pack(
            t, p.payload_x_m, d.hoist.x_m - p.payload_drop_m, p.theta_rad, p.omega_radps,
            p.trolley_x_m, p.ee_x_m, 1 if p.in_contact else 0))
        b["ee"].add(t, EE_POSITION.pack(t, float(ee[0]), float(ee[1]), float(ee[2])))
        b["trolley"].add(t, TROLLEY_POSITION.pack(t, d.trolley.x_m, d.bridge.x_m, d.hoist.x_m))

    def _warn_ignored_faults(self, faults: FaultSettings) -> None:
        ignored = sorted(k for k in faults.active if k in _NOT_APPLICABLE_FAULTS)
        if ignored:
            self.event("warning", f"faults {ignored} do not apply to the world (no wire, true force); ignored")


#: the plant emulator of earlier versions is the world
PlantEmulator = WorldEmulator


# --- command line ------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG_PATH,
                        help="world TOML (default: the packaged plant.toml)")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="bench name (Zenoh key prefix)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="backplane base port")
    parser.add_argument("--router", default=None, help="zenohd endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--mass-kg", type=float, default=None, help="payload mass (kg)")
    parser.add_argument("--rope-m", type=float, default=None, help="rope length (m)")
    parser.add_argument("--contact", choices=CONTACT_MODES, default=None, help="contact mode")
    parser.add_argument("--contact-stiffness", type=float, default=None, metavar="N_PER_M",
                        help="penalty contact stiffness (N/m)")
    parser.add_argument("--contact-damping", type=float, default=None, metavar="NS_PER_M",
                        help="penalty contact damping (N s/m)")
    parser.add_argument("--tick-s", type=float, default=None, help="integration step (s), <= 0.001")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: a new one per run, in the status)")
    parser.add_argument("--duration-s", type=float, default=None, help="exit after this long (tests)")
    add_fault_arguments(parser)


def config_from_args(args: argparse.Namespace) -> PlantConfig:
    config = PlantConfig.from_toml(args.config)
    overrides = {"mass_kg": args.mass_kg, "rope_m": args.rope_m, "contact": args.contact,
                 "contact_stiffness_N_per_m": args.contact_stiffness,
                 "contact_damping_Ns_per_m": args.contact_damping}
    pendulum = replace(config.pendulum, **{k: v for k, v in overrides.items() if v is not None})
    emulator = config.emulator if args.tick_s is None else replace(config.emulator, tick_s=args.tick_s)
    return PlantConfig(pendulum, emulator)


def build_from_args(args: argparse.Namespace) -> WorldEmulator:
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    return WorldEmulator(backplane, config_from_args(args), faults_from_args(args), seed=args.seed)


def run(args: argparse.Namespace) -> int:
    emulator = build_from_args(args)
    emulator.install_signal_handlers()
    return emulator.run(duration_s=args.duration_s)


def main(argv: list[str] | None = None, prog: str = "python -m rcbench.emulators.world") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    add_arguments(parser)
    return process_main(argv, parser, run, "world")


if __name__ == "__main__":
    raise SystemExit(main())
