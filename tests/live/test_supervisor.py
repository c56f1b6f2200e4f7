"""The safety supervisor (design.md §5): each limit, the order of the violations, the latch."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from rcbench.harness.live.supervisor import CycleInputs, StopCode, Supervisor
from rcbench.harness.verdict.suite import SupervisorLimits

LIMITS = SupervisorLimits(max_force_N=120.0, max_robot_speed_mps=0.25, max_crane_speed_mps=0.3,
                          x_min_m=0.3, x_max_m=0.9, state_timeout_periods=25, crane_status_timeout_s=0.1,
                          settle_s=1.0)
NOW_NS = 10_000_000_000
QUIET = CycleInputs(now_ns=NOW_NS, force_N=10.0, v_cmd_mps=0.05, x_cmd_m=0.5, v_crane_cmd_mps=0.05,
                    last_state_ns=NOW_NS - 4_000_000, last_crane_status_ns=NOW_NS - 10_000_000, crane_faults=0)


def supervisor() -> Supervisor:
    return Supervisor(LIMITS, period_s=0.004)          # 25 periods of 4 ms: a 100 ms state timeout


def test_a_quiet_cycle_runs():
    assert supervisor().check(QUIET) is None
    assert supervisor().check(replace(QUIET, crane_state=2, crane_remote=True)) is None   # REMOTE_ACTIVE


def test_a_latched_fault_is_named_before_the_state_it_causes():
    stop = supervisor().check(replace(QUIET, crane_faults=1, crane_fault_names="WATCHDOG", crane_state=4))
    assert stop.reason == "crane PLC reports fault(s) WATCHDOG"      # not also "not running": one reason


@pytest.mark.parametrize("change, code, words", [
    (dict(force_N=-120.5), StopCode.FORCE_LIMIT, "|F| = 120.5 N > limit 120 N"),
    (dict(v_cmd_mps=0.26), StopCode.ROBOT_SPEED_LIMIT, "robot |v_cmd| = 0.260 m/s > limit 0.25 m/s"),
    (dict(v_crane_cmd_mps=-0.31), StopCode.CRANE_SPEED_LIMIT, "crane |v_ac| = 0.310 m/s > limit 0.3 m/s"),
    (dict(x_cmd_m=0.2999), StopCode.TRAVEL_LIMIT, "outside travel [0.3, 0.9] m"),
    (dict(last_state_ns=NOW_NS - 100_000_001), StopCode.STATE_LOST, "limit 100 ms; last 100.0 ms ago"),
    (dict(last_state_ns=None), StopCode.STATE_LOST, "last never"),
    (dict(last_crane_status_ns=NOW_NS - 150_000_000), StopCode.CRANE_STATUS_LOST, "within 100 ms (last 150.0 ms ago)"),
    (dict(crane_faults=1, crane_fault_names="WATCHDOG"), StopCode.CRANE_FAULT, "fault(s) WATCHDOG"),
    (dict(crane_state=5), StopCode.CRANE_FAULT, "crane PLC not running: state ENABLED"),
    (dict(crane_state=1, crane_remote=False), StopCode.CRANE_FAULT, "state READY, in Local mode (switch it to Remote)"),
    (dict(crane_state=2, crane_remote=False), StopCode.CRANE_FAULT, "state REMOTE_ACTIVE, in Local mode"),
    (dict(crane_state=1, crane_interlock=True), StopCode.CRANE_FAULT, "its zero-reference interlock refused a start"),
    (dict(dead_emulators=("iiwa",)), StopCode.EMULATOR_DEAD, "iiwa lost liveliness"),
    (dict(force_N=math.nan), StopCode.NONFINITE, "force is not finite (nan)"),
])
def test_each_limit_stops_naming_its_measured_value_and_limit(change, code, words):
    stop = supervisor().check(replace(QUIET, **change))
    assert stop is not None and stop.code == code and words in stop.reason, stop
    assert "also" not in stop.reason


def test_exactly_at_a_limit_still_runs():
    at = replace(QUIET, force_N=120.0, v_cmd_mps=0.25, x_cmd_m=0.9, last_state_ns=NOW_NS - 100_000_000,
                 last_crane_status_ns=NOW_NS - 100_000_000)
    assert supervisor().check(at) is None


def test_a_cycle_with_several_violations_stops_on_the_first_and_names_the_others():
    # a controller hang: the robot state is stale and the PLC's watchdog tripped, seen in one cycle
    hang = replace(QUIET, last_state_ns=NOW_NS - 103_600_000, crane_faults=1, crane_fault_names="WATCHDOG")
    stop = supervisor().check(hang)
    assert stop.code == StopCode.STATE_LOST
    assert stop.reason == ("no robot state for 25 periods (limit 100 ms; last 103.6 ms ago); "
                           "also crane PLC reports fault(s) WATCHDOG")


def test_a_non_finite_value_is_not_judged_against_the_limits():
    stop = supervisor().check(replace(QUIET, v_cmd_mps=math.inf))
    assert stop.code == StopCode.NONFINITE and "also" not in stop.reason


def test_the_stop_is_latched():
    sup = supervisor()
    first = sup.check(replace(QUIET, force_N=200.0))
    assert sup.check(QUIET) is first and sup.check(replace(QUIET, x_cmd_m=5.0)) is first
