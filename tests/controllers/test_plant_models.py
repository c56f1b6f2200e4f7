"""Payload physics (controllers/plant.py): eq. 1, K_e, the linear spring, the dynamic pendulum."""

from __future__ import annotations

import math

import pytest

from rcbench.controllers.plant import (
    DynamicPendulum, LinearSpring, PendulumParams, estimate_stiffness, horizontal_force_as_printed,
    horizontal_force_eq1,
)

DT = 0.001


# --- eq. 1 and K_e -----------------------------------------------------------------------------------

def test_static_force_is_mg_tan_theta():
    L, m, R = 0.3, 100.0, 2.0
    theta = math.asin(L / R)
    assert horizontal_force_eq1(L, m, R) == pytest.approx(m * 9.81 * math.tan(theta), rel=1e-12)
    assert horizontal_force_eq1(-L, m, R) == pytest.approx(-m * 9.81 * math.tan(theta), rel=1e-12)
    assert horizontal_force_eq1(0.0, m, R) == 0.0
    # the static tension m g / cos θ reproduces the same force through F_h = T sin θ
    assert horizontal_force_eq1(L, m, R, tension_N=m * 9.81 / math.cos(theta)) == pytest.approx(
        m * 9.81 * math.tan(theta), rel=1e-12)


def test_printed_form_is_third_order_the_algebra_slip():
    m, R = 100.0, 2.0
    for L in (0.01, 0.1, 0.4):
        theta = math.asin(L / R)
        printed = horizontal_force_as_printed(L, m, R)
        assert printed == pytest.approx(m * 9.81 * math.sin(theta) ** 2 * math.tan(theta), rel=1e-9)
    # its slope at the origin is ~0, so it cannot give the paper's K_e ≈ 500 N/m
    assert horizontal_force_as_printed(0.01, m, R) / 0.01 < 1.0


@pytest.mark.parametrize("m, R, lo, hi", [(100.0, 2.0, 490.0, 500.0), (10.0, 0.5, 195.0, 202.0)])
def test_estimate_stiffness_matches_paper(m, R, lo, hi):
    K_e = estimate_stiffness(m, R)
    assert lo <= K_e <= hi
    # just above the small-angle slope m g / R, since tan θ grows faster than L / R
    assert K_e > m * 9.81 / R
    assert K_e == pytest.approx(m * 9.81 / R * 1.012, rel=2e-3)


def test_estimate_stiffness_exact_values():
    assert estimate_stiffness(100.0, 2.0) == pytest.approx(496.577, abs=1e-3)
    assert estimate_stiffness(10.0, 0.5) == pytest.approx(198.631, abs=1e-3)


@pytest.mark.parametrize("call, match", [
    (lambda: horizontal_force_eq1(0.1, 0.0, 2.0), "mass_kg must be > 0"),
    (lambda: horizontal_force_eq1(0.1, -5.0, 2.0), "mass_kg must be > 0"),
    (lambda: horizontal_force_eq1(0.1, 10.0, 0.0), "rope_m must be > 0"),
    (lambda: horizontal_force_eq1(float("nan"), 10.0, 2.0), "L_m must be a finite number"),
    (lambda: horizontal_force_eq1(2.0, 10.0, 2.0), "smaller than the rope length"),
    (lambda: horizontal_force_eq1(0.1, 10.0, 2.0, tension_N=-1.0), "tension_N must be >= 0"),
    (lambda: estimate_stiffness(float("nan"), 2.0), "mass_kg must be a finite number"),
    (lambda: estimate_stiffness(10.0, 2.0, linear_fraction=1.0), "linear_fraction must be < 1"),
    (lambda: estimate_stiffness(10.0, 2.0, linear_fraction=0.0), "linear_fraction must be > 0"),
])
def test_bad_static_inputs_rejected(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# --- LinearSpring ------------------------------------------------------------------------------------

def test_linear_spring():
    spring = LinearSpring(200.0)
    assert spring.step(DT, 0.02, 0.0) == pytest.approx(4.0)
    assert spring.step(DT, 0.0, 0.01) == pytest.approx(-2.0)
    spring.align(1.0, 0.7)
    assert spring.step(DT, 1.0, 0.7) == 0.0
    assert spring.step(DT, 1.01, 0.7) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="K_e"):
        LinearSpring(0.0)
    with pytest.raises(ValueError, match="dt_s must be > 0"):
        spring.step(0.0, 1.0, 0.7)


# --- DynamicPendulum ---------------------------------------------------------------------------------

def _ramp(pendulum: DynamicPendulum, start: float, end: float, duration_s: float, trolley_x: float = 0.0):
    n = round(duration_s / DT)
    for i in range(1, n + 1):
        u = i / n
        pendulum.step(DT, start + (end - start) * u * u * (3 - 2 * u), trolley_x)
    return pendulum.force_N


@pytest.mark.parametrize("m, R, contact", [
    (10.0, 0.5, {}),                                                   # the defaults (experiment)
    (100.0, 2.0, {"contact_stiffness_N_per_m": 5e4, "contact_damping_Ns_per_m": 850.0}),  # as documented
])
def test_quasi_static_force_matches_tan_theta(m, R, contact):
    pendulum = DynamicPendulum(PendulumParams(mass_kg=m, rope_m=R, **contact))
    x = 0.0
    for L in (0.02 * R, 0.1 * R, 0.3 * R):        # also well into the nonlinear part
        _ramp(pendulum, x, L, 8.0)
        x = L
        for _ in range(1000):                       # settle
            pendulum.step(DT, L, 0.0)
        assert pendulum.force_N == pytest.approx(horizontal_force_eq1(L, m, R), rel=0.02)
        assert pendulum.in_contact


def test_series_stiffness_stays_close_to_ke():
    params = PendulumParams(mass_kg=10.0, rope_m=0.5)
    assert params.series_stiffness_N_per_m == pytest.approx(params.stiffness_N_per_m, rel=0.01)
    assert params.stiffness_N_per_m == pytest.approx(196.2)


def test_settled_force_is_the_exact_series_equilibrium():
    # with the contact spring in series: F = m g tan θ and R sin θ = L − F / k, solved by fixed point
    m, R, k, L = 100.0, 2.0, 2e4, 0.2
    F = 0.0
    for _ in range(100):
        F = m * 9.81 * math.tan(math.asin((L - F / k) / R))
    pendulum = DynamicPendulum(PendulumParams(mass_kg=m, rope_m=R, contact_damping_Ns_per_m=850.0))
    _ramp(pendulum, 0.0, L, 8.0)
    for _ in range(2000):
        pendulum.step(DT, L, 0.0)
    assert pendulum.force_N == pytest.approx(F, rel=1e-4)
    assert F == pytest.approx(horizontal_force_eq1(L, m, R), rel=0.03)   # 2.4 % below: documented


def test_free_swing_period_and_energy():
    params = PendulumParams(mass_kg=10.0, rope_m=0.5)
    pendulum = DynamicPendulum(params)
    pendulum.align(-1.0, 0.0)
    pendulum.set_sway(0.01)
    energy0 = pendulum.energy_J()
    crossings = []
    previous = pendulum.theta_rad
    for i in range(1, 10_001):
        pendulum.step(DT, -1.2, 0.0)                # end-effector well clear of the payload
        if (previous < 0.0) != (pendulum.theta_rad < 0.0):
            crossings.append(i * DT)
        previous = pendulum.theta_rad
        assert pendulum.force_N == 0.0
    period = 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    assert period == pytest.approx(2.0 * math.pi * math.sqrt(0.5 / 9.81), rel=2e-3)
    assert params.period_s == pytest.approx(1.4185, abs=1e-4)
    assert pendulum.energy_J() == pytest.approx(energy0, rel=1e-6)


def test_large_swing_conserves_energy():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    pendulum.align(-1.0, 0.0)
    pendulum.set_sway(0.8)                          # payload swings ±0.36 m: keep the ee 0.5 m back
    energy0 = pendulum.energy_J()
    for _ in range(20_000):
        pendulum.step(DT, -1.5, 0.0)
        assert not pendulum.in_contact
    assert pendulum.energy_J() == pytest.approx(energy0, rel=1e-5)


def test_push_contact_is_lost_when_the_robot_pulls_back():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5, contact="push"))
    _ramp(pendulum, 0.0, 0.05, 2.0)
    for _ in range(500):
        pendulum.step(DT, 0.05, 0.0)
    assert pendulum.force_N > 8.0
    # pull back 10 cm fast: the push contact opens, the payload swings back freely
    _ramp(pendulum, 0.05, -0.05, 0.1)
    forces, payload_x = [], []
    for _ in range(1500):
        forces.append(pendulum.step(DT, -0.05, 0.0))
        payload_x.append(pendulum.payload_x_m)
        assert not pendulum.in_contact
    assert max(forces) == 0.0 and min(forces) == 0.0
    # free swing about the trolley, amplitude ≈ the 5 cm it was held at
    assert min(payload_x) < -0.04 and max(payload_x) > 0.04


def test_push_never_pulls_even_while_separating():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5, contact="push",
                                              contact_damping_Ns_per_m=2000.0))
    _ramp(pendulum, 0.0, 0.02, 1.0)
    for i in range(300):
        assert pendulum.step(DT, 0.02 - 0.0005 * i, 0.0) >= 0.0


def test_grip_pulls():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5, contact="grip"))
    _ramp(pendulum, 0.0, -0.05, 4.0)
    for _ in range(1000):
        pendulum.step(DT, -0.05, 0.0)
    assert pendulum.in_contact
    assert pendulum.force_N == pytest.approx(horizontal_force_eq1(-0.05, 10.0, 0.5), rel=0.02)
    assert pendulum.force_N < -9.0


def test_trolley_acceleration_makes_the_payload_sway_back():
    # ee 1 m behind the payload: no contact, a free payload on an accelerating trolley
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    pendulum.align(-1.0, 0.0)
    x, v = 0.0, 0.0
    for _ in range(200):                            # 0.2 s at 1 m/s²
        v += 1.0 * DT
        x += v * DT
        pendulum.step(DT, -2.0, x)
        assert not pendulum.in_contact
    assert pendulum.trolley_accel_mps2 == pytest.approx(1.0, rel=0.05)
    # small-angle solution of θ̈ = −(g/R) θ − a/R from rest: θ = −(a/g)(1 − cos ω t)
    omega = math.sqrt(9.81 / 0.5)
    expected = -(1.0 / 9.81) * (1.0 - math.cos(omega * 0.2))
    assert pendulum.theta_rad == pytest.approx(expected, rel=0.05)
    # given explicitly, the acceleration is used as is (pivot held still: only a_c drives θ)
    other = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    other.align(-1.0, 0.0)
    for _ in range(200):
        other.step(DT, -2.0, 0.0, trolley_accel_mps2=1.0)
    assert other.trolley_accel_mps2 == 1.0
    assert other.theta_rad == pytest.approx(expected, rel=1e-3)


def test_payload_rides_along_with_robot_and_trolley_at_constant_speed():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    v = 0.1
    for i in range(1, 3001):
        pendulum.step(DT, v * i * DT, v * i * DT, trolley_accel_mps2=0.0)
    assert pendulum.payload_x_m == pytest.approx(0.3, abs=1e-3)
    assert abs(pendulum.force_N) < 0.5


def test_late_tick_is_sub_stepped():
    a = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    b = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    for p in (a, b):
        p.align(-1.0, 0.0)
        p.set_sway(0.1)
    for _ in range(50):
        a.step(DT, -1.0, 0.0)
    b.step(0.05, -1.0, 0.0)                         # one 50 ms step = 50 RK4 sub-steps
    assert b.theta_rad == pytest.approx(a.theta_rad, rel=1e-9)


def test_align_places_payload_at_rest_with_zero_force():
    pendulum = DynamicPendulum(PendulumParams(mass_kg=10.0, rope_m=0.5))
    _ramp(pendulum, 0.0, 0.05, 1.0)
    pendulum.align(1.234, 1.0)
    assert pendulum.theta_rad == 0.0 and pendulum.omega_radps == 0.0
    assert pendulum.payload_x_m == 1.0 and pendulum.penetration_m == 0.0
    assert pendulum.step(DT, 1.234, 1.0) == pytest.approx(0.0, abs=1e-12)
    assert pendulum.step(DT, 1.244, 1.0) > 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"mass_kg": 0.0}, "mass_kg must be > 0"),
    ({"mass_kg": -1.0}, "mass_kg must be > 0"),
    ({"rope_m": 0.0}, "rope_m must be > 0"),
    ({"rope_m": float("nan")}, "rope_m must be a finite number"),
    ({"mass_kg": float("inf")}, "mass_kg must be a finite number"),
    ({"contact": "glue"}, "contact must be one of"),
    ({"contact_stiffness_N_per_m": 0.0}, "contact_stiffness_N_per_m must be > 0"),
    ({"contact_damping_Ns_per_m": -1.0}, "contact_damping_Ns_per_m must be >= 0"),
    ({"max_substep_s": 0.05}, "max_substep_s must be <= 0.01"),
    ({"mass_kg": "10"}, "mass_kg must be a finite number"),
])
def test_bad_parameters_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PendulumParams(**kwargs)


@pytest.mark.parametrize("args, match", [
    ((0.0, 0.0, 0.0), "dt_s must be > 0"),
    ((-0.001, 0.0, 0.0), "dt_s must be > 0"),
    ((float("nan"), 0.0, 0.0), "dt_s must be a finite number"),
    ((DT, float("nan"), 0.0), "ee_x_m must be a finite number"),
    ((DT, 0.0, float("inf")), "trolley_x_m must be a finite number"),
])
def test_bad_step_inputs_rejected_without_changing_state(args, match):
    pendulum = DynamicPendulum()
    pendulum.set_sway(0.1)
    with pytest.raises(ValueError, match=match):
        pendulum.step(*args)
    assert pendulum.theta_rad == 0.1 and pendulum.time_s == 0.0
