"""KUKA LBR iiwa kinematics (iiwa 14 R820, iiwa 7 R800), pure numpy (no sockets, no clocks, no state).

Chain (the standard KUKA LBR DH table, a = 0, alpha = -90, 90, 90, -90, -90, 90, 0 deg; d from the
robot model, see :data:`ROBOT_MODELS`):

=============  ===========  ==========  =========  ==================
model          base-shoulder  upper arm   forearm   wrist-bare flange
=============  ===========  ==========  =========  ==================
iiwa14_r820    0.360 m      0.420 m     0.400 m    0.126 m
iiwa7_r800     0.340 m      0.400 m     0.400 m    0.126 m
=============  ===========  ==========  =========  ==================

At q = 0 the arm stands straight up and every joint frame has the base orientation, so the chain reads
as a product of elementary rotations about base axes::

    R_flange = Rz(q1) Ry(q2) Rz(q3) Ry(-q4) Rz(q5) Ry(q6) Rz(q7)

with the shoulder (joint 2 axis) at z = base-shoulder, the elbow (joint 4 axis) one upper arm further,
the wrist centre (joints 5-7 axes intersect) one forearm further and the flange beyond the wrist centre
along the last axis.  Joint 4 turns about -y (that is what alpha_3 = +90 deg does), so the usual
"flange down in front of the robot" configurations have q4 < 0 and q6 > 0.

**The flange frame is Sunrise's**: the bare robot flange plus the configured media flange
(:data:`FLANGES`: +35 mm for the electric, pneumatic and IO media flanges, +61 mm for Touch pneumatic)
or an explicit offset.  The wire's poses are in this frame.  A :class:`Tool` adds a TCP to it (for the
contact point and the reports; the wire does not carry it).

Worked by hand at the application's joint home (0, 30, 0, -80, 0, 70, 0) deg (the arm in the x-z plane,
the flange pointing down: x = L_upper sin 30 + L_fore sin 110, z = d_bs + L_upper cos 30 + L_fore
cos 110 - d_wf):

* iiwa 14 R820, bare flange (0.126 m): (585.877, 0, 460.923) mm;
* iiwa 7 R800, bare flange: (575.877, 0, 423.602) mm; with 0.152 m wrist-to-flange (+26 mm):
  (575.877, 0, 397.602) mm -- the application's Cartesian home (575.87, 0.05, 397.56) mm, (pi, 0, pi).

Orientation on the wire is KUKA ZYX Euler A, B, C: ``R = Rz(A) Ry(B) Rx(C)``.

Inverse kinematics is analytic (spherical shoulder - revolute elbow - spherical wrist, "SRS").  The
redundancy is resolved by the **arm angle** psi: the rotation of the elbow about the shoulder->wrist
axis, measured from the vertical plane through the base axis and the wrist centre (psi = 0 is the
elbow in that plane, which is q3 = 0 for the reference branch).  :meth:`Kinematics.inverse` keeps psi
fixed at ``elbow`` (default 0 rad) and, among the up to 8 branches (shoulder, elbow, wrist signs) that
respect the joint limits, returns the one closest to ``q_seed`` (joint-space distance, wrist angles
wrapped); so called with the previous solution as seed it changes minimally and never jumps branches
without need.  Reach (iiwa 14): the wrist centre must lie between 0.410 m (elbow limit 120 deg) and
0.820 m from the shoulder.

API: :func:`make_kinematics` (from configuration names, with errors naming the key) returns a
:class:`Kinematics` (robot model + flange + tool) with ``forward``, ``forward_tcp``, ``inverse``,
``inverse_all``, ``jacobian``, ``arm_angle``, ``joint_points``, ``within_limits``.  The module-level
functions of the same names are those of :data:`DEFAULT_KINEMATICS` (iiwa 14 R820, no media flange, no
tool): the stock emulator's and the stock harness's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np


@dataclass(frozen=True)
class RobotModel:
    """Link lengths (m) and joint limits (rad) of one LBR iiwa variant (KUKA data sheets)."""

    name: str
    title: str
    d_base_shoulder_m: float
    l_upper_arm_m: float           # shoulder - elbow
    l_forearm_m: float             # elbow - wrist centre
    d_wrist_flange_m: float        # wrist centre - bare robot flange (no media flange)
    joint_limits_deg: tuple[float, ...] = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)

    @property
    def joint_limits_rad(self) -> np.ndarray:
        return np.deg2rad(np.array(self.joint_limits_deg))


#: The robots the bench knows, by configuration name (``[robot] model``, ``--robot-model``).
ROBOT_MODELS: dict[str, RobotModel] = {
    "iiwa14_r820": RobotModel("iiwa14_r820", "LBR iiwa 14 R820", 0.360, 0.420, 0.400, 0.126),
    "iiwa7_r800": RobotModel("iiwa7_r800", "LBR iiwa 7 R800", 0.340, 0.400, 0.400, 0.126),
}
DEFAULT_ROBOT_MODEL = "iiwa14_r820"

#: Media flanges (``[robot] flange``): the distance (m) they add to the flange frame along its z axis.
FLANGES: dict[str, float] = {
    "none": 0.0,
    "media_flange_electric": 0.035,
    "media_flange_pneumatic": 0.035,
    "media_flange_io": 0.035,
    "media_flange_touch_pneumatic": 0.061,
}
DEFAULT_FLANGE = "none"

#: iiwa 14 R820 link lengths (the default model), kept for callers of the module-level API.
D_BASE_SHOULDER_M = ROBOT_MODELS[DEFAULT_ROBOT_MODEL].d_base_shoulder_m
L_UPPER_ARM_M = ROBOT_MODELS[DEFAULT_ROBOT_MODEL].l_upper_arm_m
L_FOREARM_M = ROBOT_MODELS[DEFAULT_ROBOT_MODEL].l_forearm_m
D_WRIST_FLANGE_M = ROBOT_MODELS[DEFAULT_ROBOT_MODEL].d_wrist_flange_m

#: iiwa 14 R820 joint limits (rad): +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg
JOINT_LIMITS_RAD = ROBOT_MODELS[DEFAULT_ROBOT_MODEL].joint_limits_rad

#: the default IK seed: the iiwa 14's solution of HOME_POSE at arm angle 0; it only picks the branch
#: (elbow up, wrist flipped), so it serves every model and flange
DEFAULT_SEED = np.array([0.0, 0.564, 0.0, -1.505, 0.0, 1.072, 0.0])

#: the application's joint home (deg), where it moves (ptp) before the linear move to its Cartesian home
APPLICATION_JOINT_HOME_DEG = (0.0, 30.0, 0.0, -80.0, 0.0, 70.0, 0.0)

#: tiny margin inside the reach boundary (m) so that the elbow is never exactly stretched
_REACH_MARGIN_M = 1e-6

_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])
_EZ = np.array([0.0, 0.0, 1.0])
#: joint axes in each joint's own frame (all frames are base-aligned at q = 0)
_LOCAL_AXES = (_EZ, _EY, _EZ, -_EY, _EZ, _EY, _EZ)


class KinematicsError(ValueError):
    """A pose the arm cannot take: out of reach, or only outside the joint limits."""

# --- elementary rotations and KUKA Euler ------------------------------------------------------------

def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` about the unit vector ``axis``."""
    k = np.asarray(axis, dtype=float)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def euler_zyx_to_matrix(a_rad: float, b_rad: float, c_rad: float) -> np.ndarray:
    """KUKA A, B, C -> rotation matrix ``Rz(A) Ry(B) Rx(C)``."""
    return rot_z(a_rad) @ rot_y(b_rad) @ rot_x(c_rad)


def matrix_to_euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """Rotation matrix -> KUKA (A, B, C) rad, B in [-pi/2, pi/2].  At B = +-pi/2 (gimbal lock) C = 0."""
    sb = -float(r[2, 0])
    cb = math.hypot(float(r[0, 0]), float(r[1, 0]))
    b = math.atan2(sb, cb)
    if cb < 1e-9:
        a = math.atan2(-float(r[0, 1]), float(r[1, 1]))
        return a, b, 0.0
    a = math.atan2(float(r[1, 0]), float(r[0, 0]))
    c = math.atan2(float(r[2, 1]), float(r[2, 2]))
    return a, b, c


def rotation_angle_between(r1: np.ndarray, r2: np.ndarray) -> float:
    """The angle (rad) of the rotation taking ``r1`` to ``r2``."""
    cos_angle = (float(np.trace(r1.T @ r2)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos_angle)))


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of ``r``."""
    angle = math.acos(min(1.0, max(-1.0, (float(np.trace(r)) - 1.0) / 2.0)))
    if angle < 1e-9:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if math.pi - angle < 1e-6:
        # near pi: axis from the symmetric part (the skew part vanishes)
        m = (r + np.eye(3)) / 2.0
        k = np.sqrt(np.clip(np.diag(m), 0.0, None))
        i = int(np.argmax(k))
        k = m[:, i] / k[i]
        return k / np.linalg.norm(k) * angle
    return w / (2.0 * math.sin(angle)) * angle


# --- tool -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Tool:
    """A tool on the flange: its TCP relative to the flange frame (position m, KUKA A, B, C rad)."""

    name: str = "none"
    tcp_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_abc_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        values = (*self.tcp_m, *self.tcp_abc_rad)
        if len(self.tcp_m) != 3 or len(self.tcp_abc_rad) != 3 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"tool {self.name!r}: TCP must be 3 finite coordinates and 3 finite angles")

    @property
    def rotation(self) -> np.ndarray:
        return euler_zyx_to_matrix(*self.tcp_abc_rad)


NO_TOOL = Tool()


# --- one configured arm -----------------------------------------------------------------------------

def _check_q(q: Sequence[float]) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"joint vector must have 7 elements, got shape {q.shape}")
    return q


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _zyz(r: np.ndarray, sign: float, seed_first: float) -> tuple[float, float, float]:
    """Angles (a, b, c) with r = Rz(a) Ry(b) Rz(c), sign(b) = ``sign``.  Singular b: a from the seed."""
    b = sign * math.acos(min(1.0, max(-1.0, float(r[2, 2]))))
    sb = math.sin(b)
    if abs(sb) < 1e-9:
        a = seed_first
        rest = rot_z(a).T @ r @ rot_y(b).T  # = Rz(c) up to the singular b
        c = math.atan2(float(rest[1, 0]), float(rest[0, 0]))
        return a, b, c
    a = math.atan2(float(r[1, 2]) / sb, float(r[0, 2]) / sb)
    c = math.atan2(float(r[2, 1]) / sb, -float(r[2, 0]) / sb)
    return a, b, c


_ELEMENTARY = (rot_z, rot_y, rot_z, lambda a: rot_y(-a), rot_z, rot_y, rot_z)


@dataclass(frozen=True)
class Kinematics:
    """A robot model with its media flange (``flange_offset_m`` along the flange z) and tool."""

    model: RobotModel = ROBOT_MODELS[DEFAULT_ROBOT_MODEL]
    flange_offset_m: float = 0.0
    tool: Tool = field(default=NO_TOOL)
    flange_name: str = DEFAULT_FLANGE       # what the offset came from (for messages): a FLANGES key or "custom"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.flange_offset_m) and 0.0 <= self.flange_offset_m <= 0.5):
            raise ValueError(f"flange offset must be 0..500 mm, got {self.flange_offset_m * 1000.0!r} mm")

    @property
    def wrist_to_flange_m(self) -> float:
        """Wrist centre to Sunrise's flange frame: bare flange plus media flange."""
        return self.model.d_wrist_flange_m + self.flange_offset_m

    @property
    def joint_limits_rad(self) -> np.ndarray:
        return self.model.joint_limits_rad

    def describe(self) -> str:
        flange = ("no media flange" if self.flange_offset_m == 0.0 else
                  f"{self.flange_name} (+{self.flange_offset_m * 1000.0:.1f} mm)")
        tool = "no tool" if self.tool == NO_TOOL else (
            f"tool {self.tool.name!r} (TCP {np.round(np.array(self.tool.tcp_m) * 1000.0, 1).tolist()} mm)")
        return (f"{self.model.title}, {flange}: wrist to flange frame {self.wrist_to_flange_m * 1000.0:.1f} mm; "
                f"{tool}")

    # --- forward kinematics and Jacobian --------------------------------------------------------
    def _joint_frames(self, q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
        """World axis and a point of each joint, then the flange position and rotation."""
        m = self.model
        r = np.eye(3)
        p = np.zeros(3)
        # offset (along the local z) from joint i's point to joint i+1's point
        offsets = (m.d_base_shoulder_m, 0.0, m.l_upper_arm_m, 0.0, m.l_forearm_m, 0.0, self.wrist_to_flange_m)
        axes: list[np.ndarray] = []
        points: list[np.ndarray] = []
        for i in range(7):
            if i > 0:
                p = p + r[:, 2] * offsets[i - 1]
            axes.append(r @ _LOCAL_AXES[i])
            points.append(p)
            r = r @ _ELEMENTARY[i](q[i])
        p = p + r[:, 2] * offsets[6]
        return axes, points, p, r

    def forward(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Flange frame (media flange included) position (m, world) and rotation for joints ``q`` (rad)."""
        _, _, p, r = self._joint_frames(_check_q(q))
        return p, r

    def forward_tcp(self, q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """The tool's TCP position (m, world) and rotation."""
        p, r = self.forward(q)
        return p + r @ np.asarray(self.tool.tcp_m, dtype=float), r @ self.tool.rotation

    def joint_points(self, q: Sequence[float]) -> list[np.ndarray]:
        """World positions of base, shoulder, elbow, wrist centre and flange (for plots and tests)."""
        _, pts, p, _ = self._joint_frames(_check_q(q))
        return [pts[0], pts[1], pts[3], pts[5], p]

    def jacobian(self, q: Sequence[float], frame: str = "flange") -> np.ndarray:
        """Geometric Jacobian (6x7, world frame, linear velocity rows first) of the flange or ``"tcp"``."""
        q = _check_q(q)
        axes, points, p, r = self._joint_frames(q)
        if frame == "tcp":
            p = p + r @ np.asarray(self.tool.tcp_m, dtype=float)
        elif frame != "flange":
            raise ValueError(f"jacobian frame must be 'flange' or 'tcp', got {frame!r}")
        jac = np.empty((6, 7))
        for i in range(7):
            jac[0:3, i] = np.cross(axes[i], p - points[i])
            jac[3:6, i] = axes[i]
        return jac

    def within_limits(self, q: Sequence[float], tol_rad: float = 1e-9) -> bool:
        return bool(np.all(np.abs(np.asarray(q)) <= self.joint_limits_rad + tol_rad))

    # --- inverse kinematics ---------------------------------------------------------------------
    def _reference_q2(self, phi: float, q4: float) -> float:
        """Shoulder angle of the arm-angle-0 elbow (q3 = 0) in the vertical plane: wrist = L1 (sin q2,
        cos q2) + L2 (sin(q2-q4), cos(q2-q4)) in that plane."""
        m = self.model
        return phi - math.atan2(m.l_forearm_m * math.sin(-q4), m.l_upper_arm_m + m.l_forearm_m * math.cos(q4))

    def _reference_elbow_direction(self, v: np.ndarray, q4: float, q1_fallback: float) -> np.ndarray:
        """Unit upper-arm direction of the arm-angle-0 elbow (q3 = 0) for shoulder->wrist vector ``v``."""
        r_horizontal = math.hypot(v[0], v[1])
        q1_ref = math.atan2(v[1], v[0]) if r_horizontal > 1e-9 else q1_fallback
        phi = math.atan2(r_horizontal, v[2])
        return rot_z(q1_ref) @ rot_y(self._reference_q2(phi, q4)) @ _EZ

    def arm_angle(self, q: Sequence[float]) -> float:
        """The arm angle psi (rad) of configuration ``q``: what :meth:`inverse` needs as ``elbow`` to return it."""
        q = _check_q(q)
        _, points, _, _ = self._joint_frames(q)
        shoulder, elbow, wrist = points[1], points[3], points[5]
        v = wrist - shoulder
        u = v / np.linalg.norm(v)
        reference = self._reference_elbow_direction(v, float(q[3]), float(q[0]))
        actual = (elbow - shoulder) / self.model.l_upper_arm_m
        ref_perp = reference - (reference @ u) * u
        act_perp = actual - (actual @ u) * u
        return math.atan2(float(np.cross(ref_perp, act_perp) @ u), float(ref_perp @ act_perp))

    def inverse_all(self, position_m: Sequence[float], rotation: np.ndarray, elbow: float = 0.0,
                    q_seed: Sequence[float] | None = None) -> list[np.ndarray]:
        """Every branch solution (within joint limits) of the flange pose at arm angle ``elbow`` (rad)."""
        m = self.model
        p = np.asarray(position_m, dtype=float)
        rot = np.asarray(rotation, dtype=float)
        if p.shape != (3,) or rot.shape != (3, 3) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(rot))):
            raise KinematicsError("pose must be a finite 3-vector and a finite 3x3 rotation")
        seed = DEFAULT_SEED if q_seed is None else _check_q(q_seed)
        shoulder = np.array([0.0, 0.0, m.d_base_shoulder_m])
        wrist = p - self.wrist_to_flange_m * rot[:, 2]
        v = wrist - shoulder
        d = float(np.linalg.norm(v))
        d_max = m.l_upper_arm_m + m.l_forearm_m - _REACH_MARGIN_M
        if d > d_max:
            raise KinematicsError(f"out of reach: wrist centre {d:.4f} m from the shoulder, max {d_max:.4f} m")
        cos_q4 = (d * d - m.l_upper_arm_m ** 2 - m.l_forearm_m ** 2) / (2.0 * m.l_upper_arm_m * m.l_forearm_m)
        q4_abs = math.acos(min(1.0, max(-1.0, cos_q4)))
        limits = self.joint_limits_rad
        if q4_abs > limits[3]:
            raise KinematicsError(
                f"too close: wrist centre {d:.4f} m from the shoulder needs |q4| = {math.degrees(q4_abs):.1f} deg "
                f"> {math.degrees(limits[3]):.0f} deg")
        u = v / d
        r_psi = rot_axis(u, elbow)
        r_horizontal = math.hypot(v[0], v[1])
        # base rotation of the reference plane; on the base axis (wrist straight above the shoulder) any
        # plane will do: take the seed's
        q1_ref = math.atan2(v[1], v[0]) if r_horizontal > 1e-9 else float(seed[0])
        phi = math.atan2(r_horizontal, v[2])
        solutions: list[np.ndarray] = []
        for elbow_sign in (-1.0, 1.0):
            q4 = elbow_sign * q4_abs
            r03 = r_psi @ rot_z(q1_ref) @ rot_y(self._reference_q2(phi, q4))
            r34 = rot_y(-q4)
            for shoulder_sign in (-1.0, 1.0):
                q1, q2, q3 = _zyz(r03, shoulder_sign, float(seed[0]))
                r47 = (r03 @ r34).T @ rot
                for wrist_sign in (-1.0, 1.0):
                    q5, q6, q7 = _zyz(r47, wrist_sign, float(seed[4]))
                    q = np.array([q1, q2, q3, q4, q5, q6, q7])
                    if self.within_limits(q):
                        solutions.append(q)
        return solutions

    def inverse(self, pose_m: tuple[Sequence[float], np.ndarray] | Sequence[float],
                q_seed: Sequence[float] | None = None, elbow: float = 0.0) -> np.ndarray:
        """Joint angles (rad) for a flange pose at arm angle ``elbow`` (rad), closest to ``q_seed``.

        ``pose_m`` is either ``(position_m, rotation_matrix)`` or ``(x_m, y_m, z_m, A, B, C)`` (KUKA Euler).
        Raises :class:`KinematicsError` if the pose is out of reach or only reachable outside the limits.
        """
        if len(pose_m) == 2:
            position, rotation = pose_m  # type: ignore[misc]
        else:
            values = [float(v) for v in pose_m]  # type: ignore[union-attr]
            if len(values) != 6:
                raise ValueError("pose must be (position, rotation) or 6 values x, y, z (m), A, B, C (rad)")
            position, rotation = values[0:3], euler_zyx_to_matrix(*values[3:6])
        seed = DEFAULT_SEED if q_seed is None else _check_q(q_seed)
        solutions = self.inverse_all(position, rotation, elbow, seed)
        if not solutions:
            raise KinematicsError(f"pose at {np.round(np.asarray(position, dtype=float), 4).tolist()} m is only "
                                  f"reachable outside the joint limits (arm angle {elbow:.3f} rad)")
        return min(solutions, key=lambda q: float(np.sum((q - seed) ** 2)))


# --- from configuration -----------------------------------------------------------------------------

def make_tool(value: str | Mapping | Tool | None) -> Tool:
    """A :class:`Tool` from ``None``/``"none"`` or a table ``{name, tcp_mm = [x, y, z], tcp_abc_deg = [A, B, C]}``."""
    if value is None or value == "none":
        return NO_TOOL
    if isinstance(value, Tool):
        return value
    if not isinstance(value, Mapping):
        raise ValueError(f"tool: expected \"none\" or a table {{name, tcp_mm, tcp_abc_deg}}, got {value!r}")
    unknown = set(value) - {"name", "tcp_mm", "tcp_abc_deg"}
    if unknown:
        raise ValueError(f"tool: unknown key(s) {sorted(unknown)} (allowed: name, tcp_mm, tcp_abc_deg)")
    name = value.get("name", "tool")
    if not isinstance(name, str) or not name:
        raise ValueError(f"tool.name: expected a non-empty string, got {name!r}")

    def triple(key: str) -> tuple[float, float, float]:
        v = value.get(key, (0.0, 0.0, 0.0))
        if (not isinstance(v, (list, tuple)) or len(v) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
            raise ValueError(f"tool.{key}: expected 3 finite numbers, got {v!r}")
        return float(v[0]), float(v[1]), float(v[2])

    tcp = tuple(x / 1000.0 for x in triple("tcp_mm"))
    abc = tuple(math.radians(x) for x in triple("tcp_abc_deg"))
    return Tool(name, tcp, abc)  # type: ignore[arg-type]


def make_kinematics(model: str | None = None, flange: str | None = None, flange_offset_mm: float | None = None,
                    tool: str | Mapping | Tool | None = None) -> Kinematics:
    """The :class:`Kinematics` of configuration names: ``model`` (a :data:`ROBOT_MODELS` key, default
    iiwa14_r820), ``flange`` (a :data:`FLANGES` key, default none) *or* an explicit ``flange_offset_mm``,
    and ``tool``.  ``ValueError`` naming the key and the accepted values."""
    model = DEFAULT_ROBOT_MODEL if model is None else model
    if model not in ROBOT_MODELS:
        raise ValueError(f"robot model {model!r} unknown; expected one of {', '.join(ROBOT_MODELS)}")
    if flange is not None and flange_offset_mm is not None:
        raise ValueError(f"give either a flange ({flange!r}) or flange_offset_mm ({flange_offset_mm!r}), not both")
    if flange_offset_mm is not None:
        if (isinstance(flange_offset_mm, bool) or not isinstance(flange_offset_mm, (int, float))
                or not math.isfinite(flange_offset_mm) or not 0.0 <= flange_offset_mm <= 500.0):
            raise ValueError(f"flange_offset_mm: expected a number 0..500 (mm), got {flange_offset_mm!r}")
        named = [n for n, off in FLANGES.items() if abs(off * 1000.0 - flange_offset_mm) < 1e-9]
        return Kinematics(ROBOT_MODELS[model], flange_offset_mm / 1000.0, make_tool(tool),
                          named[0] if named else "custom")
    flange = DEFAULT_FLANGE if flange is None else flange
    if flange not in FLANGES:
        raise ValueError(f"flange {flange!r} unknown; expected one of {', '.join(FLANGES)} "
                         f"(or an explicit flange_offset_mm)")
    return Kinematics(ROBOT_MODELS[model], FLANGES[flange], make_tool(tool), flange)


def flange_names_for_offset(offset_m: float, tol_m: float = 0.001) -> list[str]:
    """The :data:`FLANGES` whose offset is within ``tol_m`` of ``offset_m``."""
    return [name for name, off in FLANGES.items() if abs(off - offset_m) <= tol_m]


# --- the default arm (iiwa 14 R820, no media flange, no tool): the module-level API ---------------

DEFAULT_KINEMATICS = Kinematics()


def forward(q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Flange position (m, world) and rotation matrix of the default arm for joint angles ``q`` (rad)."""
    return DEFAULT_KINEMATICS.forward(q)


def joint_points(q: Sequence[float]) -> list[np.ndarray]:
    return DEFAULT_KINEMATICS.joint_points(q)


def jacobian(q: Sequence[float]) -> np.ndarray:
    """Geometric Jacobian (6x7, world frame, linear velocity rows first) of the default arm's flange."""
    return DEFAULT_KINEMATICS.jacobian(q)


def within_limits(q: Sequence[float], tol_rad: float = 1e-9) -> bool:
    return DEFAULT_KINEMATICS.within_limits(q, tol_rad)


def arm_angle(q: Sequence[float]) -> float:
    return DEFAULT_KINEMATICS.arm_angle(q)


def inverse_all(position_m: Sequence[float], rotation: np.ndarray, elbow: float = 0.0,
                q_seed: Sequence[float] | None = None) -> list[np.ndarray]:
    return DEFAULT_KINEMATICS.inverse_all(position_m, rotation, elbow, q_seed)


def inverse(pose_m: tuple[Sequence[float], np.ndarray] | Sequence[float], q_seed: Sequence[float] | None = None,
            elbow: float = 0.0) -> np.ndarray:
    """:meth:`Kinematics.inverse` of the default arm."""
    return DEFAULT_KINEMATICS.inverse(pose_m, q_seed, elbow)


def _joint_frames(q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """The default arm's joint axes and points, flange position and rotation (the emulator's plots)."""
    return DEFAULT_KINEMATICS._joint_frames(_check_q(q))
