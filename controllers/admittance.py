"""Admittance controllers (paper eq. 3): V_a(s)/F(s) = 1/(M s^2 + B s + K).

* :class:`RobotAdmittance` — the position-based admittance of the robot: the admittance output v_ar
  is subtracted from the desired velocity, ``v = v_xd - v_ar`` (paper Fig. 2/4).
* :class:`CraneAdmittance` — turns the measured contact force into the crane's velocity command v_ac.

Both are pure discrete-time blocks with explicit state and ``step(dt_s, ...)``; the discretisation is
forward Euler (the paper's Simulink ode1) by default, Tustin on request.  Steady state: v_a = F/K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rcbench.controllers.discretization import LinearBlock
from rcbench.validate import check_finite, check_nonnegative, check_positive


@dataclass(frozen=True)
class AdmittanceParams:
    """Virtual mass M (kg), damping B (N s/m) and stiffness K (N/m) of an admittance."""

    M: float
    B: float
    K: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "M", check_positive("M (virtual mass, kg)", self.M))
        object.__setattr__(self, "B", check_nonnegative("B (damping, N s/m)", self.B))
        object.__setattr__(self, "K", check_positive("K (stiffness, N/m)", self.K))

    @property
    def omega_n(self) -> float:
        """Natural frequency sqrt(K/M), rad/s."""
        return math.sqrt(self.K / self.M)

    @property
    def zeta(self) -> float:
        """Damping ratio B / (2 sqrt(M K))."""
        return self.B / (2.0 * math.sqrt(self.M * self.K))

    @classmethod
    def critically_damped(cls, M: float, K: float) -> "AdmittanceParams":
        """B = 2 sqrt(M K) (paper eq. 7)."""
        return cls(M, 2.0 * math.sqrt(check_positive("M", M) * check_positive("K", K)), K)

    @classmethod
    def from_omega_zeta(cls, M: float, omega_n: float, zeta: float) -> "AdmittanceParams":
        """K = M omega_n^2, B = 2 zeta omega_n M."""
        M = check_positive("M", M)
        omega_n = check_positive("omega_n", omega_n)
        zeta = check_nonnegative("zeta", zeta)
        return cls(M, 2.0 * zeta * omega_n * M, M * omega_n ** 2)


class Admittance:
    """F (N) -> v_a (m/s) through 1/(M s^2 + B s + K)."""

    def __init__(self, params: AdmittanceParams, method: str = "euler") -> None:
        self.params = params
        self._block = LinearBlock((1.0,), (params.M, params.B, params.K), method)
        self.velocity_mps = 0.0

    @property
    def method(self) -> str:
        return self._block.method

    def step(self, dt_s: float, force_N: float) -> float:
        """The admittance velocity for the force measured this step (N)."""
        check_finite("force_N", force_N)
        self.velocity_mps = self._block.step(dt_s, force_N)
        return self.velocity_mps

    def steady_state_mps(self, force_N: float) -> float:
        return force_N / self.params.K

    def reset(self) -> None:
        self._block.reset()
        self.velocity_mps = 0.0


class RobotAdmittance(Admittance):
    """Position-based admittance of the robot: commanded velocity v = v_xd - v_ar."""

    def command(self, dt_s: float, v_xd_mps: float, force_N: float) -> tuple[float, float]:
        """(v_cmd, v_ar) for the desired velocity and measured force of this step."""
        check_finite("v_xd_mps", v_xd_mps)
        v_ar = self.step(dt_s, force_N)
        return v_xd_mps - v_ar, v_ar


class CraneAdmittance(Admittance):
    """Crane admittance: measured force -> crane velocity command v_ac."""
