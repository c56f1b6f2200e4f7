"""The design maths against the paper's three numerical examples (sections II–IV) and their stability verdicts."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rcbench.controllers import design as d
from rcbench.controllers.admittance import AdmittanceParams


def test_robot_polynomial_printed_and_derived_forms():
    robot = AdmittanceParams(10.0, 283.0, 2000.0)
    printed = d.robot_characteristic_polynomial(robot, 500.0, 0.02, "printed")
    derived = d.robot_characteristic_polynomial(robot, 500.0, 0.02, "derived")
    assert printed.tolist() == pytest.approx([0.2, 0.02 * 283 + 10, 0.02 * 2000 + 283, 0.02 * 500 + 2000, 500])
    assert derived[3] == pytest.approx(2000.0)
    assert np.array_equal(printed[[0, 1, 2, 4]], derived[[0, 1, 2, 4]])


def test_derived_form_is_the_block_diagram():
    # closed loop of x_r = 1/(s (tau s + 1)) (v_xd - K_e x_r / (M s^2 + B s + K)): denominator by polynomial algebra
    M, B, K, Ke, tau = 10.0, 283.0, 2000.0, 500.0, 0.02
    den = np.polyadd(np.polymul(np.polymul([1, 0], [tau, 1]), [M, B, K]), [Ke])
    ours = d.robot_characteristic_polynomial(AdmittanceParams(M, B, K), Ke, tau, "derived")
    assert ours == pytest.approx(den)


def test_robot_root_locus_critical_K_matches_paper():
    locus = d.robot_root_locus(10.0, 500.0, 0.02)
    assert locus.critical_K == pytest.approx(85.49, abs=0.05)
    # the paper marks 487.178 as "roots on the real axis"; the exact double-root point is just before it
    assert 480.0 < locus.first_all_real_K <= 487.178


def test_stability_verdicts_on_both_sides_of_critical_K():
    K_crit = d.robot_root_locus(10.0, 500.0, 0.02, K_values=np.arange(1.0, 2000.0)).critical_K
    below = np.roots(d.robot_characteristic_polynomial(AdmittanceParams.critically_damped(10.0, K_crit * 0.98), 500.0, 0.02))
    above = np.roots(d.robot_characteristic_polynomial(AdmittanceParams.critically_damped(10.0, K_crit * 1.02), 500.0, 0.02))
    assert not d.is_stable(below)
    assert d.is_stable(above)
    # K_r = 1 has roots in the right half plane (paper)
    assert not d.is_stable(np.roots(d.robot_characteristic_polynomial(AdmittanceParams.critically_damped(10.0, 1.0), 500.0, 0.02)))


def test_crane_roots_example():
    roots = d.crane_roots(AdmittanceParams(1.0, 64.0, 1000.0), 0.1)
    assert sorted(roots.real) == pytest.approx(sorted([0.0, -10.0, -27.101, -36.899]), abs=1e-3)
    # with B_c = 2 sqrt(1000) exactly the pair is a double root at -31.62; the paper's -32.55/-30.69 average to it
    exact = d.crane_roots(AdmittanceParams.critically_damped(1.0, 1000.0), 0.1)
    pair = sorted(exact.real)[:2]
    assert np.mean(pair) == pytest.approx(np.mean([-32.5536, -30.6857]), abs=0.02)


def test_two_mass_coefficients_and_routh_hurwitz_paper_example():
    rh = d.two_mass_coefficients(d.EXAMPLE_ROBOT, d.EXAMPLE_CRANE, 500.0)
    assert (rh.a1, rh.a2, rh.a3, rh.a4) == pytest.approx((92.3, 3461.2, 52050.0, 250000.0))
    assert rh.lhs == pytest.approx(1.6e10, rel=0.05) and rh.rhs == pytest.approx(4.8e9, rel=0.02)
    assert rh.stable
    assert d.is_stable(rh.roots())


def test_routh_hurwitz_agrees_with_roots_on_random_sets():
    rng = np.random.default_rng(1)
    agree = 0
    for _ in range(300):
        robot = AdmittanceParams(rng.uniform(0.5, 20), rng.uniform(0, 2000), rng.uniform(1, 5000))
        crane = AdmittanceParams(rng.uniform(0.1, 5), rng.uniform(0, 800), rng.uniform(1, 3000))
        rh = d.two_mass_coefficients(robot, crane, rng.uniform(50, 1000))
        if abs(rh.lhs - rh.rhs) < 1e-6 * max(abs(rh.lhs), 1.0):
            continue
        assert rh.stable == d.is_stable(rh.roots())
        agree += 1
    assert agree > 250


def test_routh_hurwitz_unstable_when_K_r_too_soft():
    rh = d.two_mass_coefficients(AdmittanceParams(10.0, 44.7, 50.0), d.EXAMPLE_CRANE, 500.0)
    assert rh.a4 < 0 and not rh.stable


def test_euler_stability_margin():
    # crane admittance of the experiment at 4 ms: pole -498.8, |1 - 1.995| = 0.995: stable but barely
    e = d.euler_stability(AdmittanceParams(1.0, 500.0, 600.0), 0.004)
    assert e.stable and e.margin == pytest.approx(1 - abs(1 - 498.797 * 0.004), abs=1e-4)
    assert not d.euler_stability(AdmittanceParams(1.0, 600.0, 1.0), 0.004).stable


def test_design_cli_json_paper_examples(tmp_path):
    out = subprocess.run([sys.executable, "-m", "rcbench", "design", "--json", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    rows = {r["quantity"]: r for r in result["paper_examples"]}
    assert rows["two-mass a1"]["rcbench"] == pytest.approx(92.3)
    assert rows["robot: critical K_r (roots cross the imaginary axis)"]["rcbench"] == pytest.approx(85.5, abs=0.05)
    assert (tmp_path / "root_locus.png").stat().st_size > 10_000


def test_design_cli_checks_a_parameter_set_and_rejects_bad_ones(tmp_path):
    out = subprocess.run([sys.executable, "-m", "rcbench", "design", "--robot-K", "50", "--no-figure", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1                      # unstable set: non-zero exit, JSON still printed
    assert json.loads(out.stdout)["two_mass"]["stable"] is False
    bad = subprocess.run([sys.executable, "-m", "rcbench", "design", "--crane-M", "-1", "--no-figure"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "M (virtual mass, kg) must be > 0" in bad.stderr
