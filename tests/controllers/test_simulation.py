"""The offline simulation reproduces the paper's section IV-A results and the admittances' steady states (v_a = F/K)."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from mcap.reader import make_reader

from rcbench.controllers.plant import DynamicPendulum, PendulumParams
from rcbench.controllers.simulation import (PAPER_EXPERIMENT, PAPER_SIMULATION, PAPER_SIMULATION_PROFILE,
                                            simulate_scheme, simulate_velocity_control)
from rcbench.controllers.trajectory import Trapezoid


@pytest.fixture(scope="module")
def paper_run():
    return simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)


def test_paper_claims_force_and_crane_command(paper_run):
    s = paper_run.summary()
    assert 90.0 <= s["peak_force_N"] <= 105.0        # "a force F of maximum 100 N"
    assert 0.09 <= s["peak_v_ac_mps"] <= 0.105       # "v_ac with a maximum velocity of 0.1 m/s"


def test_cruise_steady_state_matches_analytic(paper_run):
    # robot and crane together at cruise: F = v K_r K_c / (K_r + K_c), v_ac = F / K_c, v_xr = v - F/K_r
    r = paper_run
    cruise = (r.t_s > 7.5) & (r.t_s < 9.0)
    F_ss = PAPER_SIMULATION.steady_state_force_N(0.1)
    assert F_ss == pytest.approx(98.36, abs=0.01)
    assert np.mean(r.force_N[cruise]) == pytest.approx(F_ss, rel=0.01)
    assert np.mean(r.v_ac_mps[cruise]) == pytest.approx(F_ss / PAPER_SIMULATION.crane.K, rel=0.01)
    assert np.mean(r.v_ar_mps[cruise]) == pytest.approx(F_ss / PAPER_SIMULATION.robot.K, rel=0.01)


def test_robot_follows_v_xd_and_crane_follows_command(paper_run):
    r = paper_run
    assert np.max(np.abs(r.v_xr_mps - r.v_xd_mps)) < 0.01
    assert np.max(np.abs(r.v_c_mps - r.v_ac_mps)) < 0.01
    assert abs(r.x_r_m[-1] - r.x_c_m[-1]) < 1e-3      # the crane caught up


def test_euler_and_tustin_agree_at_small_dt():
    e = simulate_scheme(PAPER_EXPERIMENT, Trapezoid(0.09), dt_s=0.0005, method="euler")
    t = simulate_scheme(PAPER_EXPERIMENT, Trapezoid(0.09), dt_s=0.0005, method="tustin")
    assert np.max(np.abs(e.force_N - t.force_N)) < 0.01 * np.max(e.force_N)


def test_velocity_control_baseline_has_no_admittance():
    slow = replace(PAPER_SIMULATION, tau_c_s=4.0)
    v = simulate_velocity_control(slow, PAPER_SIMULATION_PROFILE)
    assert np.array_equal(v.v_ac_mps, v.v_xd_mps)
    assert v.x_r_m[-1] == pytest.approx(PAPER_SIMULATION_PROFILE.distance_m, rel=1e-3)
    # the slow crane lags: the force grows to K_e times the lag, far above the scheme's at tau_c = 0.1
    assert np.max(v.force_N) > 1.5 * np.max(simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE).force_N)


def test_nonlinear_pendulum_close_to_design_model():
    profile = Trapezoid(0.09)
    lin = simulate_scheme(PAPER_EXPERIMENT, profile)
    pend = simulate_scheme(PAPER_EXPERIMENT, profile, plant=DynamicPendulum(PendulumParams(10.0, 0.5)))
    assert np.max(pend.force_N) == pytest.approx(np.max(lin.force_N), rel=0.1)
    assert np.max(pend.force_N) != pytest.approx(np.max(lin.force_N), rel=1e-4)   # but not identical


def test_simulate_cli_writes_figures_and_mcap(tmp_path):
    out = subprocess.run([sys.executable, "-m", "rcbench", "simulate", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "peak F" in out.stdout
    for name in ("simulation_paper.png", "comparison_velocity_control.png", "experiment_offline.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    with open(tmp_path / "simulate.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert "/simulate/paper_simulation" in topics
        assert summary.statistics.message_count == 9 * 5001
        schema = next(iter(summary.schemas.values()))
        assert schema.encoding == "ros1msg" and b"float64 force_N" in schema.data
