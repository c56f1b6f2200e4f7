"""The harness side of the iiwa wire (design.md §2.2): one class for the emulator and the real robot.

:class:`IiwaClient` owns one non-blocking UDP socket bound to the PC's state port.  It never blocks:
the control loop calls :meth:`IiwaClient.poll` each cycle, which drains whatever arrived, and
:meth:`IiwaClient.send_pose` / :meth:`IiwaClient.send_increment` to command.  State is accepted only
from the configured robot IP (the wire has no authentication); everything else is counted and
dropped, like malformed datagrams.

The paper's position increments are integrated here onto the start pose (FK of the first valid state,
or given); the wire always carries the absolute pose.

The forward kinematics are those of the configured arm (robot model, media flange, tool:
:func:`rcbench.controllers.kinematics.make_kinematics`).  Before the first datagram,
:meth:`IiwaClient.check_held_pose` compares the FK of the measured joints with the pose the Sunrise
application is known to hold when it opens its sockets (:data:`HOME_POSE`, its Cartesian home, in
Sunrise's flange frame) and refuses, naming the likely misconfiguration, when they differ by more than
1 mm or 0.5 deg: a wrong model or flange would otherwise make the first datagram a step of 35-61 mm.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass

import numpy as np

from rcbench.validate import check_ipv4
from rcbench.controllers import kinematics as kin
from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped
from rcbench.protocols.iiwa import (COMMAND_PORT, HOME_POSE, STATE_PORT, CartesianPose, IiwaDecodeError, IiwaState,
                                    decode_state, encode_command, scheme_force_from_wrench)

_MAX_DATAGRAMS_PER_POLL = 1024


@dataclass(frozen=True)
class ReceivedState:
    t_ns: int                      # arrival (kernel stamp, monotonic ns; the read time if unavailable)
    payload: bytes                 # the raw 216 bytes (for the recording)
    state: IiwaState
    source: tuple[str, int]


@dataclass(frozen=True)
class SentDatagram:
    t_ns: int                      # time.monotonic_ns() just before sendto
    payload: bytes                 # the raw 48 bytes
    pose: CartesianPose


class IiwaClientError(RuntimeError):
    """The client cannot do what was asked yet (e.g. an increment before any start pose is known)."""


class HeldPoseMismatch(IiwaClientError, ValueError):
    """The measured joints, through the configured kinematics, do not give the pose the robot holds:
    a configuration error (the message names the likely one); nothing may be commanded."""


#: the connect-time check's tolerances: beyond these the first datagram would make the robot move
HELD_POSE_TOLERANCE_MM = 1.0
HELD_POSE_TOLERANCE_DEG = 0.5


@dataclass(frozen=True)
class HeldPoseCheck:
    """The FK of the measured joints against the pose the application holds (``expected``)."""

    ok: bool
    measured: CartesianPose
    expected: CartesianPose
    error_mm: tuple[float, float, float]     # measured - expected, world
    distance_mm: float
    angle_deg: float
    message: str


def _pose_error(arm: kin.Kinematics, q, expected_p: np.ndarray, expected_r: np.ndarray,
                frame: str = "flange") -> tuple[np.ndarray, float]:
    p, r = arm.forward_tcp(q) if frame == "tcp" else arm.forward(q)
    return (p - expected_p) * 1000.0, math.degrees(kin.rotation_angle_between(r, expected_r))


def _flange_advice(configured_m: float, implied_m: float) -> str:
    """What to set when the flange frame is ``implied_m`` beyond the bare flange, not ``configured_m``."""
    implied_mm = implied_m * 1000.0
    if implied_mm < -HELD_POSE_TOLERANCE_MM:
        return (f"the robot's flange frame would be {-implied_mm:.1f} mm inside the bare flange: check the robot "
                f"model and the application's home pose")
    names = kin.flange_names_for_offset(implied_m)
    if names == ["none"]:
        return 'is a media flange configured that is not fitted? set [robot] flange = "none" (--flange-offset-mm 0)'
    question = "is a media flange fitted?" if implied_m > configured_m else "is the configured media flange right?"
    if names:
        others = f" (or {', '.join(repr(n) for n in names[1:])})" if len(names) > 1 else ""
        return (f'{question} set [robot] flange = "{names[0]}"{others}, or flange_offset_mm = {implied_mm:.1f} '
                f"(--flange-offset-mm {implied_mm:.1f})")
    return f"{question} set [robot] flange_offset_mm = {implied_mm:.1f} (--flange-offset-mm {implied_mm:.1f})"


def diagnose_held_pose(arm: kin.Kinematics, q, expected: CartesianPose,
                       tol_mm: float = HELD_POSE_TOLERANCE_MM, tol_deg: float = HELD_POSE_TOLERANCE_DEG) -> HeldPoseCheck:
    """Compare the FK of joints ``q`` (configured arm ``arm``) with ``expected``; name the likely
    misconfiguration (media flange, robot model, tool frame) when they differ by more than the tolerances."""
    expected_p = np.array(expected.position_m)
    expected_r = kin.euler_zyx_to_matrix(*expected.abc_rad)
    p, r = arm.forward(q)
    measured = CartesianPose.from_m(p, kin.matrix_to_euler_zyx(r))
    error, angle = _pose_error(arm, q, expected_p, expected_r)
    distance = float(np.linalg.norm(error))

    def result(ok: bool, message: str) -> HeldPoseCheck:
        return HeldPoseCheck(ok, measured, expected, tuple(float(v) for v in error), distance, angle, message)

    where = (f"the forward kinematics of the measured joints ({arm.describe()}) give "
             f"({measured.x_mm:.2f}, {measured.y_mm:.2f}, {measured.z_mm:.2f}) mm; the application holds "
             f"({expected.x_mm:.2f}, {expected.y_mm:.2f}, {expected.z_mm:.2f}) mm")
    if distance <= tol_mm and angle <= tol_deg:
        return result(True, f"held pose matches: {distance:.2f} mm, {angle:.2f} deg")
    if angle > tol_deg:
        return result(False, f"orientation differs by {angle:.1f} deg (and position by {distance:.1f} mm): is the robot at "
                             f"the application's home pose, and its joint mastering right? {where}")
    axis = expected_r[:, 2]
    for model in [arm.model, *(m for m in kin.ROBOT_MODELS.values() if m != arm.model)]:
        candidate = kin.Kinematics(model, arm.flange_offset_m, arm.tool, arm.flange_name)
        err, _ = _pose_error(candidate, q, expected_p, expected_r)
        along = float(err @ axis)
        lateral = float(np.linalg.norm(err - along * axis))
        if lateral > tol_mm or (model == arm.model and abs(along) <= tol_mm):
            continue          # not explained by this model with some flange (or no flange error at all)
        implied = arm.flange_offset_m - along / 1000.0
        if model == arm.model:
            return result(False, f"differs by {abs(along):.1f} mm along the tool axis: "
                                 f"{_flange_advice(arm.flange_offset_m, implied)}; {where}")
        advice = f'is it an {model.title}? set [robot] model = "{model.name}" (--robot-model {model.name})'
        if abs(along) > tol_mm:
            advice += f", and {_flange_advice(arm.flange_offset_m, implied)}"
        return result(False, f"differs by {distance:.1f} mm: {advice}; {where}")
    if arm.tool != kin.NO_TOOL:
        err, ang = _pose_error(arm, q, expected_p, expected_r, "tcp")
        if float(np.linalg.norm(err)) <= tol_mm and ang <= tol_deg:
            return result(False, f"differs by {distance:.1f} mm: the held pose is the tool's TCP "
                                 f"({arm.tool.name!r}): does the application stream the tool frame? The bench "
                                 f"expects the flange frame; {where}")
    return result(False, f"differs by {distance:.1f} mm ({error[0]:+.1f}, {error[1]:+.1f}, {error[2]:+.1f}): is the robot at "
                         f"the application's home pose (moved before streaming?), and are the robot model and "
                         f"flange right? {where}")


class IiwaClient:
    """UDP client of the Sunrise "Cartesian motion with feedback" application.

    ``robot``: (robot IP, command port); ``bind``: (local IP, state port).  ``start_pose``: the pose
    increments are added to; if ``None`` it is the FK of the first valid state's joints.
    ``kinematics``: the configured arm (model, flange, tool); ``held_pose``: the pose the application
    holds when it starts streaming (its Cartesian home), checked by :meth:`check_held_pose`.
    """

    def __init__(self, robot: tuple[str, int] = ("127.0.0.1", COMMAND_PORT),
                 bind: tuple[str, int] = ("127.0.0.1", STATE_PORT),
                 start_pose: CartesianPose | None = None, elbow: float = 0.0,
                 kinematics: kin.Kinematics = kin.DEFAULT_KINEMATICS,
                 held_pose: CartesianPose = HOME_POSE) -> None:
        robot_ip, robot_port = robot
        check_ipv4("robot address", robot_ip)
        if not (1 <= int(robot_port) <= 65535):
            raise ValueError(f"robot command port {robot_port} out of range")
        if start_pose is not None and not start_pose.is_finite():
            raise ValueError(f"start pose is not finite: {start_pose}")
        self.robot = (robot_ip, int(robot_port))
        self.bind_address = (bind[0], int(bind[1]))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a control-loop hiccup must not overflow the buffer (kernel caps it at net.core.rmem_max)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(self.bind_address)
        except OSError as exc:
            self.sock.close()
            raise OSError(f"iiwa client: cannot bind {bind[0]}:{bind[1]}: {exc}") from exc
        self.sock.setblocking(False)
        enable_kernel_timestamps(self.sock)
        self.elbow = elbow
        self.kinematics = kinematics
        self.held_pose = held_pose
        self.start_pose: CartesianPose | None = start_pose
        self.latest: ReceivedState | None = None
        self.offset_m = np.zeros(3)          # integrated increments
        self.last_sent: SentDatagram | None = None
        self.received = 0
        self.rejected_wrong_source = 0
        self.rejected_malformed = 0
        self.sent = 0

    # --- receiving ------------------------------------------------------------------------------
    def poll(self) -> list[ReceivedState]:
        """Every valid state that arrived since the last call, oldest first; never blocks."""
        out: list[ReceivedState] = []
        for _ in range(_MAX_DATAGRAMS_PER_POLL):
            try:
                payload, source, t_ns = recvfrom_stamped(self.sock, 2048)   # t_ns: kernel arrival
            except (BlockingIOError, InterruptedError):
                break
            except OSError:          # e.g. an ICMP error surfaced on the socket: nothing to read
                break
            if source[0] != self.robot[0]:
                self.rejected_wrong_source += 1
                continue
            try:
                state = decode_state(payload)
            except IiwaDecodeError:
                self.rejected_malformed += 1
                continue
            received = ReceivedState(t_ns, payload, state, source)
            out.append(received)
            self.received += 1
            self.latest = received
            if self.start_pose is None:
                self.start_pose = self._fk_pose(state.joint_pos_rad)
        return out

    def _fk_pose(self, q) -> CartesianPose:
        position, rotation = self.kinematics.forward(q)
        return CartesianPose.from_m(position, kin.matrix_to_euler_zyx(rotation))

    def held_pose_check(self) -> HeldPoseCheck:
        """The connect-time check of the latest state's joints (reads only; sends nothing)."""
        if self.latest is None:
            raise IiwaClientError("no state received yet: cannot check the held pose")
        return diagnose_held_pose(self.kinematics, self.latest.state.joint_pos_rad, self.held_pose)

    def check_held_pose(self) -> HeldPoseCheck:
        """Before the first datagram: refuse (:class:`HeldPoseMismatch`) unless the FK of the measured joints
        is within 1 mm and 0.5 deg of the held pose; then the start pose is that FK (what the first
        datagram will carry: the pose the robot holds)."""
        check = self.held_pose_check()
        if not check.ok:
            raise HeldPoseMismatch(f"refusing to command the robot: its held pose {check.message}")
        self.start_pose = check.measured
        return check

    def measured_position_m(self) -> np.ndarray:
        """Flange position (m, world) from the FK of the latest joints."""
        if self.latest is None:
            raise IiwaClientError("no state received yet")
        return self.kinematics.forward(self.latest.state.joint_pos_rad)[0]

    def measured_force_xyz_N(self) -> np.ndarray:
        """Interaction force in the scheme's sign (robot pushing along +axis is positive), N."""
        if self.latest is None:
            raise IiwaClientError("no state received yet")
        return scheme_force_from_wrench(np.array(self.latest.state.force_N))

    def measured_force_N(self) -> float:
        """The scheme's F along x (N): positive when the robot pushes the payload towards +x."""
        return float(self.measured_force_xyz_N()[0])

    # --- sending --------------------------------------------------------------------------------
    def send_pose(self, pose: CartesianPose) -> SentDatagram:
        """Send one absolute pose; ``ValueError`` (and nothing sent) if any value is not finite."""
        payload = encode_command(pose)   # raises ValueError on non-finite values
        t_ns = time.monotonic_ns()
        self.sock.sendto(payload, self.robot)
        self.sent += 1
        self.last_sent = SentDatagram(t_ns, payload, pose)
        return self.last_sent

    def commanded_pose(self) -> CartesianPose:
        """Start pose plus the integrated increments (what :meth:`send_increment` sends)."""
        if self.start_pose is None:
            raise IiwaClientError("no start pose: no valid state received yet and none given")
        return self.start_pose.translated_m(*(float(v) for v in self.offset_m))

    def send_increment(self, dx_m: float, dy_m: float = 0.0, dz_m: float = 0.0) -> SentDatagram:
        """Add a position increment (m) to the integrated offset and send the resulting absolute pose.

        A non-finite increment raises ``ValueError`` and leaves the offset unchanged.
        """
        increment = np.array([dx_m, dy_m, dz_m], dtype=float)
        if not np.all(np.isfinite(increment)):
            raise ValueError(f"iiwa client: refusing non-finite increment {increment.tolist()}")
        pose = self.start_pose_or_raise().translated_m(*(float(v) for v in self.offset_m + increment))
        sent = self.send_pose(pose)
        self.offset_m = self.offset_m + increment
        return sent

    def hold(self) -> SentDatagram:
        """Re-send the current commanded pose (keeps the robot's 10 s watchdog fed between trials)."""
        return self.send_pose(self.commanded_pose())

    def reset_increments(self, start_pose: CartesianPose | None = None) -> None:
        """Zero the integrated offset; optionally re-base onto ``start_pose`` (e.g. the measured pose)."""
        if start_pose is not None:
            if not start_pose.is_finite():
                raise ValueError(f"start pose is not finite: {start_pose}")
            self.start_pose = start_pose
        self.offset_m = np.zeros(3)

    def start_pose_or_raise(self) -> CartesianPose:
        if self.start_pose is None:
            raise IiwaClientError("no start pose: no valid state received yet and none given")
        return self.start_pose

    # --- lifecycle ------------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        return {"received": self.received, "rejected_wrong_source": self.rejected_wrong_source,
                "rejected_malformed": self.rejected_malformed, "sent": self.sent}

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "IiwaClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
