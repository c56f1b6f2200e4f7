"""KUKA LBR iiwa wire protocol: the Simulink-iiwa "Cartesian motion with feedback" interface (design.md §2.2).

The robot side is a Sunrise Java application (DirectServo/SmartServo, not FRI).  This module is the
single place for its constants and its codec; the emulator and the harness client both use it.

* **Command, PC -> robot**, UDP to robot port :data:`COMMAND_PORT`: exactly 48 bytes = 6 float64
  little-endian, no header/counter/checksum: absolute flange pose x, y, z (mm), A, B, C (rad, KUKA ZYX
  Euler: ``R = Rz(A)·Ry(B)·Rx(C)``).  Latest value wins.
* **State, robot -> PC**, UDP to PC port :data:`STATE_PORT`: 216 bytes = 27 float64 little-endian:
  [0..6] measured joint positions (rad), [7..13] measured joint torques (Nm), [14..20] external joint
  torques (Nm), [21..26] external wrench at the flange in the world frame Fx, Fy, Fz (N), Tx, Ty, Tz (Nm).

**Sign rule** (the one place it lives): the wrench in the state is the external load acting ON the
robot, i.e. the payload's reaction.  Pushing the payload towards +x therefore reads ``Fx < 0``, while the
scheme's F (paper) is positive when the robot pushes along +x.  Convert only with
:func:`scheme_force_from_wrench` / :func:`wrench_from_scheme_force`.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Sequence

from rcbench.protocols.backplane import SampleLayout

# --- constants ---------------------------------------------------------------------------------------

COMMAND_PORT = 30002            #: robot's UDP port for commands
STATE_PORT = 30008              #: PC's UDP port for state datagrams
N_JOINTS = 7

COMMAND_STRUCT = struct.Struct("<6d")
STATE_STRUCT = struct.Struct("<27d")
COMMAND_SIZE = COMMAND_STRUCT.size      # 48
STATE_SIZE = STATE_STRUCT.size          # 216

STOCK_STATE_PERIOD_S = 0.036    #: the stock application sleeps 36 ms between state datagrams
FAST_STATE_PERIOD_S = 0.004     #: a modified application ("fast" profile)
NO_COMMAND_TIMEOUT_S = 10.0     #: no datagram at all for this long (also from start) -> app stops
DIRECTSERVO_MIN_TRAJECTORY_S = 0.040   #: DirectServo minimum trajectory execution time
SMARTSERVO_MIN_TRAJECTORY_S = 0.005    #: SmartServo
TYPICAL_COMMAND_PERIOD_S = 0.010       #: commands are typically sent at 100 Hz

COMMAND_FIELDS = ("x_mm", "y_mm", "z_mm", "A_rad", "B_rad", "C_rad")
STATE_FIELDS = (
    tuple(f"joint_pos_rad[{i}]" for i in range(N_JOINTS))
    + tuple(f"joint_torque_Nm[{i}]" for i in range(N_JOINTS))
    + tuple(f"ext_torque_Nm[{i}]" for i in range(N_JOINTS))
    + ("Fx_N", "Fy_N", "Fz_N", "Tx_Nm", "Ty_Nm", "Tz_Nm")
)


class CommandVerdict(enum.IntEnum):
    """What the robot application did with a received command (``verdict`` of the wire telemetry)."""

    VALID = 0             # executed
    WRONG_LENGTH = 1      # not a command (ignored, counted)
    NON_FINITE = 2        # ends the application (the robot loop's exception handler)
    UNREACHABLE = 3       # inverse kinematics fails or violates joint limits: ends the application
    HAZARD_STEP = 4       # executed, but a step beyond what the harness's limits allow: a hazard event
    STOPPED = 5           # arrived after the application stopped


class IiwaDecodeError(ValueError):
    """A datagram that is not a valid command/state.  ``reason`` is "length" or "non_finite"."""

    def __init__(self, message: str, reason: str, field: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field


# --- data types -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CartesianPose:
    """Absolute flange pose as on the wire: position in mm, orientation as KUKA ZYX Euler (rad)."""

    x_mm: float
    y_mm: float
    z_mm: float
    A_rad: float
    B_rad: float
    C_rad: float

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.x_mm, self.y_mm, self.z_mm, self.A_rad, self.B_rad, self.C_rad)

    @property
    def position_m(self) -> tuple[float, float, float]:
        return (self.x_mm / 1000.0, self.y_mm / 1000.0, self.z_mm / 1000.0)

    @property
    def abc_rad(self) -> tuple[float, float, float]:
        return (self.A_rad, self.B_rad, self.C_rad)

    @classmethod
    def from_m(cls, position_m: Sequence[float], abc_rad: Sequence[float]) -> "CartesianPose":
        x, y, z = (float(v) * 1000.0 for v in position_m)
        a, b, c = (float(v) for v in abc_rad)
        return cls(x, y, z, a, b, c)

    def with_position_m(self, position_m: Sequence[float]) -> "CartesianPose":
        return CartesianPose.from_m(position_m, self.abc_rad)

    def translated_m(self, dx_m: float = 0.0, dy_m: float = 0.0, dz_m: float = 0.0) -> "CartesianPose":
        return CartesianPose(self.x_mm + dx_m * 1000.0, self.y_mm + dy_m * 1000.0, self.z_mm + dz_m * 1000.0,
                             self.A_rad, self.B_rad, self.C_rad)

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in self.as_tuple())


#: where the robot application homes before streaming (design.md §2.2): flange pointing down
HOME_POSE = CartesianPose(575.87, 0.05, 397.56, math.pi, 0.0, math.pi)


@dataclass(frozen=True)
class IiwaState:
    """One state datagram, SI units; ``wrench`` = (Fx, Fy, Fz N, Tx, Ty, Tz Nm), world frame, ON the robot."""

    joint_pos_rad: tuple[float, ...]
    joint_torque_Nm: tuple[float, ...]
    ext_torque_Nm: tuple[float, ...]
    wrench: tuple[float, float, float, float, float, float]

    def __post_init__(self) -> None:
        for name, n in (("joint_pos_rad", N_JOINTS), ("joint_torque_Nm", N_JOINTS),
                        ("ext_torque_Nm", N_JOINTS), ("wrench", 6)):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != n:
                raise ValueError(f"IiwaState.{name}: expected {n} values, got {len(value)}")
            object.__setattr__(self, name, value)

    @property
    def force_N(self) -> tuple[float, float, float]:
        return self.wrench[0:3]  # type: ignore[return-value]

    @property
    def torque_Nm(self) -> tuple[float, float, float]:
        return self.wrench[3:6]  # type: ignore[return-value]

    def as_tuple(self) -> tuple[float, ...]:
        return self.joint_pos_rad + self.joint_torque_Nm + self.ext_torque_Nm + self.wrench


# --- the sign rule ----------------------------------------------------------------------------------

def scheme_force_from_wrench(fx_N):
    """The scheme's F (positive when the robot pushes along +axis) from the state's wrench component
    (the load ON the robot, negative when the robot pushes along +axis).  Works on scalars and arrays."""
    return -fx_N


def wrench_from_scheme_force(F_N):
    """Inverse of :func:`scheme_force_from_wrench`: the wrench component the robot reports for F."""
    return -F_N


# --- codec ------------------------------------------------------------------------------------------

def _check_finite(values: Sequence[float], names: Sequence[str], what: str) -> None:
    for value, name in zip(values, names):
        if not math.isfinite(value):
            raise IiwaDecodeError(f"iiwa {what}: field {name} is not finite ({value!r})", "non_finite", name)


def _refuse_nonfinite(values: Sequence[float], names: Sequence[str], what: str) -> None:
    for value, name in zip(values, names):
        if not math.isfinite(value):
            raise ValueError(f"iiwa {what}: refusing to encode non-finite {name} ({value!r})")


def encode_command(pose: CartesianPose) -> bytes:
    """48 bytes for ``pose``; raises ``ValueError`` naming the field if any value is not finite."""
    values = pose.as_tuple()
    _refuse_nonfinite(values, COMMAND_FIELDS, "command")
    return COMMAND_STRUCT.pack(*values)


def decode_command(payload: bytes | bytearray | memoryview) -> CartesianPose:
    if len(payload) != COMMAND_SIZE:
        raise IiwaDecodeError(f"iiwa command: expected {COMMAND_SIZE} bytes, got {len(payload)}", "length")
    values = COMMAND_STRUCT.unpack(payload)
    _check_finite(values, COMMAND_FIELDS, "command")
    return CartesianPose(*values)


def encode_state(state: IiwaState) -> bytes:
    values = state.as_tuple()
    _refuse_nonfinite(values, STATE_FIELDS, "state")
    return STATE_STRUCT.pack(*values)


def decode_state(payload: bytes | bytearray | memoryview) -> IiwaState:
    if len(payload) != STATE_SIZE:
        raise IiwaDecodeError(f"iiwa state: expected {STATE_SIZE} bytes, got {len(payload)}", "length")
    values = STATE_STRUCT.unpack(payload)
    _check_finite(values, STATE_FIELDS, "state")
    return IiwaState(values[0:7], values[7:14], values[14:21], values[21:27])


# --- emulator truth on the backplane ------------------------------------------------------------------

#: The iiwa emulator's internal state each tick (``Keys.truth("iiwa")``): the latest valid commanded
#: position, the servoed (actual) flange position and velocity, the true scheme force it was given
#: by the plant and the scheme force it reports on the wire (after estimation noise and faults).
IIWA_TRUTH = SampleLayout(
    "iiwa_truth",
    (("t_ns", "q"),
     ("cmd_x_m", "d"), ("cmd_y_m", "d"), ("cmd_z_m", "d"),
     ("x_m", "d"), ("y_m", "d"), ("z_m", "d"),
     ("vx_mps", "d"), ("vy_mps", "d"), ("vz_mps", "d"),
     ("force_true_x_N", "d"), ("force_reported_x_N", "d"),
     ("connected", "B")),
)
