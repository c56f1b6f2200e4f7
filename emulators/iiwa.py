"""KUKA LBR iiwa emulator: the Sunrise "Cartesian motion with feedback" application (SPEC 4.1, 5).

What it does, as the robot application would:

* binds the robot address (default ``127.0.0.1:30002``), starts at :data:`HOME_POSE` and streams a
  216-byte state datagram to the PC address (default ``127.0.0.1:30008``) every state period
  (profile ``stock``: sleeps 36 ms after each datagram, like the published application, so the period
  is 36 ms plus up to a tick; ``fast``: a fixed 4 ms rate, a modified application);
* servos the flange towards the latest VALID command: a first-order lag (DirectServo tau = 20 ms,
  SmartServo 2.5 ms: half the minimum trajectory execution time, the first-order lag with the same mean
  delay) with Cartesian speed and acceleration limits (and braking so that the acceleration limit never
  makes it overshoot);
* ignores and counts invalid datagrams: wrong length, non-finite, unreachable (inverse kinematics
  fails or needs joints beyond their limits), or farther than ``max_step_mm``/``max_step_rad`` from the
  current pose (the real robot refuses such a jump: no motion);
* after ``no_command_timeout_s`` (10 s) without a valid command, counted from the start too, stops and
  exits with code 3 (an event says why).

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
truth (:data:`IIWA_TRUTH`) every tick.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import math
import socket
import sys
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.controllers import kinematics as kin
from rcbench.emulators.base import Emulator
from rcbench.emulators.faults import FaultSettings, ForceFaults, WireFaults, add_fault_arguments, faults_from_args
from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped
from rcbench.protocols.backplane import (CONTACT_FORCE, EE_POSITION, WIRE_EVENT, BackplaneConfig,
                                         DEFAULT_BASE_PORT, DEFAULT_BENCH, payload_digest)
from rcbench.protocols.iiwa import (COMMAND_PORT, DIRECTSERVO_MIN_TRAJECTORY_S, FAST_STATE_PERIOD_S,
                                    HOME_POSE, IIWA_TRUTH, NO_COMMAND_TIMEOUT_S, SMARTSERVO_MIN_TRAJECTORY_S,
                                    STATE_PORT, STOCK_STATE_PERIOD_S, CommandVerdict, IiwaDecodeError, IiwaState,
                                    decode_command, encode_state, scheme_force_from_wrench,
                                    wrench_from_scheme_force)

DEFAULT_CONFIG_PATH = Path(__file__).with_name("iiwa.toml")
EXIT_NO_COMMAND = 3

STATE_PERIOD_BY_PROFILE_S = {"stock": STOCK_STATE_PERIOD_S, "fast": FAST_STATE_PERIOD_S}
#: first-order lag with the same mean delay as a linear move over the minimum execution time
SERVO_TAU_BY_MODE_S = {"directservo": DIRECTSERVO_MIN_TRAJECTORY_S / 2, "smartservo": SMARTSERVO_MIN_TRAJECTORY_S / 2}

#: point-mass model (kg) of links 1..7 of the iiwa 14, each at the middle of its segment
LINK_MASSES_KG = (3.95, 4.50, 2.45, 2.61, 3.41, 3.39, 0.35)
GRAVITY_MPS2 = 9.81

#: rejections logged as events individually, per verdict; the rest only in the counters
_REJECTION_EVENTS_PER_VERDICT = 5
_MAX_DATAGRAMS_PER_TICK = 256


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
    max_speed_mps: float = 0.5
    max_accel_mps2: float = 5.0
    max_angular_speed_radps: float = 1.0
    elbow_angle_rad: float = 0.0
    max_step_mm: float = 25.0
    max_step_rad: float = 0.1
    no_command_timeout_s: float = NO_COMMAND_TIMEOUT_S
    joint_torque_noise_Nm: float = 0.3
    joint_torque_bias_Nm: float | tuple[float, ...] = 0.0
    tick_s: float = 0.001
    seed: int = 0
    faults: FaultSettings = field(default_factory=FaultSettings)

    def __post_init__(self) -> None:
        for name in ("bind", "pc_address"):
            try:
                ipaddress.IPv4Address(getattr(self, name))
            except ValueError:
                raise ValueError(f"iiwa config {name}: not an IPv4 address: {getattr(self, name)!r}") from None
        for name in ("command_port", "state_port"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not (1 <= value <= 65535):
                raise ValueError(f"iiwa config {name}: a UDP port 1..65535, got {value!r}")
        if self.profile not in STATE_PERIOD_BY_PROFILE_S:
            raise ValueError(f"iiwa config profile: one of {sorted(STATE_PERIOD_BY_PROFILE_S)}, got {self.profile!r}")
        if self.servo not in SERVO_TAU_BY_MODE_S:
            raise ValueError(f"iiwa config servo: one of {sorted(SERVO_TAU_BY_MODE_S)}, got {self.servo!r}")
        positive = ("max_speed_mps", "max_accel_mps2", "max_angular_speed_radps", "max_step_mm", "max_step_rad",
                    "no_command_timeout_s", "tick_s")
        optional_positive = ("state_period_s", "servo_tau_s")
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
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"iiwa config seed: an integer, got {self.seed!r}")
        if not isinstance(self.faults, FaultSettings):
            raise ValueError("iiwa config faults: a FaultSettings")

    @property
    def resolved_state_period_s(self) -> float:
        return self.state_period_s if self.state_period_s is not None else STATE_PERIOD_BY_PROFILE_S[self.profile]

    @property
    def resolved_servo_tau_s(self) -> float:
        return self.servo_tau_s if self.servo_tau_s is not None else SERVO_TAU_BY_MODE_S[self.servo]

    def bias_vector_Nm(self) -> np.ndarray:
        bias = self.joint_torque_bias_Nm
        values = [bias] * 7 if isinstance(bias, (int, float)) and not isinstance(bias, bool) else list(bias)
        if len(values) != 7 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                       for v in values):
            raise ValueError(f"iiwa config joint_torque_bias_Nm: a finite number or a list of 7, got {bias!r}")
        return np.array(values, dtype=float)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> "IiwaConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown iiwa key(s) {unknown}; known: {sorted(known)}")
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
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_toml(cls, path: str | Path = DEFAULT_CONFIG_PATH) -> "IiwaConfig":
        path = Path(path)
        with path.open("rb") as fh:
            try:
                data = tomllib.load(fh)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"{path}: {exc}") from None
        return cls.from_dict(data, str(path))


# --- servo dynamics (pure, unit-testable) -----------------------------------------------------------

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
        self.position_m = np.array(position_m, dtype=float)
        self.rotation = np.array(rotation, dtype=float)
        self.velocity_mps = np.zeros(3)
        self.target_position_m = self.position_m.copy()
        self.target_rotation = self.rotation.copy()
        self.target_velocity_mps = np.zeros(3)
        self.tau_s = tau_s
        self.max_speed_mps = max_speed_mps
        self.max_accel_mps2 = max_accel_mps2
        self.max_angular_speed_radps = max_angular_speed_radps
        self.time_s = 0.0                 # servo clock, advanced by step()
        self._target_time_s: float | None = None
        self._target_interval_s = 0.0

    def set_target(self, position_m: np.ndarray, rotation: np.ndarray) -> None:
        position_m = np.array(position_m, dtype=float)
        if self._target_time_s is not None:
            interval = self.time_s - self._target_time_s
            if 0.0 < interval <= self.MAX_TARGET_INTERVAL_S:
                self.target_velocity_mps = (position_m - self.target_position_m) / interval
                self._target_interval_s = interval
            elif interval > 0.0:
                self.target_velocity_mps = np.zeros(3)
        self._target_time_s = self.time_s
        self.target_position_m = position_m
        self.target_rotation = np.array(rotation, dtype=float)

    def hold(self) -> None:
        """Stop where it is (target := current pose, velocity := 0)."""
        self.set_target(self.position_m, self.rotation)
        self.velocity_mps[:] = 0.0
        self.target_velocity_mps[:] = 0.0

    def step(self, dt_s: float) -> None:
        if dt_s <= 0.0:
            return
        self.time_s += dt_s
        if self._target_time_s is not None and \
                self.time_s - self._target_time_s > 1.5 * max(self._target_interval_s, dt_s):
            self.target_velocity_mps = np.zeros(3)     # updates stopped: the target stands still
        gain = (1.0 - math.exp(-dt_s / self.tau_s)) / dt_s
        error = self.target_position_m - self.position_m
        distance = float(np.linalg.norm(error))
        v_des = error * gain
        speed = float(np.linalg.norm(v_des))
        # the highest speed from which braking at a_max (per step of dt) stops within ``distance``
        a_dt = self.max_accel_mps2 * dt_s
        braking = a_dt * (math.sqrt(0.25 + 2.0 * distance / (a_dt * dt_s)) - 0.5)
        cap = min(self.max_speed_mps, float(np.linalg.norm(self.target_velocity_mps)) + braking)
        if speed > cap:
            v_des *= cap / speed
        dv = v_des - self.velocity_mps
        dv_norm = float(np.linalg.norm(dv))
        if dv_norm > a_dt:
            dv *= a_dt / dv_norm
        self.velocity_mps = self.velocity_mps + dv
        self.position_m = self.position_m + self.velocity_mps * dt_s

        err_rot = kin.rotation_log(self.rotation.T @ self.target_rotation)   # body frame
        angle = float(np.linalg.norm(err_rot))
        if angle > 1e-12:
            step_angle = min(angle * gain * dt_s, self.max_angular_speed_radps * dt_s, angle)
            self.rotation = self.rotation @ kin.rot_axis(err_rot / angle, step_angle)


def gravity_torques_Nm(q: np.ndarray) -> np.ndarray:
    """Joint torques (Nm) that hold the point-mass model of the links against gravity."""
    axes, points, flange, _ = kin._joint_frames(q)
    axes_arr = np.array(axes)
    points_arr = np.array(points)
    ends = np.vstack([points_arr[1:], flange])
    masses = np.array(LINK_MASSES_KG)
    moments = masses[:, None] * (points_arr + ends) / 2.0          # m_i * com_i
    # joint j carries links j..7: sum_i (com_i - p_j) x m_i g = (sum m_i com_i - M_j p_j) x g
    suffix_moment = np.cumsum(moments[::-1], axis=0)[::-1]
    suffix_mass = np.cumsum(masses[::-1])[::-1]
    lever = suffix_moment - suffix_mass[:, None] * points_arr
    gravity_torque = np.einsum("ij,ij->i", axes_arr, np.cross(lever, [0.0, 0.0, -GRAVITY_MPS2]))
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
    name = "iiwa"

    def __init__(self, backplane: BackplaneConfig, config: IiwaConfig | None = None) -> None:
        config = config or IiwaConfig()
        super().__init__(backplane, faults=config.faults, tick_s=config.tick_s, seed=config.seed)
        self.config = config
        self.state_period_s = config.resolved_state_period_s
        self._state_period_ns = int(round(self.state_period_s * 1e9))
        self._half_tick_ns = int(config.tick_s * 1e9) // 2
        self.noise_rng = np.random.default_rng(config.seed)
        self.bias_Nm = config.bias_vector_Nm()
        home_p = np.array(HOME_POSE.position_m)
        home_r = kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad)
        self.q = kin.inverse((home_p, home_r), kin.DEFAULT_SEED, config.elbow_angle_rad)
        self.servo = CartesianServo(home_p, home_r, config.resolved_servo_tau_s, config.max_speed_mps,
                                    config.max_accel_mps2, config.max_angular_speed_radps)
        self.rx_faults: WireFaults[tuple[bytes, tuple[str, int]]] = WireFaults(self.rng)
        self.tx_faults: WireFaults[bytes] = WireFaults(self.rng)
        self.force_faults = ForceFaults(self.rng)
        self.sock: socket.socket | None = None
        self._force_sub = None
        self._ee_pub = self._truth_pub = self._rx_pub = self._tx_pub = None
        # scheme-sign contact force from the plant (N, world xyz) and what was last reported
        self.contact_force_N = np.zeros(3)
        self.reported_force_x_N = 0.0
        self.last_wrench = np.zeros(6)
        self.start_ns: int | None = None
        self.last_tick_ns: int | None = None
        self.last_valid_ns: int | None = None
        self.next_state_ns = 0
        self.client: tuple[str, int] | None = None
        self.stopped = False
        self.counts = {v.name.lower(): 0 for v in CommandVerdict}
        self.rx_datagrams = 0
        self.tx_states = 0
        self.socket_errors = 0
        self.ik_failures = 0
        self.bad_force_samples = 0       # contact force samples rejected (length, non-finite)

    # --- lifecycle ------------------------------------------------------------------------------
    def setup(self) -> None:
        import zenoh

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # room for a burst of commands between two ticks (the kernel caps it at net.core.rmem_max)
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
        self._force_sub = s.declare_subscriber(self.keys.contact_force, zenoh.handlers.RingChannel(1))
        self._ee_pub = s.declare_publisher(self.keys.ee_position)
        self._truth_pub = s.declare_publisher(self.keys.truth(self.name))
        self._rx_pub = s.declare_publisher(self.keys.wire_rx(self.name))
        self._tx_pub = s.declare_publisher(self.keys.wire_tx(self.name))
        self.event("info", "iiwa application started at the home pose",
                   bind=f"{self.config.bind}:{self.config.command_port}",
                   pc=f"{self.config.pc_address}:{self.config.state_port}",
                   state_period_s=self.state_period_s, servo=self.config.servo,
                   servo_tau_s=self.servo.tau_s, home_joints_rad=[round(v, 6) for v in self.q])

    def teardown(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    # --- the tick -------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        if self.start_ns is None:
            self.start_ns = self.last_tick_ns = now_ns
            self.next_state_ns = now_ns
        dt_s = min(max((now_ns - self.last_tick_ns) / 1e9, 0.0), 0.05)
        self.last_tick_ns = now_ns

        self._receive(now_ns)
        for arrival_ns, (payload, source) in self.rx_faults.due_with_time(now_ns):
            self._handle_command(now_ns, payload, source, arrival_ns)
        if self._watchdog(now_ns):
            return

        self.servo.step(dt_s)
        self._read_contact_force()
        p = self.servo.position_m
        self._ee_pub.put(EE_POSITION.pack(now_ns, float(p[0]), float(p[1]), float(p[2])))
        if self.truth_due(now_ns):
            self._publish_truth(now_ns)

        # half a tick of tolerance: the tick nearest the deadline sends (not the one after it)
        if now_ns >= self.next_state_ns - self._half_tick_ns:
            if self.config.profile == "stock":
                # the published application sleeps a fixed time after each datagram
                self.next_state_ns = now_ns + self._state_period_ns
            else:
                # the modified ("fast") application keeps a fixed rate
                self.next_state_ns += self._state_period_ns
                if now_ns - self.next_state_ns > 10 * self._state_period_ns:
                    self.next_state_ns = now_ns + self._state_period_ns   # far behind: resync
            self._queue_state(now_ns)
        for payload in self.tx_faults.due(now_ns):
            self._send(payload)

    def _receive(self, now_ns: int) -> None:
        for _ in range(_MAX_DATAGRAMS_PER_TICK):
            try:
                payload, source, arrival_ns = recvfrom_stamped(self.sock, 2048)
            except BlockingIOError:
                return
            except OSError:
                self.socket_errors += 1
                return
            self.rx_datagrams += 1
            # faults act from the kernel's arrival stamp, so wire_rx carries arrival + injected delay
            self.rx_faults.submit(arrival_ns, (payload, source), self.faults)

    def _handle_command(self, now_ns: int, payload: bytes, source: tuple[str, int],
                        arrival_ns: int | None = None) -> None:
        verdict, detail = self._validate(payload)
        self._rx_pub.put(WIRE_EVENT.pack(now_ns if arrival_ns is None else arrival_ns, self.config.command_port, min(len(payload), 65535),
                                         payload_digest(payload), int(verdict)))
        self.counts[verdict.name.lower()] += 1
        if verdict is not CommandVerdict.VALID:
            if self.counts[verdict.name.lower()] <= _REJECTION_EVENTS_PER_VERDICT:
                self.event("warning", f"command ignored: {detail}", verdict=verdict.name.lower(),
                           source=f"{source[0]}:{source[1]}", count=self.counts[verdict.name.lower()])
            return
        self.last_valid_ns = now_ns
        if self.client is None:
            self.event("info", "first valid command: client connected", source=f"{source[0]}:{source[1]}")
        self.client = source

    def _validate(self, payload: bytes) -> tuple[CommandVerdict, str]:
        """Verdict of one command; a valid one becomes the servo target."""
        if self.stopped:
            return CommandVerdict.STOPPED, "application stopped"
        try:
            pose = decode_command(payload)
        except IiwaDecodeError as exc:
            verdict = CommandVerdict.WRONG_LENGTH if exc.reason == "length" else CommandVerdict.NON_FINITE
            return verdict, str(exc)
        position = np.array(pose.position_m)
        rotation = kin.euler_zyx_to_matrix(*pose.abc_rad)
        step_m = float(np.linalg.norm(position - self.servo.position_m))
        step_rad = kin.rotation_angle_between(self.servo.rotation, rotation)
        if step_m > self.config.max_step_mm / 1000.0 or step_rad > self.config.max_step_rad:
            return (CommandVerdict.STEP_TOO_LARGE,
                    f"step of {step_m * 1000:.1f} mm / {step_rad:.3f} rad from the current pose exceeds "
                    f"{self.config.max_step_mm} mm / {self.config.max_step_rad} rad")
        try:
            kin.inverse((position, rotation), self.q, self.config.elbow_angle_rad)
        except kin.KinematicsError as exc:
            return CommandVerdict.UNREACHABLE, f"unreachable pose {pose.as_tuple()}: {exc}"
        self.servo.set_target(position, rotation)
        return CommandVerdict.VALID, ""

    def _watchdog(self, now_ns: int) -> bool:
        since_ns = self.last_valid_ns if self.last_valid_ns is not None else self.start_ns
        if (now_ns - since_ns) / 1e9 <= self.config.no_command_timeout_s:
            return False
        self.stopped = True
        self.servo.hold()
        self.event("warning", f"no valid command for {self.config.no_command_timeout_s:g} s: motion stopped, "
                   "application ends (restart needed)", reason="no_command_timeout",
                   connected=self.client is not None, exit_code=EXIT_NO_COMMAND)
        self.request_stop(EXIT_NO_COMMAND)
        return True

    def _read_contact_force(self) -> None:
        sample = self._force_sub.try_recv()
        if sample is None:
            return
        try:
            _, fx, fy, fz = CONTACT_FORCE.unpack(bytes(sample.payload.to_bytes()))   # length, finiteness
        except ValueError as exc:
            # counted; only the first few logged (a broken publisher would otherwise log at 1 kHz)
            self.bad_force_samples += 1
            if self.bad_force_samples <= _REJECTION_EVENTS_PER_VERDICT:
                self.event("warning", f"ignored contact force sample: {exc}", count=self.bad_force_samples)
            return
        self.contact_force_N = np.array([fx, fy, fz])

    def _update_joints(self) -> None:
        try:
            self.q = kin.inverse((self.servo.position_m, self.servo.rotation), self.q, self.config.elbow_angle_rad)
        except kin.KinematicsError as exc:
            # the path between two reachable poses left the workspace: stop there (joints kept)
            self.ik_failures += 1
            self.servo.position_m, self.servo.rotation = kin.forward(self.q)
            self.servo.hold()
            self.event("warning", f"servo path left the workspace, motion stopped: {exc}")

    def _queue_state(self, now_ns: int) -> None:
        self._update_joints()
        q = self.q
        jac = kin.jacobian(q)
        ext_torque_measured = external_torques_Nm(jac, self.contact_force_N) + self.bias_Nm
        if self.config.joint_torque_noise_Nm:
            ext_torque_measured = ext_torque_measured + self.noise_rng.normal(0.0, self.config.joint_torque_noise_Nm, 7)
        wrench = estimate_wrench(jac, ext_torque_measured)
        scheme_fx = float(scheme_force_from_wrench(wrench[0]))  # faults act in the scheme's sign
        scheme_fx = self.force_faults.corrupt(scheme_fx, self.state_period_s, self.faults)
        wrench[0] = wrench_from_scheme_force(scheme_fx)
        self.reported_force_x_N = scheme_fx
        self.last_wrench = wrench
        measured_torque = gravity_torques_Nm(q) + ext_torque_measured
        state = IiwaState(tuple(q), tuple(measured_torque), tuple(ext_torque_measured), tuple(wrench))
        payload = encode_state(state)
        dropped_before = self.tx_faults.dropped
        self.tx_faults.submit(now_ns, payload, self.faults)
        verdict = 1 if self.tx_faults.dropped > dropped_before else 0
        self._tx_pub.put(WIRE_EVENT.pack(now_ns, self.config.state_port, len(payload), payload_digest(payload), verdict))
        self.tx_states += 1

    def _send(self, payload: bytes) -> None:
        try:
            self.sock.sendto(payload, (self.config.pc_address, self.config.state_port))
        except OSError:
            self.socket_errors += 1

    def _publish_truth(self, now_ns: int) -> None:
        cmd = self.servo.target_position_m
        p = self.servo.position_m
        v = self.servo.velocity_mps
        self._truth_pub.put(IIWA_TRUTH.pack(
            now_ns, float(cmd[0]), float(cmd[1]), float(cmd[2]), float(p[0]), float(p[1]), float(p[2]),
            float(v[0]), float(v[1]), float(v[2]), float(self.contact_force_N[0]), float(self.reported_force_x_N),
            1 if self.client is not None else 0))

    # --- status ---------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        now = self.last_tick_ns or 0
        since = self.last_valid_ns if self.last_valid_ns is not None else self.start_ns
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
            "force_spikes": self.force_faults.spikes,
            "socket_errors": self.socket_errors,
            "ik_failures": self.ik_failures,
            "bad_force_samples": self.bad_force_samples,
            "watchdog_remaining_s": None if remaining is None else round(remaining, 3),
            "position_m": [round(float(v), 6) for v in self.servo.position_m],
            "target_m": [round(float(v), 6) for v in self.servo.target_position_m],
            "joints_rad": [round(float(v), 6) for v in self.q],
            "reported_force_x_N": round(self.reported_force_x_N, 3),
            "state_period_s": self.state_period_s,
            "servo_tau_s": self.servo.tau_s,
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
    parser.add_argument("--max-step-mm", type=float, default=None, help="refuse commands farther than this")
    parser.add_argument("--force-noise-nm", dest="joint_torque_noise_Nm", type=float, default=None,
                        help="std of the external joint torque noise (Nm), source of the wrench noise")
    parser.add_argument("--no-command-timeout-s", type=float, default=None,
                        help=f"watchdog (default {NO_COMMAND_TIMEOUT_S:g} s, as the robot application)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (noise, faults)")
    parser.add_argument("--duration-s", type=float, default=None, help="exit (code 0) after this long")
    add_fault_arguments(parser)


_FLAG_TO_KEY = ("bind", "command_port", "pc_address", "state_port", "profile", "state_period_s", "servo",
                "servo_tau_s", "max_step_mm", "joint_torque_noise_Nm", "no_command_timeout_s", "seed")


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
    parser.add_argument("-v", "--verbose", action="store_true")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        return run(args)
    except (ValueError, OSError) as exc:   # bad configuration, port in use, missing file
        print(f"iiwa emulator: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
