"""KUKA LBR iiwa 14 R820 kinematics, pure numpy (no sockets, no clocks, no state).

Chain (the standard KUKA LBR DH table: d = 0.360, 0, 0.420, 0, 0.400, 0, 0.126 m, a = 0,
alpha = -90, 90, 90, -90, -90, 90, 0 deg).  At q = 0 the arm stands straight up and every joint frame
has the base orientation, so the chain reads as a product of elementary rotations about base axes::

    R_flange = Rz(q1) Ry(q2) Rz(q3) Ry(-q4) Rz(q5) Ry(q6) Rz(q7)

with the shoulder (joint 2 axis) at z = 0.360 m, the elbow (joint 4 axis) 0.420 m further along the
upper arm, the wrist centre (joints 5-7 axes intersect) 0.400 m along the forearm and the flange
0.126 m beyond the wrist centre.  Joint 4 turns about -y (that is what alpha_3 = +90 deg does), so the
usual "flange down in front of the robot" configurations have q4 < 0 and q6 > 0.

Orientation on the wire is KUKA ZYX Euler A, B, C: ``R = Rz(A) Ry(B) Rx(C)``.

Inverse kinematics is analytic (spherical shoulder - revolute elbow - spherical wrist, "SRS").  The
redundancy is resolved by the **arm angle** psi: the rotation of the elbow about the shoulder->wrist
axis, measured from the vertical plane through the base axis and the wrist centre (psi = 0 is the
elbow in that plane, which is q3 = 0 for the reference branch).  :func:`inverse` keeps psi fixed at
``elbow`` (default 0 rad) and, among the up to 8 branches (shoulder, elbow, wrist signs) that respect
the joint limits, returns the one closest to ``q_seed`` (joint-space distance, wrist angles wrapped);
so called with the previous solution as seed it changes minimally and never jumps branches without
need.  Reach: the wrist centre must lie between 0.410 m (elbow limit 120 deg) and 0.820 m from the
shoulder; e.g. flange down at z = 0.40 m reaches horizontal radius 0.376..0.802 m.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

D_BASE_SHOULDER_M = 0.360
L_UPPER_ARM_M = 0.420      # shoulder - elbow
L_FOREARM_M = 0.400        # elbow - wrist centre
D_WRIST_FLANGE_M = 0.126

#: iiwa 14 R820 joint limits (rad): +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg
JOINT_LIMITS_RAD = np.deg2rad(np.array([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]))

#: the solution of HOME_POSE at arm angle 0 (flange down at x = 0.576 m); the default seed
DEFAULT_SEED = np.array([0.0, 0.564, 0.0, -1.505, 0.0, 1.072, 0.0])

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


# --- forward kinematics and Jacobian ----------------------------------------------------------------

def _check_q(q: Sequence[float]) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"joint vector must have 7 elements, got shape {q.shape}")
    return q


def _joint_frames(q: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """World axis and a point of each joint, then the flange position and rotation."""
    r = np.eye(3)
    p = np.zeros(3)
    # offset (along the local z) from joint i's point to joint i+1's point
    offsets = (D_BASE_SHOULDER_M, 0.0, L_UPPER_ARM_M, 0.0, L_FOREARM_M, 0.0, D_WRIST_FLANGE_M)
    axes: list[np.ndarray] = []
    points: list[np.ndarray] = []
    elementary = (rot_z, rot_y, rot_z, lambda a: rot_y(-a), rot_z, rot_y, rot_z)
    for i in range(7):
        if i > 0:
            p = p + r[:, 2] * offsets[i - 1]
        axes.append(r @ _LOCAL_AXES[i])
        points.append(p)
        r = r @ elementary[i](q[i])
    p = p + r[:, 2] * offsets[6]
    return axes, points, p, r


def forward(q: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Flange position (m, world) and rotation matrix for joint angles ``q`` (rad)."""
    _, _, p, r = _joint_frames(_check_q(q))
    return p, r


def joint_points(q: Sequence[float]) -> list[np.ndarray]:
    """World positions of base, shoulder, elbow, wrist centre and flange (for plots and tests)."""
    _, pts, p, _ = _joint_frames(_check_q(q))
    return [pts[0], pts[1], pts[3], pts[5], p]


def jacobian(q: Sequence[float]) -> np.ndarray:
    """Geometric Jacobian (6x7, world frame, linear velocity rows first) of the flange."""
    axes, points, p, _ = _joint_frames(_check_q(q))
    jac = np.empty((6, 7))
    for i in range(7):
        jac[0:3, i] = np.cross(axes[i], p - points[i])
        jac[3:6, i] = axes[i]
    return jac


def within_limits(q: Sequence[float], tol_rad: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.asarray(q)) <= JOINT_LIMITS_RAD + tol_rad))


# --- inverse kinematics -----------------------------------------------------------------------------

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


def _reference_elbow_direction(v: np.ndarray, q4: float, q1_fallback: float) -> np.ndarray:
    """Unit upper-arm direction of the arm-angle-0 elbow (q3 = 0) for shoulder->wrist vector ``v``."""
    r_horizontal = math.hypot(v[0], v[1])
    q1_ref = math.atan2(v[1], v[0]) if r_horizontal > 1e-9 else q1_fallback
    phi = math.atan2(r_horizontal, v[2])
    q2_ref = phi - math.atan2(L_FOREARM_M * math.sin(-q4), L_UPPER_ARM_M + L_FOREARM_M * math.cos(q4))
    return rot_z(q1_ref) @ rot_y(q2_ref) @ _EZ


def arm_angle(q: Sequence[float]) -> float:
    """The arm angle psi (rad) of configuration ``q``: what :func:`inverse` needs as ``elbow`` to return it."""
    q = _check_q(q)
    _, points, _, _ = _joint_frames(q)
    shoulder, elbow, wrist = points[1], points[3], points[5]
    v = wrist - shoulder
    u = v / np.linalg.norm(v)
    reference = _reference_elbow_direction(v, float(q[3]), float(q[0]))
    actual = (elbow - shoulder) / L_UPPER_ARM_M
    ref_perp = reference - (reference @ u) * u
    act_perp = actual - (actual @ u) * u
    return math.atan2(float(np.cross(ref_perp, act_perp) @ u), float(ref_perp @ act_perp))


def inverse_all(position_m: Sequence[float], rotation: np.ndarray, elbow: float = 0.0,
                q_seed: Sequence[float] | None = None) -> list[np.ndarray]:
    """Every branch solution (within joint limits) of the pose at arm angle ``elbow`` (rad)."""
    p = np.asarray(position_m, dtype=float)
    rot = np.asarray(rotation, dtype=float)
    if p.shape != (3,) or rot.shape != (3, 3) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(rot))):
        raise KinematicsError("pose must be a finite 3-vector and a finite 3x3 rotation")
    seed = DEFAULT_SEED if q_seed is None else _check_q(q_seed)
    shoulder = np.array([0.0, 0.0, D_BASE_SHOULDER_M])
    wrist = p - D_WRIST_FLANGE_M * rot[:, 2]
    v = wrist - shoulder
    d = float(np.linalg.norm(v))
    d_max = L_UPPER_ARM_M + L_FOREARM_M - _REACH_MARGIN_M
    if d > d_max:
        raise KinematicsError(f"out of reach: wrist centre {d:.4f} m from the shoulder, max {d_max:.4f} m")
    cos_q4 = (d * d - L_UPPER_ARM_M ** 2 - L_FOREARM_M ** 2) / (2.0 * L_UPPER_ARM_M * L_FOREARM_M)
    q4_abs = math.acos(min(1.0, max(-1.0, cos_q4)))
    if q4_abs > JOINT_LIMITS_RAD[3]:
        raise KinematicsError(
            f"too close: wrist centre {d:.4f} m from the shoulder needs |q4| = {math.degrees(q4_abs):.1f} deg "
            f"> {math.degrees(JOINT_LIMITS_RAD[3]):.0f} deg")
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
        # reference plane, q3 = 0: wrist = L1 (sin q2, cos q2) + L2 (sin(q2-q4), cos(q2-q4)) in the plane
        # (the same construction as _reference_elbow_direction)
        q2_ref = phi - math.atan2(L_FOREARM_M * math.sin(-q4), L_UPPER_ARM_M + L_FOREARM_M * math.cos(q4))
        r03 = r_psi @ rot_z(q1_ref) @ rot_y(q2_ref)
        r34 = rot_y(-q4)
        for shoulder_sign in (-1.0, 1.0):
            q1, q2, q3 = _zyz(r03, shoulder_sign, float(seed[0]))
            r47 = (r03 @ r34).T @ rot
            for wrist_sign in (-1.0, 1.0):
                q5, q6, q7 = _zyz(r47, wrist_sign, float(seed[4]))
                q = np.array([q1, q2, q3, q4, q5, q6, q7])
                if within_limits(q):
                    solutions.append(q)
    return solutions


def inverse(pose_m: tuple[Sequence[float], np.ndarray] | Sequence[float], q_seed: Sequence[float] | None = None,
            elbow: float = 0.0) -> np.ndarray:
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
    solutions = inverse_all(position, rotation, elbow, seed)
    if not solutions:
        raise KinematicsError(f"pose at {np.round(np.asarray(position, dtype=float), 4).tolist()} m is only "
                              f"reachable outside the joint limits (arm angle {elbow:.3f} rad)")
    return min(solutions, key=lambda q: float(np.sum((q - seed) ** 2)))
