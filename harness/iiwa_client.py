"""The harness side of the iiwa wire (SPEC 4.1): one class for the emulator and the real robot.

:class:`IiwaClient` owns one non-blocking UDP socket bound to the PC's state port.  It never blocks:
the control loop calls :meth:`IiwaClient.poll` each cycle, which drains whatever arrived, and
:meth:`IiwaClient.send_pose` / :meth:`IiwaClient.send_increment` to command.  State is accepted only
from the configured robot IP (the wire has no authentication); everything else is counted and
dropped, like malformed datagrams.

The paper's position increments are integrated here onto the start pose (FK of the first valid state,
or given); the wire always carries the absolute pose.
"""

from __future__ import annotations

import ipaddress
import socket
import time
from dataclasses import dataclass

import numpy as np

from rcbench.controllers import kinematics as kin
from rcbench.protocols.timestamps import enable_kernel_timestamps, recvfrom_stamped
from rcbench.protocols.iiwa import (COMMAND_PORT, STATE_PORT, CartesianPose, IiwaDecodeError, IiwaState,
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


class IiwaClient:
    """UDP client of the Sunrise "Cartesian motion with feedback" application.

    ``robot``: (robot IP, command port); ``bind``: (local IP, state port).  ``start_pose``: the pose
    increments are added to; if ``None`` it is the FK of the first valid state's joints.
    """

    def __init__(self, robot: tuple[str, int] = ("127.0.0.1", COMMAND_PORT),
                 bind: tuple[str, int] = ("127.0.0.1", STATE_PORT),
                 start_pose: CartesianPose | None = None, elbow: float = 0.0) -> None:
        robot_ip, robot_port = robot
        ipaddress.IPv4Address(robot_ip)   # raises ValueError for a non-address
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
                position, rotation = kin.forward(state.joint_pos_rad)
                self.start_pose = CartesianPose.from_m(position, kin.matrix_to_euler_zyx(rotation))
        return out

    def measured_position_m(self) -> np.ndarray:
        """Flange position (m, world) from the FK of the latest joints."""
        if self.latest is None:
            raise IiwaClientError("no state received yet")
        return kin.forward(self.latest.state.joint_pos_rad)[0]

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
