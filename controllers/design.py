"""Design maths of the scheme (paper section III): natural frequency and damping, critical damping, the
robot loop's characteristic polynomial and root locus over K_r, the crane's roots, and the two-mass
Routh–Hurwitz check of the whole scheme.

The robot polynomial (paper eq. 5) is c1 s^4 + c2 s^3 + c3 s^2 + c4 s + c5 with c1 = tau_r M_r,
c2 = tau_r B_r + M_r, c3 = tau_r K_r + B_r, c5 = K_e.  The paper PRINTS c4 = tau_r K_e + K_r; deriving
the block diagram (x_r = 1/(s(tau_r s + 1)) (v_xd - F/(M s^2 + B s + K)), F = K_e x_r) gives
c4 = K_r.  The paper's numbers (critical K_r = 85.49) follow the printed form, so that is the default
(``form="printed"``); ``form="derived"`` gives the block diagram's own polynomial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcbench.controllers.admittance import AdmittanceParams
from rcbench.validate import check_positive

FORMS = ("printed", "derived")
IMAG_TOL = 1e-6   # roots with |Im| below this (relative to their magnitude) count as real


def robot_characteristic_polynomial(robot: AdmittanceParams, K_e: float, tau_r_s: float,
                                    form: str = "printed") -> np.ndarray:
    """[c1, c2, c3, c4, c5] of the position-based admittance loop (highest power first)."""
    check_positive("K_e", K_e)
    check_positive("tau_r_s", tau_r_s)
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    M, B, K = robot.M, robot.B, robot.K
    c4 = tau_r_s * K_e + K if form == "printed" else K
    return np.array([tau_r_s * M, tau_r_s * B + M, tau_r_s * K + B, c4, K_e])


def roots_sorted(coefficients) -> np.ndarray:
    r = np.roots(coefficients)
    return r[np.lexsort((r.imag, -r.real))]


def is_stable(roots: np.ndarray) -> bool:
    return bool(np.all(roots.real < 0))


def all_real(roots: np.ndarray) -> bool:
    return bool(np.all(np.abs(roots.imag) <= IMAG_TOL * np.maximum(1.0, np.abs(roots))))


@dataclass
class RootLocus:
    """Roots of the robot polynomial over a sweep of K_r with B_r = 2 sqrt(M_r K_r)."""

    K_values: np.ndarray
    roots: np.ndarray            # shape (len(K_values), 4)
    critical_K: float | None     # max Re(root) crosses 0 (unstable below)
    first_all_real_K: float | None
    M_r: float
    K_e: float
    tau_r_s: float
    form: str


def _robot_roots_critically_damped(M_r, K_r, K_e, tau_r_s, form):
    return np.roots(robot_characteristic_polynomial(AdmittanceParams.critically_damped(M_r, K_r), K_e, tau_r_s, form))


def _batch_roots(coefficients: np.ndarray) -> np.ndarray:
    """Roots of many polynomials at once: eigenvalues of their companion matrices (what np.roots does)."""
    c = coefficients / coefficients[:, :1]
    n = c.shape[1] - 1
    companion = np.zeros((len(c), n, n))
    companion[:, 0, :] = -c[:, 1:]
    companion[:, 1:, :-1] = np.eye(n - 1)
    return np.linalg.eigvals(companion)


def _bisect(predicate, lo: float, hi: float, iterations: int = 60) -> float:
    """Smallest x in [lo, hi] where predicate turns True (predicate(lo) False, predicate(hi) True)."""
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if predicate(mid):
            hi = mid
        else:
            lo = mid
    return hi


def robot_root_locus(M_r: float = 10.0, K_e: float = 500.0, tau_r_s: float = 0.02,
                     K_values=None, form: str = "printed") -> RootLocus:
    """The paper's sweep (K_r = 1, 2, ..., 100000 by default), with the critical K_r and the first K_r
    with all roots real refined by bisection between sweep points."""
    K_values = np.arange(1.0, 100001.0) if K_values is None else np.asarray(K_values, dtype=float)
    if K_values.ndim != 1 or len(K_values) < 2 or np.any(K_values <= 0) or not np.all(np.isfinite(K_values)):
        raise ValueError("K_values must be a 1-D sweep of at least two finite values > 0")
    robot_characteristic_polynomial(AdmittanceParams.critically_damped(M_r, K_values[0]), K_e, tau_r_s, form)  # validate
    B = 2.0 * np.sqrt(M_r * K_values)
    c4 = tau_r_s * K_e + K_values if form == "printed" else K_values
    coefficients = np.column_stack([np.full_like(K_values, tau_r_s * M_r), tau_r_s * B + M_r,
                                    tau_r_s * K_values + B, c4, np.full_like(K_values, K_e)])
    roots = _batch_roots(coefficients)
    max_real = roots.real.max(axis=1)
    stable = max_real < 0
    real = np.array([all_real(r) for r in roots])

    def first_transition(flags, predicate):
        idx = np.flatnonzero(~flags[:-1] & flags[1:])
        if len(idx) == 0:
            return None if not flags[0] else float(K_values[0])
        i = idx[0]
        return _bisect(predicate, K_values[i], K_values[i + 1])

    critical = first_transition(
        stable, lambda K: is_stable(_robot_roots_critically_damped(M_r, K, K_e, tau_r_s, form)))
    first_real = first_transition(
        real, lambda K: all_real(_robot_roots_critically_damped(M_r, K, K_e, tau_r_s, form)))
    return RootLocus(K_values, roots, critical, first_real, M_r, K_e, tau_r_s, form)


def crane_characteristic_polynomial(crane: AdmittanceParams, tau_c_s: float) -> np.ndarray:
    """s (tau_c s + 1)(M_c s^2 + B_c s + K_c): denominator of X_c/F (paper eq. 6)."""
    check_positive("tau_c_s", tau_c_s)
    return np.polymul(np.polymul([1.0, 0.0], [tau_c_s, 1.0]), [crane.M, crane.B, crane.K])


def crane_roots(crane: AdmittanceParams, tau_c_s: float) -> np.ndarray:
    return roots_sorted(crane_characteristic_polynomial(crane, tau_c_s))


@dataclass(frozen=True)
class RouthHurwitz:
    """Two-mass model X_c/F_r = K_e / (s^4 + a1 s^3 + a2 s^2 + a3 s + a4) (paper eq. 9) and its verdict."""

    a1: float
    a2: float
    a3: float
    a4: float

    @property
    def lhs(self) -> float:
        return self.a1 * self.a2 * self.a3

    @property
    def rhs(self) -> float:
        return self.a3 ** 2 + self.a1 ** 2 * self.a4

    @property
    def conditions(self) -> dict[str, bool]:
        return {"a1 > 0": self.a1 > 0, "a3 > 0": self.a3 > 0, "a4 > 0": self.a4 > 0,
                "a1 a2 a3 > a3^2 + a1^2 a4": self.lhs > self.rhs}

    @property
    def stable(self) -> bool:
        return all(self.conditions.values())

    def roots(self) -> np.ndarray:
        return roots_sorted([1.0, self.a1, self.a2, self.a3, self.a4])


def two_mass_coefficients(robot: AdmittanceParams, crane: AdmittanceParams, K_e: float) -> RouthHurwitz:
    """a1..a4 exactly as printed in the paper (eq. 9)."""
    check_positive("K_e", K_e)
    Mr, Br, Kr = robot.M, robot.B, robot.K
    Mc, Bc, Kc = crane.M, crane.B, crane.K
    d = Mr * Mc
    return RouthHurwitz(
        a1=(Mr * Bc + Br * Mc) / d,
        a2=(Mr * Kc + Mr * K_e + Br * Bc + Kr * Mc - K_e * Mc) / d,
        a3=(Br * Kc + Br * K_e + Kr * Bc - K_e * Bc) / d,
        a4=(Kr * Kc + Kr * K_e - K_e * Kc) / d,
    )


@dataclass(frozen=True)
class EulerStability:
    """Forward-Euler stability of an admittance at step dt: every |1 + lambda dt| < 1."""

    dt_s: float
    continuous_poles: tuple[complex, ...]
    discrete_pole_magnitudes: tuple[float, ...]

    @property
    def stable(self) -> bool:
        return all(m < 1.0 for m in self.discrete_pole_magnitudes)

    @property
    def margin(self) -> float:
        """1 - max |z|: near 0 means a slowly decaying alternating mode at the loop rate."""
        return 1.0 - max(self.discrete_pole_magnitudes)


def euler_stability(params: AdmittanceParams, dt_s: float) -> EulerStability:
    check_positive("dt_s", dt_s)
    poles = np.roots([params.M, params.B, params.K])
    return EulerStability(dt_s, tuple(complex(p) for p in poles), tuple(float(abs(1 + p * dt_s)) for p in poles))


# --- the paper's three numerical examples -------------------------------------------------------

PAPER_VALUES = {
    "robot_critical_K_r": 85.49,
    "robot_first_all_real_K_r": 487.178,
    "crane_roots": (0.0, -32.5536, -30.6857, -10.0107),
    "a1": 92.3, "a2": 3461.2, "a3": 52050.0, "a4": 250000.0,
    "rh_lhs": 1.6e10, "rh_rhs": 4.8e9,
}
EXAMPLE_ROBOT = AdmittanceParams(M=10.0, B=283.0, K=2000.0)     # B = 2 sqrt(10*2000) = 282.8 -> 283
EXAMPLE_CRANE = AdmittanceParams(M=1.0, B=64.0, K=1000.0)       # B = 2 sqrt(1000) = 63.2 -> 64
EXAMPLE_K_E = 500.0
EXAMPLE_TAU_R_S = 0.02
EXAMPLE_TAU_C_S = 0.1
