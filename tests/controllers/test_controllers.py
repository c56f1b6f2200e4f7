"""The control core against analytic responses and the paper's numbers (sections II–IV)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rcbench.controllers.admittance import AdmittanceParams, Admittance, CraneAdmittance, RobotAdmittance
from rcbench.controllers.baseline import VelocityControlBaseline
from rcbench.controllers.discretization import LinearBlock
from rcbench.controllers.limits import ForceFilter, VelocityLimiter
from rcbench.controllers.trajectory import Trapezoid, TrapezoidGenerator


# --- admittance ---------------------------------------------------------------------------------

def test_omega_zeta_round_trip():
    p = AdmittanceParams(M=10.0, B=1000.0, K=2000.0)
    assert p.omega_n == pytest.approx(math.sqrt(200.0))
    assert p.zeta == pytest.approx(1000.0 / (2 * math.sqrt(20000.0)))
    q = AdmittanceParams.from_omega_zeta(10.0, p.omega_n, p.zeta)
    assert (q.M, q.B, q.K) == pytest.approx((10.0, 1000.0, 2000.0))


def test_critical_damping_is_paper_eq7():
    p = AdmittanceParams.critically_damped(10.0, 2000.0)
    assert p.B == pytest.approx(282.84, abs=0.01)      # the paper rounds to 283
    assert p.zeta == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["euler", "tustin"])
def test_step_response_matches_analytic_critically_damped(method):
    # 1/(M s^2 + B s + K) with zeta = 1: v(t) = F/K (1 - (1 + w t) e^{-w t})
    M, K, F = 1.0, 400.0, 10.0
    adm = Admittance(AdmittanceParams.critically_damped(M, K), method)
    w = math.sqrt(K / M)
    dt = 1e-4
    v = [adm.step(dt, F) for _ in range(5000)]
    t = np.arange(1, 5001) * dt      # output k reflects the state after k-1 updates: compare at t = k dt
    exact = F / K * (1 - (1 + w * (t - dt)) * np.exp(-w * (t - dt)))
    assert np.max(np.abs(np.array(v) - exact)) < 2e-3 * F / K


def test_steady_state_is_F_over_K():
    adm = CraneAdmittance(AdmittanceParams(M=1.0, B=500.0, K=600.0))
    for _ in range(20000):
        v = adm.step(0.004, 60.0)
    assert v == pytest.approx(60.0 / 600.0, rel=1e-6)
    assert adm.steady_state_mps(60.0) == pytest.approx(0.1)


def test_robot_command_is_v_xd_minus_v_ar():
    robot = RobotAdmittance(AdmittanceParams(M=10.0, B=1000.0, K=2000.0))
    for _ in range(20000):
        v_cmd, v_ar = robot.command(0.004, 0.1, 40.0)
    assert v_ar == pytest.approx(40.0 / 2000.0, rel=1e-6)
    assert v_cmd == pytest.approx(0.1 - 0.02, rel=1e-6)


def test_euler_and_tustin_agree_at_small_dt():
    p = AdmittanceParams(M=1.0, B=500.0, K=1000.0)
    e, t = Admittance(p, "euler"), Admittance(p, "tustin")
    dt = 1e-5
    force = lambda k: 50.0 * math.sin(2 * math.pi * 0.5 * k * dt)  # noqa: E731
    ve = [e.step(dt, force(k)) for k in range(200000)]
    vt = [t.step(dt, force(k)) for k in range(200000)]
    assert np.max(np.abs(np.array(ve) - np.array(vt))) < 1e-3 * max(np.abs(ve))


def test_euler_unstable_where_theory_says():
    # Forward Euler of a pole at -B/M (M s^2 + B s with tiny K) is unstable when B dt / M > 2.
    p = AdmittanceParams(M=1.0, B=600.0, K=1.0)
    adm = Admittance(p, "euler")
    out = [adm.step(0.004, 1.0 if k == 0 else 0.0) for k in range(200)]    # 600 * 0.004 = 2.4 > 2
    assert abs(out[-1]) > 1e3 * abs(out[1])
    adm = Admittance(p, "tustin")                                            # A-stable
    out = [adm.step(0.004, 1.0 if k == 0 else 0.0) for k in range(200)]
    assert abs(out[-1]) < abs(max(out, key=abs))


@pytest.mark.parametrize("bad", [dict(M=0.0, B=1.0, K=1.0), dict(M=-1.0, B=1.0, K=1.0), dict(M=1.0, B=-1.0, K=1.0),
                                 dict(M=1.0, B=1.0, K=-5.0), dict(M=1.0, B=1.0, K=0.0), dict(M=math.nan, B=1.0, K=1.0),
                                 dict(M=1.0, B=math.inf, K=1.0), dict(M="10", B=1.0, K=1.0)])
def test_bad_parameters_rejected(bad):
    with pytest.raises(ValueError) as exc:
        AdmittanceParams(**bad)
    assert any(k in str(exc.value) for k in ("M", "B", "K"))


@pytest.mark.parametrize("dt", [0.0, -0.004, math.nan, math.inf])
def test_bad_dt_rejected(dt):
    with pytest.raises(ValueError, match="dt_s"):
        Admittance(AdmittanceParams(1.0, 1.0, 1.0)).step(dt, 1.0)


def test_nonfinite_force_rejected_by_admittance():
    with pytest.raises(ValueError, match="force_N"):
        Admittance(AdmittanceParams(1.0, 1.0, 1.0)).step(0.004, math.nan)


def test_unknown_method_rejected():
    with pytest.raises(ValueError, match="method"):
        Admittance(AdmittanceParams(1.0, 1.0, 1.0), method="rk4")


def test_linear_block_first_order_lag_exact_at_small_dt():
    lag = LinearBlock((1.0,), (0.1, 1.0), "tustin")
    y = [lag.step(1e-3, 1.0) for _ in range(1000)]
    assert y[-1] == pytest.approx(1 - math.exp(-1.0 / 0.1 * (1.0 - 0.5e-3)), abs=1e-4)


# --- trajectory ---------------------------------------------------------------------------------

def test_trapezoid_spec_default_shape():
    p = Trapezoid(0.1)
    assert (p.rest_s, p.ramp_up_s, p.cruise_s, p.ramp_down_s, p.duration_s) == (1.0, 2.0, 6.0, 2.0, 20.0)
    assert p.velocity(0.5) == 0.0
    assert p.velocity(2.0) == pytest.approx(0.05)
    assert p.velocity(5.0) == pytest.approx(0.1)
    assert p.velocity(10.0) == pytest.approx(0.05)
    assert p.velocity(15.0) == 0.0
    assert p.distance_m == pytest.approx(0.1 * 8.0)


def test_trapezoid_generator_integrates_to_distance():
    p = Trapezoid(0.15, rest_s=1, ramp_up_s=1, cruise_s=1.5, ramp_down_s=1, duration_s=6)
    g = TrapezoidGenerator(p)
    dt = 0.001
    total = 0.0
    while not g.done:
        total += g.step(dt) * dt
    assert total == pytest.approx(p.distance_m, rel=1e-3)


def test_trapezoid_rejects_bad_shape():
    with pytest.raises(ValueError, match="duration_s"):
        Trapezoid(0.1, duration_s=5.0)
    with pytest.raises(ValueError, match="ramp_up_s"):
        Trapezoid(0.1, ramp_up_s=-1.0)
    with pytest.raises(ValueError, match="v_peak_mps"):
        Trapezoid(math.nan)


# --- limits and baseline ------------------------------------------------------------------------

@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=200))
@settings(max_examples=200, deadline=None)
def test_velocity_limiter_never_emits_out_of_limit_or_nonfinite(requests):
    lim = VelocityLimiter(max_speed_mps=0.2, max_accel_mps2=1.0)
    prev = 0.0
    for v in requests:
        out = lim.step(0.004, v)
        assert math.isfinite(out) and abs(out) <= 0.2
        assert abs(out - prev) <= 1.0 * 0.004 + 1e-12
        prev = out


def test_velocity_limiter_counts_nonfinite():
    lim = VelocityLimiter(0.5)
    assert lim.step(0.004, math.nan) == 0.0
    assert lim.rejected_nonfinite == 1


def test_force_limit_and_filter():
    f = ForceFilter(cutoff_hz=5.0)
    f.step(0.001, 0.0)
    for _ in range(1000):
        y = f.step(0.001, 10.0)
    assert y == pytest.approx(10.0, rel=1e-6)
    assert f.step(0.001, math.nan) == y and f.rejected_nonfinite == 1
    # the -3 dB time constant: after tau = 1/(2 pi fc) the step has reached 63 %
    g = ForceFilter(cutoff_hz=5.0)
    g.step(0.0001, 0.0)
    n = int(round(1 / (2 * math.pi * 5.0) / 0.0001))
    for _ in range(n):
        y = g.step(0.0001, 1.0)
    assert y == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_velocity_baseline_passes_v_xd_to_both():
    assert VelocityControlBaseline().step(0.004, 0.07) == (0.07, 0.07)
