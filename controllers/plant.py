"""Payload physics: the robot–payload–crane interaction (paper eq. 1–2, design.md §1 and §2.1).

Pure maths, shared by the offline simulation and the plant emulator (no sockets, no clocks).

**Static interaction (paper eq. 1).**  A payload of mass m hangs from the trolley on a massless rope
of length R; the robot holds it displaced horizontally by L, so the sway angle is θ = asin(L/R).
The paper prints ``F_h = F_R cos θ + F_T sin θ = sin θ (F_T − m g cos θ)`` with F_R = −m g sin θ.
That sum mixes two different balances: F_R is the *tangential* component of gravity, F_T sin θ the
*horizontal* component of the tension.  Consistent statics of the payload (forces: gravity, rope
tension T, applied horizontal force F_h) give

* tangential balance:  F_h cos θ = m g sin θ
* radial balance:      T = m g cos θ + F_h sin θ = m g / cos θ
* hence                F_h = T sin θ = m g tan θ ≈ (m g / R) · L   for small θ.

With the static tension the printed form gives m g sin²θ tan θ, which is O(θ³) and has zero slope at
L = 0, so it cannot produce the paper's K_e ≈ 500 N/m (100 kg, 2 m); m g tan θ does (slope m g / R =
490.5 N/m).  :func:`horizontal_force_eq1` implements the consistent form,
:func:`horizontal_force_as_printed` the printed one for comparison.

**K_e** (:func:`estimate_stiffness`) is the paper's "slope of the linear part of F_h(L)": the
least-squares slope through the origin of m g tan θ(L) sampled uniformly on |L| ≤ 0.2 R (θ ≤ 11.5°,
where tan θ departs from L/R by at most 2 %).  It comes out 1.2 % above m g / R.

**Models** (both expose ``align(ee_x_m, trolley_x_m)`` and ``step(dt_s, ee_x_m, trolley_x_m,
trolley_accel_mps2=None) -> force_N`` so a simulation can use either):

* :class:`LinearSpring` — the design model F = K_e (x_r − x_c).
* :class:`DynamicPendulum` — the nonlinear pendulum with a moving pivot and a penalty contact at the
  end-effector, ``push`` (unilateral) or ``grip`` (bilateral).

Per axis: one :class:`DynamicPendulum` is one horizontal axis (x, the paper's direction).  An xyz
bench would run one per horizontal axis (x along the rail, y along the bridge) — the decoupled
small-sway approximation, as the paper's decentralised per-axis future work suggests — and take the
hoist (z) as setting the rope length.  Only x is wired up today.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rcbench.validate import check_finite, check_nonnegative, check_positive

G_MPS2 = 9.81
CONTACT_MODES = ("push", "grip")


# --- validation --------------------------------------------------------------------------------------

def _sway_angle_rad(L_m: float, rope_m: float) -> float:
    if abs(L_m) >= rope_m:
        raise ValueError(f"displacement L = {L_m} m must be smaller than the rope length R = {rope_m} m")
    return math.asin(L_m / rope_m)


# --- static model (eq. 1) ----------------------------------------------------------------------------

def horizontal_force_eq1(L_m: float, mass_kg: float, rope_m: float, tension_N: float | None = None,
                         g: float = G_MPS2) -> float:
    """Horizontal force (N) that holds the payload displaced by ``L_m`` from under the trolley.

    F_h = T sin θ, θ = asin(L/R).  Without ``tension_N`` the static tension T = m g / cos θ is used,
    which gives F_h = m g tan θ (see the module docstring for why this differs from the printed
    eq. 1).  A given ``tension_N`` (e.g. measured by a rope load cell) is used as is: then F_h is the
    horizontal force balancing that tension, which is a static equilibrium only if T = m g / cos θ.
    """
    L_m = check_finite("L_m", L_m)
    mass_kg = check_positive("mass_kg", mass_kg)
    rope_m = check_positive("rope_m", rope_m)
    g = check_positive("g", g)
    theta = _sway_angle_rad(L_m, rope_m)
    if tension_N is None:
        return mass_kg * g * math.tan(theta)
    return check_nonnegative("tension_N", tension_N) * math.sin(theta)


def horizontal_force_as_printed(L_m: float, mass_kg: float, rope_m: float, tension_N: float | None = None,
                                g: float = G_MPS2) -> float:
    """The paper's eq. 1 exactly as printed, sin θ (F_T − m g cos θ), for comparison only.

    With the static tension it equals m g sin²θ tan θ — third order in θ (the algebra slip).
    """
    L_m = check_finite("L_m", L_m)
    mass_kg = check_positive("mass_kg", mass_kg)
    rope_m = check_positive("rope_m", rope_m)
    g = check_positive("g", g)
    theta = _sway_angle_rad(L_m, rope_m)
    tension = mass_kg * g / math.cos(theta) if tension_N is None else check_nonnegative("tension_N", tension_N)
    return math.sin(theta) * (tension - mass_kg * g * math.cos(theta))


def estimate_stiffness(mass_kg: float, rope_m: float, linear_fraction: float = 0.2, g: float = G_MPS2,
                       samples: int = 201) -> float:
    """K_e (N/m): least-squares slope through the origin of F_h(L) over |L| <= linear_fraction · R.

    ``linear_fraction`` 0.2 (θ up to 11.5°) is where m g tan θ stays within 2 % of the line m g L / R;
    that is the "linear part" the paper fits.  100 kg / 2 m -> 496.4 N/m, 10 kg / 0.5 m -> 198.6 N/m.
    """
    mass_kg = check_positive("mass_kg", mass_kg)
    rope_m = check_positive("rope_m", rope_m)
    linear_fraction = check_positive("linear_fraction", linear_fraction)
    if linear_fraction >= 1.0:
        raise ValueError(f"linear_fraction must be < 1 (|L| < R), got {linear_fraction}")
    if samples < 3:
        raise ValueError(f"samples must be >= 3, got {samples}")
    half_span = linear_fraction * rope_m
    sum_LF = 0.0
    sum_LL = 0.0
    for i in range(samples):
        L = -half_span + 2.0 * half_span * i / (samples - 1)
        F = horizontal_force_eq1(L, mass_kg, rope_m, g=g)
        sum_LF += L * F
        sum_LL += L * L
    return sum_LF / sum_LL


# --- the design model --------------------------------------------------------------------------------

class LinearSpring:
    """The design model F = K_e · (x_r − x_c − offset); ``align`` zeroes the force where it stands."""

    def __init__(self, K_e: float) -> None:
        self.K_e = check_positive("K_e (N/m)", K_e)
        self.offset_m = 0.0
        self.force_N = 0.0

    def force(self, ee_x_m: float, trolley_x_m: float) -> float:
        return self.K_e * (ee_x_m - trolley_x_m - self.offset_m)

    def align(self, ee_x_m: float, trolley_x_m: float) -> None:
        self.offset_m = check_finite("ee_x_m", ee_x_m) - check_finite("trolley_x_m", trolley_x_m)
        self.force_N = 0.0

    def step(self, dt_s: float, ee_x_m: float, trolley_x_m: float,
             trolley_accel_mps2: float | None = None) -> float:
        check_positive("dt_s", dt_s)
        self.force_N = self.force(check_finite("ee_x_m", ee_x_m), check_finite("trolley_x_m", trolley_x_m))
        return self.force_N


# --- the dynamic pendulum ----------------------------------------------------------------------------

@dataclass(frozen=True)
class PendulumParams:
    """Parameters of :class:`DynamicPendulum` (the keys of ``[pendulum]`` in emulators/plant.toml).

    ``contact_stiffness_N_per_m`` 2e4 N/m is 100× the experiment's K_e (10 kg / 0.5 m), so the
    series stiffness K_e·k/(K_e+k) the robot feels is 1 % below K_e; its contact mode (≈ 45 rad/s
    with 10 kg) is well resolved at 1 kHz.  For the paper's 100 kg / 2 m payload (K_e ≈ 490 N/m) the
    same k gives 2.4 % below K_e; use 5e4 N/m there for 1 %.  A stiffer contact turns end-effector
    position noise into proportionally larger force noise (2e4 N/m: 20 N per mm), which is why the
    default is not stiffer.  ``contact_damping_Ns_per_m`` 200 gives the contact mode a damping ratio
    c / (2 √(k m)) ≈ 0.22 with 10 kg (0.07 with 100 kg: raise it to ~850 there), so an impact does
    not rattle.
    ``max_substep_s``: the RK4 step used inside one ``step`` call.  ``accel_filter_s``: time constant
    of the first-order filter on the trolley acceleration estimated from successive positions
    (only used when the caller gives no acceleration; it smooths the spikes of positions that arrive
    in bursts without changing the velocity impulse they carry).
    """

    mass_kg: float = 10.0
    rope_m: float = 0.5
    contact: str = "push"
    contact_stiffness_N_per_m: float = 2.0e4
    contact_damping_Ns_per_m: float = 200.0
    g_mps2: float = G_MPS2
    max_substep_s: float = 1.0e-3
    accel_filter_s: float = 0.005

    def __post_init__(self) -> None:
        check_positive("mass_kg", self.mass_kg)
        check_positive("rope_m", self.rope_m)
        if self.contact not in CONTACT_MODES:
            raise ValueError(f"contact must be one of {CONTACT_MODES}, got {self.contact!r}")
        check_positive("contact_stiffness_N_per_m", self.contact_stiffness_N_per_m)
        check_nonnegative("contact_damping_Ns_per_m", self.contact_damping_Ns_per_m)
        check_positive("g_mps2", self.g_mps2)
        check_positive("max_substep_s", self.max_substep_s)
        if self.max_substep_s > 0.01:
            raise ValueError(f"max_substep_s must be <= 0.01 s for a stable contact, got {self.max_substep_s}")
        check_nonnegative("accel_filter_s", self.accel_filter_s)
        for name in ("mass_kg", "rope_m", "contact_stiffness_N_per_m", "contact_damping_Ns_per_m",
                     "g_mps2", "max_substep_s", "accel_filter_s"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def stiffness_N_per_m(self) -> float:
        """The linearised pendulum stiffness m g / R (the small-angle slope of m g tan θ)."""
        return self.mass_kg * self.g_mps2 / self.rope_m

    @property
    def series_stiffness_N_per_m(self) -> float:
        """What the robot feels for small pushes: pendulum and contact spring in series."""
        k_p, k_c = self.stiffness_N_per_m, self.contact_stiffness_N_per_m
        return k_p * k_c / (k_p + k_c)

    @property
    def period_s(self) -> float:
        """Free small-amplitude period 2π √(R/g)."""
        return 2.0 * math.pi * math.sqrt(self.rope_m / self.g_mps2)


class DynamicPendulum:
    """One horizontal axis of the payload: a plane pendulum on a moving pivot, touched by the robot.

    State: sway angle ``theta_rad`` (from the vertical, + towards +x) and rate ``omega_radps``.
    Equation of motion (massless rope R, payload mass m, pivot = trolley at x_c with acceleration a_c,
    horizontal contact force F on the payload)::

        m R θ̈ = −m g sin θ − m a_c cos θ + F cos θ,        x_p = x_c + R sin θ

    Contact: the payload's contact surface is at x_p + offset (``align`` sets the offset so that the
    surface is at the end-effector).  Penetration δ = x_ee − (x_p + offset), δ̇ its rate;
    F = k δ + c δ̇.  ``push``: the robot can only push along +x — F = max(0, k δ + c δ̇) while δ > 0,
    else 0 (contact lost, the payload swings freely).  ``grip``: the same law both ways.

    Integration: classic RK4 with sub-steps of at most ``max_substep_s``; within one ``step`` the
    end-effector and trolley move linearly from their previous to their given positions.
    ``force_N`` after ``step`` is the force the robot applies to the payload (+x when pushing +x).
    """

    def __init__(self, params: PendulumParams | None = None) -> None:
        self.params = params or PendulumParams()
        self.theta_rad = 0.0
        self.omega_radps = 0.0
        self.force_N = 0.0
        self.in_contact = False
        self.offset_m = 0.0
        self.time_s = 0.0
        self._ee_x_m = 0.0
        self._trolley_x_m = 0.0
        self._trolley_v_mps = 0.0
        self._trolley_a_mps2 = 0.0   # filtered estimate
        self.align(0.0, 0.0)

    # --- state --------------------------------------------------------------------------------
    @property
    def ee_x_m(self) -> float:
        return self._ee_x_m

    @property
    def trolley_x_m(self) -> float:
        return self._trolley_x_m

    @property
    def trolley_accel_mps2(self) -> float:
        """The trolley acceleration used in the last step (given or estimated)."""
        return self._trolley_a_mps2

    @property
    def payload_x_m(self) -> float:
        return self._trolley_x_m + self.params.rope_m * math.sin(self.theta_rad)

    @property
    def payload_drop_m(self) -> float:
        """Depth of the payload below the pivot, R cos θ (m)."""
        return self.params.rope_m * math.cos(self.theta_rad)

    @property
    def penetration_m(self) -> float:
        return self._ee_x_m - (self.payload_x_m + self.offset_m)

    def energy_J(self) -> float:
        """Swing energy in the trolley frame: ½ m (R θ̇)² + m g R (1 − cos θ)."""
        p = self.params
        return (0.5 * p.mass_kg * (p.rope_m * self.omega_radps) ** 2
                + p.mass_kg * p.g_mps2 * p.rope_m * (1.0 - math.cos(self.theta_rad)))

    # --- operations ---------------------------------------------------------------------------
    def align(self, ee_x_m: float, trolley_x_m: float) -> None:
        """The operator's "bring the payload into contact": at rest under the trolley, surface at the ee.

        Also forgets the input history, so the next ``step`` sees the trolley at rest.
        """
        ee_x_m = check_finite("ee_x_m", ee_x_m)
        trolley_x_m = check_finite("trolley_x_m", trolley_x_m)
        self.theta_rad = 0.0
        self.omega_radps = 0.0
        self._ee_x_m = ee_x_m
        self._trolley_x_m = trolley_x_m
        self._trolley_v_mps = 0.0
        self._trolley_a_mps2 = 0.0
        self.offset_m = ee_x_m - trolley_x_m
        self.force_N = 0.0
        self.in_contact = True

    def set_sway(self, theta_rad: float, omega_radps: float = 0.0) -> None:
        """Put the payload at a given sway (e.g. a free-swing test); the contact offset is kept."""
        theta_rad = check_finite("theta_rad", theta_rad)
        if abs(theta_rad) >= math.pi / 2:
            raise ValueError(f"theta_rad must be within ±π/2 (rope above the payload), got {theta_rad}")
        self.theta_rad = theta_rad
        self.omega_radps = check_finite("omega_radps", omega_radps)

    def step(self, dt_s: float, ee_x_m: float, trolley_x_m: float,
             trolley_accel_mps2: float | None = None, ee_v_mps: float | None = None,
             trolley_v_mps: float | None = None) -> float:
        """Advance by ``dt_s`` to the given end-effector and trolley positions; returns ``force_N``.

        ``ee_v_mps`` / ``trolley_v_mps``: the inputs' velocities if the caller knows them (e.g. from
        time-stamped samples).  Without them they are the positions' differences over ``dt_s``, which is
        exact for a fixed-step simulation but amplifies sample jitter when ``dt_s`` is short: a 0.05 mm
        re-sync over 0.1 ms would read as 0.5 m/s in the contact damping.
        """
        dt_s = check_positive("dt_s", dt_s)
        ee_x_m = check_finite("ee_x_m", ee_x_m)
        trolley_x_m = check_finite("trolley_x_m", trolley_x_m)
        p = self.params

        ee_v = (ee_x_m - self._ee_x_m) / dt_s if ee_v_mps is None else check_finite("ee_v_mps", ee_v_mps)
        trolley_v = ((trolley_x_m - self._trolley_x_m) / dt_s if trolley_v_mps is None
                     else check_finite("trolley_v_mps", trolley_v_mps))
        if trolley_accel_mps2 is None:
            raw = (trolley_v - self._trolley_v_mps) / dt_s
            blend = 1.0 if p.accel_filter_s == 0.0 else dt_s / (p.accel_filter_s + dt_s)
            self._trolley_a_mps2 += blend * (raw - self._trolley_a_mps2)
        else:
            self._trolley_a_mps2 = check_finite("trolley_accel_mps2", trolley_accel_mps2)
        accel = self._trolley_a_mps2

        n = max(1, math.ceil(dt_s / p.max_substep_s - 1e-9))
        h = dt_s / n
        theta, omega = self.theta_rad, self.omega_radps
        ee0, xc0 = self._ee_x_m, self._trolley_x_m
        ee_path_v = (ee_x_m - ee0) / dt_s          # the inputs move linearly over the step ...
        trolley_path_v = (trolley_x_m - xc0) / dt_s  # ... whatever velocity the damping sees
        for i in range(n):
            t0 = i * h
            # RK4 on (θ, ω); inputs move linearly over the step
            k1t, k1w = omega, self._alpha(theta, omega, ee0 + ee_path_v * t0, ee_v, xc0 + trolley_path_v * t0, trolley_v, accel)
            tm = t0 + 0.5 * h
            th2, om2 = theta + 0.5 * h * k1t, omega + 0.5 * h * k1w
            k2t, k2w = om2, self._alpha(th2, om2, ee0 + ee_path_v * tm, ee_v, xc0 + trolley_path_v * tm, trolley_v, accel)
            th3, om3 = theta + 0.5 * h * k2t, omega + 0.5 * h * k2w
            k3t, k3w = om3, self._alpha(th3, om3, ee0 + ee_path_v * tm, ee_v, xc0 + trolley_path_v * tm, trolley_v, accel)
            t1 = t0 + h
            th4, om4 = theta + h * k3t, omega + h * k3w
            k4t, k4w = om4, self._alpha(th4, om4, ee0 + ee_path_v * t1, ee_v, xc0 + trolley_path_v * t1, trolley_v, accel)
            theta += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            omega += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        if not (math.isfinite(theta) and math.isfinite(omega)) or abs(theta) >= math.pi / 2:
            raise ValueError(f"pendulum diverged (θ = {theta} rad); inputs jumped too far in one step?")

        self.theta_rad, self.omega_radps = theta, omega
        self._ee_x_m, self._trolley_x_m, self._trolley_v_mps = ee_x_m, trolley_x_m, trolley_v
        self.time_s += dt_s
        self.force_N, self.in_contact = self._contact(theta, omega, ee_x_m, ee_v, trolley_x_m, trolley_v)
        return self.force_N

    # --- internals ----------------------------------------------------------------------------
    def _contact(self, theta: float, omega: float, ee_x: float, ee_v: float, xc: float,
                 vc: float) -> tuple[float, bool]:
        p = self.params
        x_p = xc + p.rope_m * math.sin(theta)
        v_p = vc + p.rope_m * math.cos(theta) * omega
        delta = ee_x - (x_p + self.offset_m)
        force = p.contact_stiffness_N_per_m * delta + p.contact_damping_Ns_per_m * (ee_v - v_p)
        if p.contact == "grip":
            return force, True
        if delta < 0.0:
            return 0.0, False   # touching (δ = 0, e.g. just aligned) still counts as contact
        return max(0.0, force), True   # a pushing contact never pulls, even while separating fast

    def _alpha(self, theta: float, omega: float, ee_x: float, ee_v: float, xc: float, vc: float,
               accel: float) -> float:
        """θ'' (eq. of the pendulum with the contact force); :meth:`_contact` written out, sharing sin θ
        and cos θ (four calls per RK4 step, a thousand steps a second in the world)."""
        p = self.params
        s, c = math.sin(theta), math.cos(theta)
        x_p = xc + p.rope_m * s
        v_p = vc + p.rope_m * c * omega
        delta = ee_x - (x_p + self.offset_m)
        force = p.contact_stiffness_N_per_m * delta + p.contact_damping_Ns_per_m * (ee_v - v_p)
        if p.contact != "grip":
            force = 0.0 if delta < 0.0 else max(0.0, force)
        return (-p.g_mps2 * s - accel * c + force * c / p.mass_kg) / p.rope_m
