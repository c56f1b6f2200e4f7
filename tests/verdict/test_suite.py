"""Suite TOML loading: the shipped suite, and every kind of invalid file."""

import re

import pytest

from rcbench.controllers.simulation import PAPER_EXPERIMENT, simulate_scheme
from rcbench.harness.verdict.suite import CRITERIA, SuiteError, load_bench, load_suite, parse_suite

SHIPPED = load_suite().source_text


def test_shipped_suite_is_the_paper_experiment():
    s = load_suite()
    assert s.scheme == PAPER_EXPERIMENT
    assert [t.trapezoid.v_peak_mps for t in s.trials] == [0.15, 0.09, 0.045]
    assert (s.environment.mass_kg, s.environment.rope_m, s.environment.K_e) == (10.0, 0.5, 200.0)
    assert s.period_s == 0.004 and s.crane_command_period_s == 0.010
    for t in s.trials:
        assert set(t.criteria) == set(CRITERIA)            # every criterion judged in every trial
        assert all(lim.source for lim in t.criteria.values())


def test_shipped_trials_fit_the_reach_and_settle():
    """The model's robot travel stays inside the supervisor window; >= 8 s settle after the motion."""
    s = load_suite()
    for t in s.trials:
        m = simulate_scheme(s.scheme, t.trapezoid, dt_s=s.period_s)
        assert s.supervisor.x_min_m <= s.start_x_m + m.x_r_m.min()
        assert s.start_x_m + m.x_r_m.max() <= s.supervisor.x_max_m
        assert t.trapezoid.duration_s - t.trapezoid.motion_end_s >= 8.0
        # model peak force inside the trial's own peak-force band
        lim = t.criteria["peak_force_N"]
        assert lim.min < m.force_N.max() < lim.max


def _edit(pattern, repl, count=1):
    text, n = re.subn(pattern, repl, SHIPPED, count=count, flags=re.M)
    assert n, pattern
    return text


@pytest.mark.parametrize("text, message", [
    (_edit(r'^peak_force_N = \{ min = 19.5, max = 50.6', 'peak_force_N = { min = 19.5, max = "abc"'),
     "trial[1].criteria.peak_force_N.max: expected a number >= 0, got 'abc'"),
    (_edit(r'^max_force_N = 120.0', 'max_force_N = -5.0'), "supervisor.max_force_N: expected a number > 0, got -5.0"),
    (_edit(r'^max_force_N = 120.0\n', ''), "supervisor.max_force_N: missing"),
    (_edit(r'^settle_s = 0.5', 'settle_s = 0.5\nsettle_time = 3'), "supervisor.settle_time: unknown key"),
    (_edit(r'^loop_overruns = \{ max = 0,', 'loop_overruns = { max = -1,'),
     "criteria.loop_overruns.max: expected a number >= 0, got -1"),
    (_edit(r'^loop_overruns = ', 'loop_overrunz = '), "criteria.loop_overrunz: unknown key"),
    (_edit(r'^velocity_error_rms_mps = \{ max = 0.015, source = "[^"]*" \}', 'velocity_error_rms_mps = { max = 0.015 }'),
     "trial[0].criteria.velocity_error_rms_mps.source: missing"),
    (_edit(r'^final_gap_m = \{ max = 0.010,', 'final_gap_m = { min = 0.5, max = 0.010,'),
     "criteria.final_gap_m: min (0.5) > max (0.01)"),
    (_edit(r'^cruise_s = 1.5', 'cruise_s = 30.0'), "trial[0]: duration_s (13.0) is shorter"),
    (_edit(r'^K = 600.0', 'K = true'), "crane.K: expected a number > 0, got True"),
    (_edit(r'^start_x_m = 0.40', 'start_x_m = 0.9'), "start_x_m: 0.9 outside the supervisor's travel window"),
    (_edit(r'^name = "B"', 'name = "A"'), "trial: names must be unique"),
    (SHIPPED + "\n[bogus]\nx = 1\n", "bogus: unknown key"),
    ("name = ", "not valid TOML"),
    (_edit(r'^state_timeout_periods = 25', 'state_timeout_periods = 2.5'),
     "supervisor.state_timeout_periods: expected an integer >= 1, got 2.5"),
])
def test_invalid_suites_name_key_and_problem(text, message):
    with pytest.raises(SuiteError) as exc:
        parse_suite(text)
    assert message in str(exc.value)


def test_missing_trials_and_file(tmp_path):
    head = SHIPPED.split("[[trial]]")[0]
    with pytest.raises(SuiteError, match=r"trial: expected at least one \[\[trial\]\]"):
        parse_suite(head)
    with pytest.raises(FileNotFoundError):
        load_suite(tmp_path / "nope.toml")


def test_trial_criteria_override_defaults(tmp_path):
    text = _edit(r'^force_error_rms_N = \{ max = 7.8,', 'loop_overruns = { max = 3, source = "x" }\nforce_error_rms_N = { max = 7.8,')
    p = tmp_path / "s.toml"
    p.write_text(text)
    s = load_suite(p)
    assert s.trial("A").criteria["loop_overruns"].max == 3
    assert s.trial("B").criteria["loop_overruns"].max == 0


def test_example_bench_file_is_loopback_and_valid():
    from importlib import resources

    path = resources.files("rcbench.harness").joinpath("benches", "example_real.toml")
    b = load_bench(path)
    assert b.robot_ip == "127.0.0.1" and b.pc_ip == "127.0.0.1"
    assert (b.robot_port, b.pc_port) == (30002, 30008)


def test_bench_file_rejects_bad_address(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text('[robot]\nip = "robot.local"\nport = 30002\n[pc]\nip = "127.0.0.1"\nport = 30008\n'
                 '[crane]\nchannel = "vcan0"\nrated_speed_mps = { bridge = 1.0, trolley = 1.0, hoist = 0.1 }\n')
    with pytest.raises(SuiteError, match="robot.ip: expected an IPv4 address, got 'robot.local'"):
        load_bench(p)


def test_the_command_step_limit_is_the_iiwa_emulators_hazard_threshold():
    """The suites' robot_command_step_max_mm and the emulated robot's hazard_step_mm are one figure: a
    trial that passes never made the emulator record a hazard, and a hazard always fails the trial."""
    from pathlib import Path

    from rcbench.emulators.iiwa import IiwaConfig

    short = Path(__file__).parents[1] / "data" / "short_suite.toml"
    for suite in (load_suite(), load_suite(short)):
        limit = suite.trials[0].criteria["robot_command_step_max_mm"]
        assert limit.max == IiwaConfig().hazard_step_mm == IiwaConfig.from_toml().hazard_step_mm
