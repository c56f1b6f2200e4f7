"""KUKA LBR iiwa emulator: the Sunrise "Cartesian motion with feedback" application (design.md §2.2, §2.1).

What it does, as the robot application would:

* binds the robot address (default ``127.0.0.1:30002``), starts at :data:`HOME_POSE` and streams a
  216-byte state datagram to the PC address (default ``127.0.0.1:30008``) every state period
  (profile ``stock``: sleeps 36 ms after each datagram, like the published application, so the period
  is 36 ms plus up to a tick; ``fast``: a fixed 4 ms rate, a modified application);
* servos the flange towards the latest command it executed: a first-order lag (DirectServo tau = 20 ms,
  SmartServo 2.5 ms: half the minimum trajectory execution time, the first-order lag with the same mean
  delay) after the servo's dead time, with Cartesian speed and acceleration limits (and braking so that
  the acceleration limit never makes it overshoot);
* is as unforgiving as the robot (issue 9.2): the application copies any 48-byte datagram into the
  servo's destination, so a far pose is **executed** at the servo's limits -- and recorded as a
  ``hazard`` event (``kind = "hazard"``, the step size) when the step from the previous destination
  exceeds what the harness's limits allow (``hazard_step_mm`` / ``hazard_step_rad``); a non-finite or
  unreachable pose (inverse kinematics fails or needs joints beyond their limits) **ends the
  application**, as the exception handler of the robot's loop does: the arm holds, state stops, an
  event says why, exit code 4.  Only datagrams of another length are ignored (and counted);
* after ``no_command_timeout_s`` (10 s) without a datagram (the application's socket receive timeout:
  any datagram resets it, of any length, valid or not, from anyone), counted from the start too, stops
  and exits with code 3 (an event says why).

The kinematics are the robot's as configured on the robot: ``robot_model`` (iiwa14_r820 | iiwa7_r800)
and its media flange (``flange`` or ``flange_offset_mm``), the same options as the harness's.  The
application holds the Cartesian home in *its* flange frame (media flange included), so an emulator with
a 35 mm media flange reports other joint angles for the same pose, and a harness configured without the
flange refuses to command it (its connect-time kinematics check).  The application servos its flange
frame, so a tool on the robot does not change what it streams: the emulator has no tool option.

Joint positions come from the inverse kinematics of the servoed pose (arm angle fixed, seeded with the
previous solution).  External joint torques are ``J(q)ᵀ·w`` where ``w`` is the wrench the plant's
contact force puts on the robot (:func:`wrench_from_scheme_force`).  The reported wrench is estimated
back from those torques after Gaussian noise and bias per joint, through the pseudo-inverse of ``Jᵀ``,
as the robot does; then the ``force_*`` faults act on its x component (the scheme's axis), in the
scheme's sign (``--force-bias-n 5`` makes the harness read F 5 N higher).  Measured joint torques are a
point-mass gravity model plus the noisy external torques — a plausible number, not the robot's
dynamics; nothing in rcbench relies on them.

Backplane: flange position on ``Keys.ee_position`` every tick (1 ms), the contact force read from
``Keys.contact_force`` (ring buffer of the latest sample), wire telemetry for every datagram received
(``Keys.wire_rx("iiwa")``, verdict = :class:`CommandVerdict`; ``ident`` = the command port) and sent
(``Keys.wire_tx("iiwa")``; ``ident`` = the state port; verdict 1 = dropped by injected loss), and the
truth (:data:`IIWA_TRUTH`) every 4 ms and in every tick that sends a state.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.controllers import kinematics as kin
from rcbench.tomlfile import ConfigError, no_unknown, read_toml
from rcbench.validate import check_ipv4
from rcbench.emulators.base import Emulator, process_main
from rcbench.emulators.faults import FaultSettings, ForceFaults, WireFaults, add_fault_arguments, faults_from_args
from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped
from rcbench.protocols.backplane import (ARM_SETPOINT, WIRE_EVENT, WORLD_MEASUREMENT, BackplaneConfig,
                                         DEFAULT_BASE_PORT, DEFAULT_BENCH, SampleScheduler, payload_digest,
                                         split_world_measurement)
from rcbench.protocols.iiwa import (COMMAND_PORT, DIRECTSERVO_MIN_TRAJECTORY_S, FAST_STATE_PERIOD_S,
                                    HOME_POSE, IIWA_TRUTH, NO_COMMAND_TIMEOUT_S, SMARTSERVO_MIN_TRAJECTORY_S,
                                    STATE_PORT, STOCK_STATE_PERIOD_S, CommandVerdict, IiwaDecodeError, IiwaState,
                                    decode_command, encode_state, scheme_force_from_wrench,
                                    wrench_from_scheme_force)

DEFAULT_CONFIG_PATH = Path(__file__).with_name("iiwa.toml")
EXIT_NO_COMMAND = 3
EXIT_APPLICATION_ERROR = 4      #: a non-finite or unreachable destination ended the application

STATE_PERIOD_BY_PROFILE_S = {"stock": STOCK_STATE_PERIOD_S, "fast": FAST_STATE_PERIOD_S}
#: the servo's dead time: a destination acts this long after its datagram arrived (it also covers the
#: hop to the world process and its wake period, so that hop does not change the motion)
SERVO_DEAD_TIME_BY_MODE_S = {"directservo": 0.005, "smartservo": 0.002}
#: dead time plus a first-order lag with the same mean delay as a linear move over the minimum
#: execution time (half of it)
SERVO_TAU_BY_MODE_S = {"directservo": DIRECTSERVO_MIN_TRAJECTORY_S / 2 - SERVO_DEAD_TIME_BY_MODE_S["directservo"],
                       "smartservo": SMARTSERVO_MIN_TRAJECTORY_S / 2 - SERVO_DEAD_TIME_BY_MODE_S["smartservo"]}
#: how often the iiwa tells the world its servo parameters (it also does at start)
CONFIG_PERIOD_S = 0.5
#: a measurement is extrapolated with its velocity for at most this long (then held)
MAX_EXTRAPOLATION_S = 0.02
#: a state due with a measurement older than this (the application was paused past its read: the world
#: sent that read's measurement long ago) waits FRESH_READ_NS for one asked for now -- the real robot reads
#: its sensors when it builds the state, however late.  (A read on time sees one 2 ms old.)
STALE_MEASUREMENT_NS = 10_000_000
FRESH_READ_NS = 3_000_000
#: ... unless the world has been silent this long (stopped, gone): then waiting would only slow the states
WORLD_SILENT_NS = 1_000_000_000
#: SAMPLE_SCHEDULE streams: the states' reads, and the one fresh read a late state asks for
READ_STREAM_STATES, READ_STREAM_FRESH = 0, 1
#: a command this close to the last one checked by the inverse kinematics needs no new check (the
#: reach is checked on every one): the IK costs ~0.35 ms, too much for every 4 ms command
IK_RECHECK_M = 0.005
IK_RECHECK_RAD = 0.02

#: point-mass model (kg) of links 1..7 of the iiwa 14, each at the middle of its segment
LINK_MASSES_KG = (3.95, 4.50, 2.45, 2.61, 3.41, 3.39, 0.35)
GRAVITY_MPS2 = 9.81

#: rejections logged as events individually, per verdict; the rest only in the counters
_REJECTION_EVENTS_PER_VERDICT = 5
#: datagrams read per tick at most; a tick that stops there has not drained its input and does not
#: judge the no-command timeout (unless that went on for _MAX_UNDRAINED_TICKS ticks: a flood)
_MAX_DATAGRAMS_PER_TICK = 256
_MAX_UNDRAINED_TICKS = 100


# --- configuration ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class IiwaConfig:
    bind: str = "127.0.0.1"
    command_port: int = COMMAND_PORT
    pc_address: str = "127.0.0.1"
    state_port: int = STATE_PORT
    profile: str = "stock"
    state_period_s: float | None = None      # None: the profile's
    servo: str = "directservo"
    servo_tau_s: float | None = None         # None: the servo mode's
    servo_dead_time_s: float | None = None   # None: the servo mode's
    max_speed_mps: float = 0.5
    max_accel_mps2: float = 5.0
    max_angular_speed_radps: float = 1.0
    elbow_angle_rad: float = 0.0
    robot_model: str = kin.DEFAULT_ROBOT_MODEL
    flange: str | None = None                # a kinematics.FLANGES key (None: none) ...
    flange_offset_mm: float | None = None    # ... or the media flange's offset given explicitly
    hazard_step_mm: float = 5.0
    hazard_step_rad: float = 0.05
    no_command_timeout_s: float = NO_COMMAND_TIMEOUT_S
    joint_torque_noise_Nm: float = 0.3
    joint_torque_bias_Nm: float | tuple[float, ...] = 0.0
    tick_s: float = 0.001
    seed: int | None = None          # None: a new one per run (published in the status)
    faults: FaultSettings = field(default_factory=FaultSettings)

    def __post_init__(self) -> None:
        for name in ("bind", "pc_address"):
            check_ipv4(f"iiwa config {name}", getattr(self, name))
        for name in ("command_port", "state_port"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not (1 <= value <= 65535):
                raise ValueError(f"iiwa config {name}: a UDP port 1..65535, got {value!r}")
        if self.profile not in STATE_PERIOD_BY_PROFILE_S:
            raise ValueError(f"iiwa config profile: one of {sorted(STATE_PERIOD_BY_PROFILE_S)}, got {self.profile!r}")
        if self.servo not in SERVO_TAU_BY_MODE_S:
            raise ValueError(f"iiwa config servo: one of {sorted(SERVO_TAU_BY_MODE_S)}, got {self.servo!r}")
        positive = ("max_speed_mps", "max_accel_mps2", "max_angular_speed_radps", "hazard_step_mm",
                    "hazard_step_rad", "no_command_timeout_s", "tick_s")
        optional_positive = ("state_period_s", "servo_tau_s", "servo_dead_time_s")
        for name in positive + optional_positive:
            value = getattr(self, name)
            if value is None and name in optional_positive:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"iiwa config {name}: a finite number > 0, got {value!r}")
        for name in ("elbow_angle_rad",):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"iiwa config {name}: a finite number, got {value!r}")
        noise = self.joint_torque_noise_Nm
        if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not math.isfinite(noise) or noise < 0:
            raise ValueError(f"iiwa config joint_torque_noise_Nm: a finite number >= 0, got {noise!r}")
        self.bias_vector_Nm()  # validates
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)):
            raise ValueError(f"iiwa config seed: an integer, got {self.seed!r}")
        if not isinstance(self.faults, FaultSettings):
            raise ValueError("iiwa config faults: a FaultSettings")
        self.kinematics  # validates robot_model, flange, flange_offset_mm

    @property
    def kinematics(self) -> kin.Kinematics:
        """The robot's kinematics as configured on the robot (model and media flange)."""
        try:
            return kin.make_kinematics(self.robot_model, self.flange, self.flange_offset_mm)
        except ValueError as exc:
            raise ValueError(f"iiwa config: {exc}") from None

    @property
    def resolved_state_period_s(self) -> float:
        return self.state_period_s if self.state_period_s is not None else STATE_PERIOD_BY_PROFILE_S[self.profile]

    @property
    def resolved_servo_tau_s(self) -> float:
        return self.servo_tau_s if self.servo_tau_s is not None else SERVO_TAU_BY_MODE_S[self.servo]

    @property
    def resolved_servo_dead_time_s(self) -> float:
        return self.servo_dead_time_s if self.servo_dead_time_s is not None else SERVO_DEAD_TIME_BY_MODE_S[self.servo]

    def world_arm_config(self, instance: int) -> dict[str, Any]:
        """What the world needs to move this arm (sent on :meth:`Keys.device_config`)."""
        return {"instance": instance, "home": [*HOME_POSE.position_m, *HOME_POSE.abc_rad], "servo_tau_s": self.resolved_servo_tau_s,
                "dead_time_s": self.resolved_servo_dead_time_s, "max_speed_mps": self.max_speed_mps,
                "max_accel_mps2": self.max_accel_mps2, "max_angular_speed_radps": self.max_angular_speed_radps}

    def bias_vector_Nm(self) -> np.ndarray:
        bias = self.joint_torque_bias_Nm
        values = [bias] * 7 if isinstance(bias, (int, float)) and not isinstance(bias, bool) else list(bias)
        if len(values) != 7 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                       for v in values):
            raise ValueError(f"iiwa config joint_torque_bias_Nm: a finite number or a list of 7, got {bias!r}")
        return np.array(values, dtype=float)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> "IiwaConfig":
        try:
            no_unknown(data, {f.name for f in fields(cls)}, "")
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
        values = dict(data)
        if "faults" in values:
            if not isinstance(values["faults"], dict):
                raise ValueError(f"{source}: [faults] must be a table")
            try:
                values["faults"] = FaultSettings().updated(values["faults"])
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{source}: {exc}") from None
        if isinstance(values.get("joint_torque_bias_Nm"), list):
            values["joint_torque_bias_Nm"] = tuple(values["joint_torque_bias_Nm"])
        try:
            return cls(**values)
        except (ValueError, TypeError, OverflowError) as exc:     # (OverflowError: a 400-digit integer)
            raise ConfigError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path = DEFAULT_CONFIG_PATH) -> "IiwaConfig":
        path = Path(path)
        return cls.from_dict(read_toml(path), str(path))


# --- servo dynamics (pure, unit-testable) -----------------------------------------------------------

#: closer than this to its target, and slower than this, the servo is at rest on it (the lag's tail)
SETTLED_M = 1e-9
SETTLED_MPS = 1e-9


class CartesianServo:
    """First-order lag of the flange towards a target pose, with speed/acceleration limits.

    Position: v_des = e·(1 − exp(−dt/tau))/dt (the exact first-order step), capped at ``max_speed`` and
    at |v_target| + the braking speed (≈ sqrt(2·a_max·|e|), exact for steps of dt), then the change of
    velocity capped at ``a_max·dt``.  The braking cap keeps the acceleration limit from overshooting a
    step; ``v_target``, the speed of the target estimated from its updates (zero once they stop coming
    or stop changing), keeps the cap from slowing down the tracking of a moving target.
    Orientation: the same lag on the rotation vector of the error, capped at ``max_angular_speed``.
    """

    #: target updates further apart than this say nothing about its velocity (s)
    MAX_TARGET_INTERVAL_S = 0.05

    def __init__(self, position_m: np.ndarray, rotation: np.ndarray, tau_s: float, max_speed_mps: float,
                 max_accel_mps2: float, max_angular_speed_radps: float) -> None:
        # position, velocity and target as plain floats: this runs at 1 kHz in the world, and numpy's
        # per-call overhead on 3-vectors would cost ten times the arithmetic
        self._p = [float(v) for v in position_m]
        self._v = [0.0, 0.0, 0.0]
        self._target = list(self._p)
        self._target_v = [0.0, 0.0, 0.0]
        self.rotation = np.array(rotation, dtype=float)
        self.target_rotation = self.rotation.copy()
        self._rotation_settled = True
        self._target_rotation_given: np.ndarray | None = None
        self.tau_s = tau_s
        self.max_speed_mps = max_speed_mps
        self.max_accel_mps2 = max_accel_mps2
        self.max_angular_speed_radps = max_angular_speed_radps
        self.time_s = 0.0                 # servo clock, advanced by step()
        self._target_time_s: float | None = None
        self._target_interval_s = 0.0

    # numpy views of the state (read by the emulators, the recording and the tests)
    @property
    def position_m(self) -> np.ndarray:
        return np.array(self._p)

    @position_m.setter
    def position_m(self, value) -> None:
        self._p = [float(v) for v in value]

    @property
    def velocity_mps(self) -> np.ndarray:
        return np.array(self._v)

    @velocity_mps.setter
    def velocity_mps(self, value) -> None:
        self._v = [float(v) for v in value]

    @property
    def target_position_m(self) -> np.ndarray:
        return np.array(self._target)

    @property
    def target_velocity_mps(self) -> np.ndarray:
        return np.array(self._target_v)

    @property
    def x_m(self) -> float:
        return self._p[0]

    @property
    def vx_mps(self) -> float:
        return self._v[0]

    def set_target(self, position_m: np.ndarray, rotation: np.ndarray) -> None:
        """The new target pose.  ``rotation`` is taken as given: pass a new matrix for a new orientation,
        never the previous one changed in place (the same object is read as the same orientation)."""
        position = [float(v) for v in position_m]
        if self._target_time_s is not None:
            interval = self.time_s - self._target_time_s
            if 0.0 < interval <= self.MAX_TARGET_INTERVAL_S:
                self._target_v = [(a - b) / interval for a, b in zip(position, self._target)]
                self._target_interval_s = interval
            elif interval > 0.0:
                self._target_v = [0.0, 0.0, 0.0]
        self._target_time_s = self.time_s
        self._target = position
        # the same matrix object as last time is the same orientation (callers pass a cached matrix and
        # never change it in place): the comparison is skipped at 250 set-points a second
        if rotation is not self._target_rotation_given:
            self._target_rotation_given = rotation
            if not np.array_equal(rotation, self.target_rotation):
                self.target_rotation = np.array(rotation, dtype=float)
                self._rotation_settled = False

    def hold(self) -> None:
        """Stop where it is (target := current pose, velocity := 0)."""
        self.set_target(self._p, self.rotation)
        self._v = [0.0, 0.0, 0.0]
        self._target_v = [0.0, 0.0, 0.0]

    def step(self, dt_s: float) -> None:
        if dt_s <= 0.0:
            return
        self.time_s += dt_s
        if self._target_time_s is not None and \
                self.time_s - self._target_time_s > 1.5 * max(self._target_interval_s, dt_s):
            self._target_v = [0.0, 0.0, 0.0]     # updates stopped: the target stands still
        self._step_position(dt_s)
        if not self._rotation_settled:
            self._step_rotation(dt_s)

    def _step_position(self, dt_s: float) -> None:
        p, v, t = self._p, self._v, self._target
        ex, ey, ez = t[0] - p[0], t[1] - p[1], t[2] - p[2]
        if abs(ex) + abs(ey) + abs(ez) < SETTLED_M and abs(v[0]) + abs(v[1]) + abs(v[2]) < SETTLED_MPS:
            self._p, self._v = list(t), [0.0, 0.0, 0.0]     # at rest on the target (to a nanometre)
            return
        gain = (1.0 - math.exp(-dt_s / self.tau_s)) / dt_s
        distance = math.sqrt(ex * ex + ey * ey + ez * ez)
        vx, vy, vz = ex * gain, ey * gain, ez * gain
        speed = distance * gain
        # the highest speed from which braking at a_max (per step of dt) stops within ``distance``
        a_dt = self.max_accel_mps2 * dt_s
        braking = a_dt * (math.sqrt(0.25 + 2.0 * distance / (a_dt * dt_s)) - 0.5)
        tv = self._target_v
        cap = min(self.max_speed_mps, math.sqrt(tv[0] * tv[0] + tv[1] * tv[1] + tv[2] * tv[2]) + braking)
        if speed > cap:
            scale = cap / speed
            vx, vy, vz = vx * scale, vy * scale, vz * scale
        dvx, dvy, dvz = vx - v[0], vy - v[1], vz - v[2]
        dv_norm = math.sqrt(dvx * dvx + dvy * dvy + dvz * dvz)
        if dv_norm > a_dt:
            scale = a_dt / dv_norm
            dvx, dvy, dvz = dvx * scale, dvy * scale, dvz * scale
        self._v = v = [v[0] + dvx, v[1] + dvy, v[2] + dvz]
        self._p = [p[0] + v[0] * dt_s, p[1] + v[1] * dt_s, p[2] + v[2] * dt_s]

    def _step_rotation(self, dt_s: float) -> None:
        err_rot = kin.rotation_log(self.rotation.T @ self.target_rotation)   # body frame
        angle = float(np.linalg.norm(err_rot))
        if angle > 1e-12:
            gain = (1.0 - math.exp(-dt_s / self.tau_s)) / dt_s
            step_angle = min(angle * gain * dt_s, self.max_angular_speed_radps * dt_s, angle)
            self.rotation = self.rotation @ kin.rot_axis(err_rot / angle, step_angle)
        else:
            self._rotation_settled = True


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (``np.cross`` costs ~20 µs per call on small arrays)."""
    return np.column_stack((a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))


def jacobian_and_gravity(q: np.ndarray, kinematics: kin.Kinematics = kin.DEFAULT_KINEMATICS
                         ) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Kinematics.jacobian` and :func:`gravity_torques_Nm` of ``q`` from one pass over the
    joint frames: what a state datagram needs, at a tenth of their separate cost."""
    axes, points, flange, _ = kinematics._joint_frames(q)
    axes_arr, points_arr = np.array(axes), np.array(points)
    jac = np.empty((6, 7))
    jac[0:3] = _cross(axes_arr, flange - points_arr).T
    jac[3:6] = axes_arr.T
    return jac, _gravity_from_frames(axes_arr, points_arr, flange)


def gravity_torques_Nm(q: np.ndarray, kinematics: kin.Kinematics = kin.DEFAULT_KINEMATICS) -> np.ndarray:
    """Joint torques (Nm) that hold the point-mass model of the links against gravity."""
    axes, points, flange, _ = kinematics._joint_frames(q)
    return _gravity_from_frames(np.array(axes), np.array(points), flange)


def _gravity_from_frames(axes_arr: np.ndarray, points_arr: np.ndarray, flange: np.ndarray) -> np.ndarray:
    ends = np.vstack([points_arr[1:], flange])
    masses = np.array(LINK_MASSES_KG)
    moments = masses[:, None] * (points_arr + ends) / 2.0          # m_i * com_i
    # joint j carries links j..7: sum_i (com_i - p_j) x m_i g = (sum m_i com_i - M_j p_j) x g
    suffix_moment = np.cumsum(moments[::-1], axis=0)[::-1]
    suffix_mass = np.cumsum(masses[::-1])[::-1]
    lever = suffix_moment - suffix_mass[:, None] * points_arr
    gravity_torque = np.einsum("ij,ij->i", axes_arr, _cross(lever, np.array([[0.0, 0.0, -GRAVITY_MPS2]])))
    return -gravity_torque


def external_torques_Nm(jac: np.ndarray, scheme_force_N: np.ndarray) -> np.ndarray:
    """External joint torques (Nm) = Jᵀ·w, w the wrench ON the robot of a contact force ``scheme_force_N``
    (N, world xyz, scheme sign: what the robot applies to the payload) acting at the flange."""
    wrench = np.zeros(6)
    wrench[0:3] = wrench_from_scheme_force(np.asarray(scheme_force_N, dtype=float))
    return jac.T @ wrench


def estimate_wrench(jac: np.ndarray, ext_torque_Nm: np.ndarray) -> np.ndarray:
    """The robot's wrench estimate (Fx..Tz, world, ON the robot): least squares through pinv(Jᵀ)."""
    return np.linalg.lstsq(jac.T, np.asarray(ext_torque_Nm, dtype=float), rcond=None)[0]


# --- the emulator -----------------------------------------------------------------------------------

class IiwaEmulator(Emulator):
    """The robot application's protocol: UDP commands in, state datagrams out; the arm moves in the world.

    Event-driven: the loop wakes when a command datagram arrives or a deadline is due (the next state
    datagram, a fault-delayed datagram, the no-command timeout, the config to the world).  A drained
    burst of valid commands becomes one set-point to the world (the latest, stamped with its arrival);
    a state datagram is built from the world's latest arm measurement, extrapolated to now.
    """

    name = "iiwa"

    def __init__(self, backplane: BackplaneConfig, config: IiwaConfig | None = None) -> None:
        config = config or IiwaConfig()
        super().__init__(backplane, faults=config.faults, tick_s=config.tick_s, seed=config.seed)
        self.config = config
        self.state_period_s = config.resolved_state_period_s
        self._state_period_ns = int(round(self.state_period_s * 1e9))
        self.noise_rng = np.random.default_rng(self.seed)
        self.bias_Nm = config.bias_vector_Nm()
        self.kinematics = config.kinematics
        home_p = np.array(HOME_POSE.position_m)
        home_r = kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)
        # the application holds the Cartesian home in its own flange frame (media flange included)
        self.q = self.kinematics.inverse((home_p, home_r), kin.DEFAULT_SEED, config.elbow_angle_rad)
        # the world's latest arm measurement (home at rest until the first arrives)
        self.meas_t_ns: int | None = None
        self.meas_position_m = home_p.copy()
        self.meas_velocity_mps = np.zeros(3)
        self.meas_rotation = home_r.copy()
        self.meas_target_m = home_p.copy()
        self._checked_pose: tuple[np.ndarray, np.ndarray] = (home_p.copy(), home_r.copy())   # IK-verified
        # the servo's destination (the last executed command; home at start): steps are judged from it
        self._destination: tuple[np.ndarray, np.ndarray] | None = None
        self.rx_faults: WireFaults[tuple[bytes, tuple[str, int]]] = WireFaults(self.rng)
        self.tx_faults: WireFaults[bytes] = WireFaults(self.rng)
        self.force_faults = ForceFaults(self.rng)
        self.sock: socket.socket | None = None
        self._meas_sub = None
        self._setpoint_pub = self._config_pub = self._truth_pub = self._rx_pub = self._tx_pub = None
        self._reads: SampleScheduler | None = None       # tells the world when the next state reads it
        #: when the state now waiting for a fresh measurement was due (None: none waits; the fast grid)
        self._deferred_due_ns: int | None = None
        self._pending_setpoint: tuple | None = None
        self._last_abc: tuple | None = None
        self._last_rotation = home_r
        # scheme-sign contact force from the world (N, world xyz) and what was last reported
        self.contact_force_N = np.zeros(3)
        self.reported_force_x_N = 0.0
        self.last_wrench = np.zeros(6)
        self.instance = 0
        self.start_ns: int | None = None
        self.last_tick_ns: int | None = None
        self.last_valid_ns: int | None = None
        self.last_datagram_ns: int | None = None    # the no-command timeout counts from this (or the start)
        self.next_state_ns = 0
        self._next_config_ns = 0
        self.client: tuple[str, int] | None = None
        self.stopped = False
        self.counts = {v.name.lower(): 0 for v in CommandVerdict}
        self.rx_datagrams = 0
        self.tx_states = 0
        self.setpoints_sent = 0
        self.socket_errors = 0
        self.ik_failures = 0
        self.stale_reads = 0                # states that waited for a fresh measurement (after a pause)
        self.ik_checks = 0
        self._last_step_mm = self._last_step_rad = 0.0
        self.hazards = 0                 # executed steps beyond hazard_step_mm / hazard_step_rad
        self.largest_step_mm = 0.0
        self.end_reason: str | None = None    # why the application ended (non-finite, unreachable)
        self.bad_force_samples = 0       # arm measurements rejected (length, non-finite)
        self._undrained_ticks = 0

    # --- lifecycle ------------------------------------------------------------------------------
    def setup(self) -> None:
        import zenoh

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # room for a burst of commands between two wakes (the kernel caps it at net.core.rmem_max)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            sock.bind((self.config.bind, self.config.command_port))
        except OSError as exc:
            sock.close()
            raise OSError(f"iiwa: cannot bind {self.config.bind}:{self.config.command_port}: {exc}") from exc
        sock.setblocking(False)
        enable_kernel_timestamps(sock)
        self.sock = sock
        s = self.session
        self.instance = time.monotonic_ns()
        self._meas_sub = s.declare_subscriber(self.keys.world_measurement, zenoh.handlers.RingChannel(1))
        self._setpoint_pub = s.declare_publisher(self.keys.arm_setpoint, express=True)
        self._config_pub = s.declare_publisher(self.keys.device_config(self.name))
        self._reads = SampleScheduler(s.declare_publisher(self.keys.sample_schedule(self.name), express=True))
        # telemetry for the recording, in batches (one put per batch): wire events, and the truth with each
        # state (the recorder stores each sample as a message of its own)
        self._truth_pub = self.batch(s.declare_publisher(self.keys.truth(self.name)))
        self._rx_pub = self.batch(s.declare_publisher(self.keys.wire_rx(self.name)))
        self._tx_pub = self.batch(s.declare_publisher(self.keys.wire_tx(self.name)))
        self._publish_config()
        self.event("info", "iiwa application started at the home pose",
                   bind=f"{self.config.bind}:{self.config.command_port}",
                   pc=f"{self.config.pc_address}:{self.config.state_port}",
                   state_period_s=self.state_period_s, servo=self.config.servo,
                   servo_tau_s=self.config.resolved_servo_tau_s,
                   servo_dead_time_s=self.config.resolved_servo_dead_time_s,
                   home_joints_rad=[round(v, 6) for v in self.q])

    def teardown(self) -> None:
        if self._reads is not None:
            self._reads.cancel_all()
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def wait_fds(self) -> list[int]:
        return [] if self.sock is None else [self.sock.fileno()]

    def next_deadline_ns(self, now_ns: int) -> int:
        deadlines = [self.next_state_ns, self._next_config_ns]
        for queue in (self.rx_faults, self.tx_faults):
            due = queue.next_due_ns()
            if due is not None:
                deadlines.append(due)
        if not self.stopped and self.start_ns is not None:
            since = self.last_datagram_ns if self.last_datagram_ns is not None else self.start_ns
            deadlines.append(since + int(self.config.no_command_timeout_s * 1e9) + 1)
        return min(deadlines)

    # --- one wake -------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        if self.start_ns is None:
            self.start_ns = self.last_tick_ns = now_ns
            self.next_state_ns = now_ns
        self.last_tick_ns = now_ns

        drained = self._receive(now_ns)
        self._undrained_ticks = 0 if drained else self._undrained_ticks + 1
        for arrival_ns, (payload, source) in self.rx_faults.due_with_time(now_ns):
            self._handle_command(now_ns, payload, source, arrival_ns)
        self._forward_setpoint()
        if self.stopped:        # the application has ended: no state, no motion (and no more reads)
            if self._reads is not None:
                self._reads.cancel_all()
            return
        if (drained or self._undrained_ticks >= _MAX_UNDRAINED_TICKS) and self._watchdog(now_ns):
            return
        if now_ns >= self.next_state_ns and not self._defer_for_fresh_measurement(now_ns):
            self._queue_state(now_ns)
            due_ns, self._deferred_due_ns = self._deferred_due_ns, None
            if self.config.profile == "stock":
                # the published application sleeps a fixed time after each datagram: from its send
                self.next_state_ns = time.monotonic_ns() + self._state_period_ns
            else:
                # the modified ("fast") application keeps a fixed rate (a state that waited for a fresh
                # measurement does not move it)
                if due_ns is not None:
                    self.next_state_ns = due_ns
                self.next_state_ns += self._state_period_ns
                if now_ns - self.next_state_ns > 10 * self._state_period_ns:
                    self.next_state_ns = now_ns + self._state_period_ns   # far behind: resync
            if self._reads is not None:          # the world sends its measurement just before
                if self.config.profile == "stock":
                    self._reads.one_off(READ_STREAM_STATES, self.next_state_ns)
                else:
                    self._reads.periodic(READ_STREAM_STATES, self.next_state_ns, self._state_period_ns)
        for payload in self.tx_faults.due(now_ns):
            self._send(payload)
        if now_ns >= self._next_config_ns:
            self._publish_config()

    def _receive(self, now_ns: int) -> bool:
        """Read the command socket (at most a wake's share); True if it is now empty."""
        for _ in range(_MAX_DATAGRAMS_PER_TICK):
            try:
                payload, source, arrival_ns = recvfrom_stamped(self.sock, 2048)
            except BlockingIOError:
                return True
            except OSError:
                self.socket_errors += 1
                return True
            self.rx_datagrams += 1
            # faults act from the kernel's arrival stamp, so wire_rx carries arrival + injected delay
            self.rx_faults.submit(arrival_ns, (payload, source), self.faults)
        return False

    def _handle_command(self, now_ns: int, payload: bytes, source: tuple[str, int],
                        arrival_ns: int | None = None) -> None:
        arrival_ns = now_ns if arrival_ns is None else arrival_ns
        # the application's 10 s timeout is its socket's receive timeout: any datagram that arrives resets
        # it, of any length, valid or not, from anyone
        self.last_datagram_ns = now_ns
        verdict, detail = self._execute(payload, arrival_ns)
        self._rx_pub.add(now_ns, WIRE_EVENT.pack(arrival_ns, self.config.command_port, min(len(payload), 65535),
                                                 payload_digest(payload), int(verdict)))
        self.counts[verdict.name.lower()] += 1
        if verdict in (CommandVerdict.NON_FINITE, CommandVerdict.UNREACHABLE):
            self._end_application(now_ns, verdict, detail, source)
            return
        if verdict not in (CommandVerdict.VALID, CommandVerdict.HAZARD_STEP):
            if self.counts[verdict.name.lower()] <= _REJECTION_EVENTS_PER_VERDICT:
                self.event("warning", f"command ignored: {detail}", verdict=verdict.name.lower(),
                           source=f"{source[0]}:{source[1]}", count=self.counts[verdict.name.lower()])
            return
        if verdict is CommandVerdict.HAZARD_STEP:
            # executed, as the robot would: the hazard is recorded, never refused (safety is the harness's)
            self.event("error", f"HAZARD: {detail}", kind="hazard", source=f"{source[0]}:{source[1]}",
                       step_mm=round(self._last_step_mm, 3), step_rad=round(self._last_step_rad, 5),
                       hazard_step_mm=self.config.hazard_step_mm, hazard_step_rad=self.config.hazard_step_rad,
                       count=self.hazards)
        self.last_valid_ns = now_ns
        if self.client is None:
            self.event("info", "first valid command: client connected", source=f"{source[0]}:{source[1]}")
        self.client = source

    def _execute(self, payload: bytes, arrival_ns: int) -> tuple[CommandVerdict, str]:
        """What the application does with one datagram; an executed one becomes the pending set-point.

        As the Sunrise application: a 48-byte datagram is the servo's new destination, whatever it is;
        a non-finite or unreachable one throws in ``setDestination`` (the caller ends the application);
        another length is not a command (ignored).  A step from the previous destination beyond the
        hazard thresholds is executed and reported as HAZARD_STEP."""
        if self.stopped:
            return CommandVerdict.STOPPED, "application stopped"
        try:
            pose = decode_command(payload)
        except IiwaDecodeError as exc:
            verdict = CommandVerdict.WRONG_LENGTH if exc.reason == "length" else CommandVerdict.NON_FINITE
            return verdict, str(exc)
        position = pose.position_m          # a tuple: math.dist on it, not numpy, at 250 commands/s
        abc = pose.abc_rad
        if abc != self._last_abc:           # commands mostly keep their orientation: convert once
            self._last_abc, self._last_rotation = abc, kin.euler_zyx_to_matrix(*abc)
        rotation = self._last_rotation
        checked_p, checked_r = self._checked_pose
        if (math.dist(position, checked_p) > IK_RECHECK_M
                or (checked_r is not rotation and kin.rotation_angle_between(checked_r, rotation) > IK_RECHECK_RAD)):
            self.ik_checks += 1
            try:
                self.kinematics.inverse((position, rotation), self.q, self.config.elbow_angle_rad)
            except kin.KinematicsError as exc:
                return CommandVerdict.UNREACHABLE, f"unreachable destination {pose.as_tuple()}: {exc}"
            self._checked_pose = (position, rotation)
        if self._destination is None:       # the first command: its step is from where the arm is
            previous_p, previous_r = self.measured_position_m(arrival_ns), self.meas_rotation
        else:
            previous_p, previous_r = self._destination
        self._last_step_mm = math.dist(position, previous_p) * 1000.0
        self._last_step_rad = (0.0 if previous_r is rotation else kin.rotation_angle_between(previous_r, rotation))
        self.largest_step_mm = max(self.largest_step_mm, self._last_step_mm)
        self._destination = (position, rotation)
        self._pending_setpoint = (arrival_ns, *pose.position_m, *pose.abc_rad, 0)
        if self._last_step_mm > self.config.hazard_step_mm or self._last_step_rad > self.config.hazard_step_rad:
            self.hazards += 1
            return (CommandVerdict.HAZARD_STEP,
                    f"destination step of {self._last_step_mm:.1f} mm / {self._last_step_rad:.3f} rad executed "
                    f"(beyond {self.config.hazard_step_mm:g} mm / {self.config.hazard_step_rad:g} rad per command)")
        return CommandVerdict.VALID, ""

    def _end_application(self, now_ns: int, verdict: CommandVerdict, detail: str, source: tuple[str, int]) -> None:
        """The robot loop's exception handler: the motion stops, the application ends (restart needed)."""
        self.stopped = True
        self.end_reason = f"{verdict.name.lower()}: {detail}"
        self._hold(now_ns)
        self.event("error", f"application ended: {detail}", reason=verdict.name.lower(),
                   source=f"{source[0]}:{source[1]}", exit_code=EXIT_APPLICATION_ERROR)
        self.request_stop(EXIT_APPLICATION_ERROR)

    def _forward_setpoint(self) -> None:
        if self._pending_setpoint is not None:
            self._setpoint_pub.put(ARM_SETPOINT.pack(*self._pending_setpoint))
            self._pending_setpoint = None
            self.setpoints_sent += 1

    def _hold(self, now_ns: int) -> None:
        """Stop the arm where it is (the application ends, or its path left the workspace)."""
        self._pending_setpoint = None
        self._setpoint_pub.put(ARM_SETPOINT.pack(now_ns, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1))

    def _watchdog(self, now_ns: int) -> bool:
        since_ns = self.last_datagram_ns if self.last_datagram_ns is not None else self.start_ns
        if (now_ns - since_ns) / 1e9 <= self.config.no_command_timeout_s:
            return False
        self.stopped = True
        self._hold(now_ns)
        self.event("warning", f"no datagram for {self.config.no_command_timeout_s:g} s: motion stopped, "
                   "application ends (restart needed)", reason="no_command_timeout",
                   connected=self.client is not None, exit_code=EXIT_NO_COMMAND)
        self.request_stop(EXIT_NO_COMMAND)
        return True

    # --- the world's measurement ---------------------------------------------------------------
    def _read_measurement(self) -> None:
        sample = self._meas_sub.try_recv()
        if sample is None:
            return
        try:
            m, _ = split_world_measurement(WORLD_MEASUREMENT.unpack(bytes(sample.payload.to_bytes())))
        except ValueError as exc:
            # counted; only the first few logged
            self.bad_force_samples += 1
            if self.bad_force_samples <= _REJECTION_EVENTS_PER_VERDICT:
                self.event("warning", f"ignored arm measurement: {exc}", count=self.bad_force_samples)
            return
        self.meas_t_ns = m[0]
        self.meas_position_m = np.array(m[1:4])
        self.meas_velocity_mps = np.array(m[4:7])
        rotation = np.array(m[7:16]).reshape(3, 3)
        if not np.array_equal(rotation, self.meas_rotation):
            self.meas_rotation = rotation
            self._last_abc = None           # the rotation step of the next command is computed again
        self.meas_target_m = np.array(m[16:19])
        self.contact_force_N = np.array(m[19:22])

    def _defer_for_fresh_measurement(self, now_ns: int) -> bool:
        """Read the world for the due state; True (once per state) if what it has is stale: the world is
        asked for a measurement now and the state waits :data:`FRESH_READ_NS` for it."""
        self._read_measurement()
        age_ns = None if self.meas_t_ns is None else now_ns - self.meas_t_ns
        if self._deferred_due_ns is not None or self._reads is None or age_ns is None \
                or not STALE_MEASUREMENT_NS < age_ns <= WORLD_SILENT_NS:
            return False
        self.stale_reads += 1
        self._deferred_due_ns = self.next_state_ns
        self.next_state_ns = now_ns + FRESH_READ_NS
        self._reads.one_off(READ_STREAM_FRESH, self.next_state_ns)
        return True

    def measured_position_m(self, now_ns: int) -> np.ndarray:
        """The flange position at ``now_ns``: the latest measurement, extrapolated with its velocity."""
        if self.meas_t_ns is None:
            return self.meas_position_m
        ahead_s = min(max((now_ns - self.meas_t_ns) / 1e9, 0.0), MAX_EXTRAPOLATION_S)
        position = self.meas_position_m + self.meas_velocity_mps * ahead_s
        if float(np.dot(self.meas_target_m - position, self.meas_velocity_mps)) < 0.0:
            return self.meas_target_m.copy()      # the servo stops on its target: never extrapolate past it
        return position

    def _update_joints(self, position_m: np.ndarray, now_ns: int) -> None:
        try:
            self.q = self.kinematics.inverse((position_m, self.meas_rotation), self.q, self.config.elbow_angle_rad)
        except kin.KinematicsError as exc:
            # the path between two reachable poses left the workspace: stop there (joints kept)
            self.ik_failures += 1
            self._hold(now_ns)
            self.event("warning", f"servo path left the workspace, motion stopped: {exc}")

    def _queue_state(self, now_ns: int) -> None:
        position = self.measured_position_m(now_ns)
        self._update_joints(position, now_ns)
        q = self.q
        jac, gravity_Nm = jacobian_and_gravity(q, self.kinematics)
        ext_torque_measured = external_torques_Nm(jac, self.contact_force_N) + self.bias_Nm
        if self.config.joint_torque_noise_Nm:
            ext_torque_measured = ext_torque_measured + self.noise_rng.normal(0.0, self.config.joint_torque_noise_Nm, 7)
        wrench = estimate_wrench(jac, ext_torque_measured)
        scheme_fx = float(scheme_force_from_wrench(wrench[0]))  # faults act in the scheme's sign
        scheme_fx = self.force_faults.corrupt(scheme_fx, self.state_period_s, self.faults)
        wrench[0] = wrench_from_scheme_force(scheme_fx)
        self.reported_force_x_N = scheme_fx
        self.last_wrench = wrench
        measured_torque = gravity_Nm + ext_torque_measured
        state = IiwaState(tuple(q), tuple(measured_torque), tuple(ext_torque_measured), tuple(wrench))
        payload = encode_state(state)
        dropped_before = self.tx_faults.dropped
        self.tx_faults.submit(now_ns, payload, self.faults)
        verdict = 1 if self.tx_faults.dropped > dropped_before else 0
        self._tx_pub.add(now_ns, WIRE_EVENT.pack(now_ns, self.config.state_port, len(payload),
                                                 payload_digest(payload), verdict))
        self.tx_states += 1
        self._publish_truth(now_ns, position)

    def _send(self, payload: bytes) -> None:
        try:
            self.sock.sendto(payload, (self.config.pc_address, self.config.state_port))
        except OSError:
            self.socket_errors += 1

    def _publish_truth(self, now_ns: int, p: np.ndarray) -> None:
        cmd = self.meas_target_m
        v = self.meas_velocity_mps
        self._truth_pub.add(now_ns, IIWA_TRUTH.pack(
            now_ns, float(cmd[0]), float(cmd[1]), float(cmd[2]), float(p[0]), float(p[1]), float(p[2]),
            float(v[0]), float(v[1]), float(v[2]), float(self.contact_force_N[0]), float(self.reported_force_x_N),
            1 if self.client is not None else 0))

    def _publish_config(self) -> None:
        # often at first (a world that comes up after this application must get it before motion starts)
        self._config_period_s = min(CONFIG_PERIOD_S, 2.0 * getattr(self, "_config_period_s", 0.025))
        self._next_config_ns = time.monotonic_ns() + int(self._config_period_s * 1e9)
        if self._config_pub is not None:
            self._config_pub.put(json.dumps(self.config.world_arm_config(self.instance)))
        if self._reads is not None:
            self._reads.reannounce()

    # --- status ---------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        now = self.last_tick_ns or 0
        since = self.last_datagram_ns if self.last_datagram_ns is not None else self.start_ns
        remaining = None if since is None else max(0.0, self.config.no_command_timeout_s - (now - since) / 1e9)
        return {
            "connected": self.client is not None,
            "client": None if self.client is None else f"{self.client[0]}:{self.client[1]}",
            "stopped": self.stopped,
            "rx_datagrams": self.rx_datagrams,
            "rx_verdicts": dict(self.counts),
            "rx_rejected": sum(v for k, v in self.counts.items() if k != "valid"),
            "rx_dropped_by_fault": self.rx_faults.dropped,
            "tx_states": self.tx_states,
            "tx_dropped_by_fault": self.tx_faults.dropped,
            "setpoints_sent": self.setpoints_sent,
            "force_spikes": self.force_faults.spikes,
            "socket_errors": self.socket_errors,
            "ik_failures": self.ik_failures, "stale_reads": self.stale_reads,
            "ik_checks": self.ik_checks,
            "hazards": self.hazards,
            "largest_step_mm": round(self.largest_step_mm, 3),
            "end_reason": self.end_reason,
            "kinematics": self.kinematics.describe(),
            "bad_force_samples": self.bad_force_samples,
            "watchdog_remaining_s": None if remaining is None else round(remaining, 3),
            "position_m": [round(float(v), 6) for v in self.meas_position_m],
            "target_m": [round(float(v), 6) for v in self.meas_target_m],
            "joints_rad": [round(float(v), 6) for v in self.q],
            "reported_force_x_N": round(self.reported_force_x_N, 3),
            "state_period_s": self.state_period_s,
            "servo_tau_s": self.config.resolved_servo_tau_s,
            "servo_dead_time_s": self.config.resolved_servo_dead_time_s,
        }


# --- command line -----------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The iiwa emulator's flags (all default to "not given": the TOML file's values apply)."""
    parser.add_argument("--config", type=Path, default=None,
                        help=f"TOML file of iiwa settings (default: the packaged {DEFAULT_CONFIG_PATH.name})")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="backplane bench name (default %(default)s)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT,
                        help="backplane base TCP port (default %(default)s)")
    parser.add_argument("--router", default=None, help="Zenoh router endpoint for a multi-host bench")
    parser.add_argument("--bind", default=None, help="robot address to receive commands on (127.0.0.1)")
    parser.add_argument("--command-port", type=int, default=None, help=f"robot UDP port ({COMMAND_PORT})")
    parser.add_argument("--pc-address", default=None, help="where state datagrams go (127.0.0.1)")
    parser.add_argument("--state-port", type=int, default=None, help=f"PC UDP port for state ({STATE_PORT})")
    parser.add_argument("--profile", choices=sorted(STATE_PERIOD_BY_PROFILE_S), default=None,
                        help="stock: state every 36 ms; fast: every 4 ms")
    parser.add_argument("--state-period-s", type=float, default=None, help="override the profile's state period")
    parser.add_argument("--servo", choices=sorted(SERVO_TAU_BY_MODE_S), default=None,
                        help="directservo (tau 20 ms) or smartservo (tau 2.5 ms)")
    parser.add_argument("--servo-tau-s", type=float, default=None, help="override the servo mode's lag")
    parser.add_argument("--robot-model", default=None, help=f"{' | '.join(kin.ROBOT_MODELS)} (default "
                        f"{kin.DEFAULT_ROBOT_MODEL}): the robot's kinematics")
    parser.add_argument("--flange", default=None, help=f"the robot's media flange: {' | '.join(kin.FLANGES)}")
    parser.add_argument("--flange-offset-mm", type=float, default=None,
                        help="instead of --flange: what the media flange adds to Sunrise's flange frame (mm)")
    parser.add_argument("--hazard-step-mm", type=float, default=None,
                        help="a destination step beyond this is executed and recorded as a hazard event (5 mm)")
    parser.add_argument("--joint-torque-noise-nm", "--force-noise-nm", dest="joint_torque_noise_Nm", type=float,
                        default=None, help="std of the external joint torque noise (Nm), source of the wrench "
                                           "noise (0.3); the old spelling --force-noise-nm still works")
    parser.add_argument("--no-command-timeout-s", type=float, default=None,
                        help=f"watchdog (default {NO_COMMAND_TIMEOUT_S:g} s, as the robot application)")
    parser.add_argument("--seed", type=int, default=None,
                        help="random seed of the noise and faults (default: a new one per run, in the status)")
    parser.add_argument("--duration-s", type=float, default=None, help="exit (code 0) after this long")
    add_fault_arguments(parser)


_FLAG_TO_KEY = ("bind", "command_port", "pc_address", "state_port", "profile", "state_period_s", "servo",
                "servo_tau_s", "robot_model", "flange", "flange_offset_mm", "hazard_step_mm",
                "joint_torque_noise_Nm", "no_command_timeout_s", "seed")


def config_from_args(args: argparse.Namespace) -> IiwaConfig:
    base = IiwaConfig.from_toml(args.config if args.config is not None else DEFAULT_CONFIG_PATH)
    changes = {key: getattr(args, key) for key in _FLAG_TO_KEY if getattr(args, key, None) is not None}
    changes["faults"] = faults_from_args(args, base.faults)
    try:
        return replace(base, **changes)
    except ValueError as exc:
        raise ValueError(f"iiwa flags: {exc}") from None


def build_from_args(args: argparse.Namespace) -> IiwaEmulator:
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    return IiwaEmulator(backplane, config_from_args(args))


def run(args: argparse.Namespace) -> int:
    emulator = build_from_args(args)
    emulator.install_signal_handlers()
    return emulator.run(duration_s=getattr(args, "duration_s", None))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rcbench.emulators.iiwa",
                                     description="KUKA LBR iiwa emulator (Simulink-iiwa Cartesian interface)")
    add_arguments(parser)
    return process_main(argv, parser, run, "iiwa emulator")     # bad configuration, port in use, missing file


if __name__ == "__main__":
    sys.exit(main())
