"""Offline simulation of the collaboration scheme (paper section IV-A, Fig. 6 block diagram).

Robot: v = v_xd - v_ar, velocity loop 1/(tau_r s + 1), x_r = integral of v_r.
Crane: v_ac = crane admittance of F, velocity loop 1/(tau_c s + 1), x_c = integral of v_c.
Interaction: the design model F = K_e (x_r - x_c), or any plant with ``step(dt_s, x_r, x_c) -> F``
(e.g. :class:`rcbench.controllers.plant.DynamicPendulum`).  Fixed step, forward Euler by default —
exactly what Simulink's ode1 does with the same blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from rcbench.controllers.admittance import AdmittanceParams, CraneAdmittance, RobotAdmittance
from rcbench.controllers.baseline import VelocityControlBaseline
from rcbench.controllers.discretization import LinearBlock
from rcbench.validate import check_positive
from rcbench.controllers.trajectory import Trapezoid


class Plant(Protocol):
    def step(self, dt_s: float, ee_x_m: float, trolley_x_m: float) -> float: ...


@dataclass(frozen=True)
class SchemeParams:
    """Everything the scheme's design model needs (paper symbols)."""

    robot: AdmittanceParams
    crane: AdmittanceParams
    K_e: float
    tau_r_s: float = 0.02
    tau_c_s: float = 0.1

    def __post_init__(self) -> None:
        check_positive("K_e (environment stiffness, N/m)", self.K_e)
        check_positive("tau_r_s", self.tau_r_s)
        check_positive("tau_c_s", self.tau_c_s)

    def steady_state_force_N(self, v_mps: float) -> float:
        """Cruise force when robot and crane move together at v_xd: F = v K_r K_c / (K_r + K_c)."""
        Kr, Kc = self.robot.K, self.crane.K
        return v_mps * Kr * Kc / (Kr + Kc)

    def steady_state_robot_speed_mps(self, v_mps: float) -> float:
        """v_xr = v_xd - F/K_r = v_xd K_r / (K_r + K_c) at cruise."""
        return v_mps * self.robot.K / (self.robot.K + self.crane.K)

    @property
    def force_decay_time_constant_s(self) -> float:
        """After the motion F decays as exp(-t/T), T = 1 / (K_e (1/K_r + 1/K_c)) (quasi-static)."""
        return 1.0 / (self.K_e * (1.0 / self.robot.K + 1.0 / self.crane.K))


#: The paper's section IV-A simulation.
PAPER_SIMULATION = SchemeParams(
    robot=AdmittanceParams(M=10.0, B=2000.0, K=60000.0),
    crane=AdmittanceParams(M=1.0, B=500.0, K=1000.0),
    K_e=500.0, tau_r_s=0.02, tau_c_s=0.1,
)
PAPER_SIMULATION_PROFILE = Trapezoid(v_peak_mps=0.1)   # the default shape (design.md §1), 20 s
#: The paper's section IV-B experiment (the acceptance suite's parameters).
PAPER_EXPERIMENT = SchemeParams(
    robot=AdmittanceParams(M=10.0, B=1000.0, K=2000.0),
    crane=AdmittanceParams(M=1.0, B=500.0, K=600.0),
    K_e=200.0, tau_r_s=0.02, tau_c_s=0.1,
)
PAPER_EXPERIMENT_PEAKS_MPS = (0.15, 0.09, 0.045)


@dataclass
class SimResult:
    """Every signal of a run, one numpy array each (SI units)."""

    t_s: np.ndarray
    v_xd_mps: np.ndarray
    v_cmd_mps: np.ndarray
    v_xr_mps: np.ndarray
    x_r_m: np.ndarray
    force_N: np.ndarray
    v_ar_mps: np.ndarray
    v_ac_mps: np.ndarray
    v_c_mps: np.ndarray
    x_c_m: np.ndarray
    label: str = ""

    def signals(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "label"}

    def summary(self) -> dict[str, float]:
        return {
            "peak_force_N": float(np.max(np.abs(self.force_N))),
            "peak_v_ac_mps": float(np.max(self.v_ac_mps)),
            "peak_v_xr_mps": float(np.max(self.v_xr_mps)),
            "peak_v_c_mps": float(np.max(self.v_c_mps)),
            "final_x_r_m": float(self.x_r_m[-1]),
            "final_x_c_m": float(self.x_c_m[-1]),
            "final_offset_m": float(self.x_r_m[-1] - self.x_c_m[-1]),
        }


def _lag(tau_s: float, method: str) -> LinearBlock:
    return LinearBlock((1.0,), (tau_s, 1.0), method)


def simulate_scheme(params: SchemeParams, profile: Trapezoid, dt_s: float = 0.004, method: str = "euler",
                    plant: Plant | None = None, duration_s: float | None = None) -> SimResult:
    """The admittance scheme: robot and crane coupled only through the interaction force F."""
    check_positive("dt_s", dt_s)
    duration_s = profile.duration_s if duration_s is None else check_positive("duration_s", duration_s)
    n = int(round(duration_s / dt_s)) + 1
    robot = RobotAdmittance(params.robot, method)
    crane = CraneAdmittance(params.crane, method)
    robot_loop, crane_loop = _lag(params.tau_r_s, method), _lag(params.tau_c_s, method)
    out = {name: np.zeros(n) for name in ("t", "vxd", "v", "vr", "xr", "F", "var", "vac", "vc", "xc")}
    x_r = x_c = 0.0
    K_e = params.K_e
    for k in range(n):
        t = k * dt_s
        F = K_e * (x_r - x_c) if plant is None else plant.step(dt_s, x_r, x_c)
        v_xd = profile.velocity(t)
        v, v_ar = robot.command(dt_s, v_xd, F)
        v_r = robot_loop.step(dt_s, v)
        v_ac = crane.step(dt_s, F)
        v_c = crane_loop.step(dt_s, v_ac)
        for key, value in (("t", t), ("vxd", v_xd), ("v", v), ("vr", v_r), ("xr", x_r), ("F", F),
                           ("var", v_ar), ("vac", v_ac), ("vc", v_c), ("xc", x_c)):
            out[key][k] = value
        x_r += dt_s * v_r
        x_c += dt_s * v_c
    return SimResult(out["t"], out["vxd"], out["v"], out["vr"], out["xr"], out["F"], out["var"], out["vac"],
                     out["vc"], out["xc"], label=f"admittance scheme ({method})")


def simulate_velocity_control(params: SchemeParams, profile: Trapezoid, dt_s: float = 0.004,
                              method: str = "euler", plant: Plant | None = None) -> SimResult:
    """The baseline: v_xd to robot and crane, no admittance; F only observed."""
    check_positive("dt_s", dt_s)
    n = int(round(profile.duration_s / dt_s)) + 1
    baseline = VelocityControlBaseline()
    robot_loop, crane_loop = _lag(params.tau_r_s, method), _lag(params.tau_c_s, method)
    out = {name: np.zeros(n) for name in ("t", "vxd", "vr", "xr", "F", "vac", "vc", "xc")}
    x_r = x_c = 0.0
    for k in range(n):
        t = k * dt_s
        F = params.K_e * (x_r - x_c) if plant is None else plant.step(dt_s, x_r, x_c)
        v_xd = profile.velocity(t)
        v_robot, v_crane = baseline.step(dt_s, v_xd)
        v_r = robot_loop.step(dt_s, v_robot)
        v_c = crane_loop.step(dt_s, v_crane)
        for key, value in (("t", t), ("vxd", v_xd), ("vr", v_r), ("xr", x_r), ("F", F), ("vac", v_crane),
                           ("vc", v_c), ("xc", x_c)):
            out[key][k] = value
        x_r += dt_s * v_r
        x_c += dt_s * v_c
    zeros = np.zeros(n)
    return SimResult(out["t"], out["vxd"], out["vxd"].copy(), out["vr"], out["xr"], out["F"], zeros,
                     out["vac"], out["vc"], out["xc"], label=f"velocity control ({method})")
