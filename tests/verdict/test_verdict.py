"""The verdict's classification, with a scripted clock and a scripted witness (no real time anywhere).

Each recording is written through the real Recorder by ``write_synthetic_run``: the control loop is the
real ``PeriodicScheduler`` driven by a ``ScriptedClock`` (a cycle's work advances the wall and CPU
clocks by what the test says; a stall holds a sleeping loop), the measured signals are the design model
(so every controllers' criterion but the loop's passes), and the bench witness's messages are the
test's.  The analysis then judges the file exactly as ``rcbench trials`` and ``rcbench analyze`` do.
"""

from __future__ import annotations

import json
import os
import select
import signal
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rcbench.harness.recording.reader import load_recording
from rcbench.harness.verdict.analysis import AttemptStatus, CriterionKind, SuiteResult, analyze, loop_timing
from rcbench.harness.recording.recorder import Recorder
from rcbench.harness.live.scheduler import CommandCadence, PeriodicScheduler
from rcbench.harness.verdict.suite import CRITERIA, load_suite
from rcbench.harness.recording.synthetic import ScriptedClock, SyntheticOptions, suite_attachments, write_synthetic_run
from rcbench.harness.live.supervisor import StopCode
from rcbench.harness.live.witness import WITNESS_TOPIC, _intersect, witness_criteria

SHORT_SUITE = Path(__file__).parents[1] / "data" / "short_suite.toml"
SUITE = load_suite(SHORT_SUITE)
P_NS = int(SUITE.period_s * 1e9)            # 4 ms
MS = 1_000_000
TICK_NS = 10 * MS


def scripted_witness(steal_at: tuple[tuple[int, int], ...] = (), runq_at: tuple[tuple[int, int], ...] = (),
                     canaries_late: tuple[tuple[int, int], ...] = ()):
    """Witness messages at 100 Hz over a trial: ``steal_at`` (ns after the start, ticks) adds steal ticks to
    cpu0 at that time, ``runq_at`` (ns, ns) run-queue wait to the iiwa emulator, ``canaries_late`` (ns,
    length) makes both canaries late over that interval."""
    def records(t0: int, t1: int) -> list[dict]:
        out, steal, runq = [], 0, 0
        late = [[cpu, t0 + a, t0 + a + n] for a, n in canaries_late for cpu in (0, 1)]
        for t in range(t0, t1 + 10 * MS, 10 * MS):
            steal += sum(ticks for a, ticks in steal_at if t - 10 * MS < t0 + a <= t)
            runq += sum(ns for a, ns in runq_at if t - 10 * MS < t0 + a <= t)
            due = [x for x in late if x[2] <= t]
            late = [x for x in late if x[2] > t]
            out.append({"t_ns": t, "tick_ns": TICK_NS, "steal_ticks": [steal, 0],
                        "runq_ns": {"harness": 0, "iiwa": runq},
                        "late": [{"cpu": c, "deadline_ns": s, "wake_ns": e} for c, s, e in due],
                        "canaries": {"cpus": [0, 1], "rt": True}})
        return out
    return records


def judge(tmp_path: Path, **options):
    path = tmp_path / "run.mcap"
    opts = SyntheticOptions(**{"witness": scripted_witness(), **options})
    with Recorder(path, None, {}, suite_attachments(SUITE), lossless=True) as rec:
        write_synthetic_run(rec, SUITE, opts)
    return analyze(load_recording(path))


def criterion(trial, name: str):
    return next(c for c in trial.criteria if c.name == name)


def test_the_model_with_a_quiet_witness_passes(tmp_path):
    result = judge(tmp_path)
    (trial,) = result.trials
    assert trial.status is AttemptStatus.PASS, [c.verdict_text() for c in trial.failures()]
    assert result.exit_code() == 0
    assert criterion(trial, "loop_overruns").measured == 0
    assert criterion(trial, "witness_steal_ms").measured == 0 and criterion(trial, "witness_canary_ms").measured == 0


def test_a_12_ms_cpu_bound_cycle_fails_the_controllers(tmp_path):
    work = lambda k: (12 * MS, 12 * MS) if k == 700 else (200_000, 190_000)
    result = judge(tmp_path, work=work)
    (trial,) = result.trials
    assert trial.status is AttemptStatus.FAIL and trial.invalid_reasons == []
    overruns = criterion(trial, "loop_overruns")
    # the cycle itself, and the two deadlines of the grid it ran past (8 and 4 ms late; the third on time)
    assert overruns.measured == 3 and overruns.passed is False and overruns.kind is CriterionKind.CONTROLLER
    assert "1 cycle(s) over the period, 2 deadline(s) skipped" in overruns.note
    assert result.exit_code() == 1


def test_a_40_ms_stall_while_sleeping_with_steal_is_invalid_and_its_overruns_still_appear(tmp_path):
    stall = ((2000 * MS, 40 * MS),)
    result = judge(tmp_path, stalls_ns=stall, witness=scripted_witness(steal_at=((2010 * MS, 2), (2030 * MS, 2))))
    (trial,) = result.trials
    assert trial.status is AttemptStatus.INVALID
    assert any(r.startswith("FAIL witness_steal_ms: measured 40 ms") for r in trial.invalid_reasons), trial.invalid_reasons
    overruns = criterion(trial, "loop_overruns")          # discarded, but reported as measured
    assert overruns.passed is False and overruns.measured == 10     # 40 ms = 10 deadlines skipped
    assert result.exit_code() == 3


def test_the_same_stall_with_a_quiet_witness_is_the_controllers_failure(tmp_path):
    result = judge(tmp_path, stalls_ns=((2000 * MS, 40 * MS),))
    (trial,) = result.trials
    assert trial.status is AttemptStatus.FAIL and criterion(trial, "loop_overruns").measured == 10


@pytest.mark.parametrize("witness, figure", [
    (scripted_witness(runq_at=((3000 * MS, 12 * MS),)), "witness_runqueue_ms: measured 12 ms"),
    (scripted_witness(canaries_late=((3000 * MS, 5 * MS),)), "witness_canary_ms: measured 5 ms"),
])
def test_run_queue_wait_or_late_canaries_beyond_their_limits_make_an_attempt_invalid(tmp_path, witness, figure):
    (trial,) = judge(tmp_path, witness=witness).trials
    assert trial.status is AttemptStatus.INVALID and any(figure in r for r in trial.invalid_reasons), trial.invalid_reasons


def test_interference_within_the_limits_leaves_the_attempt_valid(tmp_path):
    witness = scripted_witness(steal_at=((1000 * MS, 1),), runq_at=((3000 * MS, 9 * MS),),
                               canaries_late=((4000 * MS, 3 * MS),))
    (trial,) = judge(tmp_path, witness=witness).trials
    assert trial.status is AttemptStatus.PASS, trial.invalid_reasons
    assert criterion(trial, "witness_steal_ms").measured == 10       # one tick: the counter's resolution


def test_blocking_9_ms_in_every_4_ms_cycle_counts_every_overrun_and_every_late_deadline(tmp_path):
    path = tmp_path / "run.mcap"
    opts = SyntheticOptions(witness=scripted_witness(), work=lambda k: (9 * MS, 100_000))     # off the CPU
    with Recorder(path, None, {}, suite_attachments(SUITE), lossless=True) as rec:
        write_synthetic_run(rec, SUITE, opts)
    rec = load_recording(path)
    result = analyze(rec)
    (trial,) = result.trials
    tim = rec.array("/control/timing")
    loop = loop_timing(tim, P_NS)
    n_deadlines = len(loop.lateness_ns)
    # the loop covers every deadline of the trial's grid, ran 4 cycles per 9 periods, each over the period
    assert loop.compute_overruns == len(tim) and loop.skipped == n_deadlines - len(tim)
    assert len(tim) == pytest.approx(n_deadlines * 4 / 9, abs=2)
    assert criterion(trial, "loop_overruns").measured == n_deadlines
    # every deadline after the first is late, by 0..8 ms: counted (in the figures), and the loop's own
    lateness_ms = loop.lateness_ns / 1e6
    assert np.all(lateness_ms[1:] >= 0) and lateness_ms.max() == pytest.approx(8.0, abs=0.01)
    assert np.mean(lateness_ms[1:]) == pytest.approx(4.0, abs=0.6) and loop.own[1:].all()
    assert result.timing["deadline_lateness_ms"]["n"] == n_deadlines
    assert trial.status is AttemptStatus.FAIL                 # the controllers' loop, not the bench


def test_an_invalid_attempt_then_a_passing_one_exits_0_with_both_reported(tmp_path):
    noisy = scripted_witness(steal_at=((1000 * MS, 3),))
    calls = iter([noisy, scripted_witness()])
    result = judge(tmp_path, trials=("short", "short"), witness=lambda a, b: next(calls)(a, b))
    assert [(t.name, t.attempt, t.status) for t in result.trials] == [
        ("short", 1, AttemptStatus.INVALID), ("short", 2, AttemptStatus.PASS)]
    assert result.verdict("short") is AttemptStatus.PASS and result.exit_code() == 0
    assert result.to_dict()["trials"][0]["invalid_reasons"]


def test_three_invalid_attempts_exit_3(tmp_path):
    result = judge(tmp_path, trials=("short",) * 3, witness=scripted_witness(canaries_late=((500 * MS, 6 * MS),)))
    assert [t.status for t in result.trials] == [AttemptStatus.INVALID] * 3 and [t.attempt for t in result.trials] == [1, 2, 3]
    assert result.verdict("short") is AttemptStatus.INVALID and result.exit_code() == 3


def test_a_failure_after_an_invalid_attempt_exits_1(tmp_path):
    calls = iter([scripted_witness(steal_at=((1000 * MS, 3),)), scripted_witness()])
    result = judge(tmp_path, trials=("short", "short"), witness=lambda a, b: next(calls)(a, b),
                   work=lambda k: (12 * MS, 12 * MS) if k == 700 else (200_000, 190_000))
    assert [t.status for t in result.trials] == [AttemptStatus.INVALID, AttemptStatus.FAIL]
    assert result.exit_code() == 1


def _stopped_before_the_trial(tmp_path: Path, witness) -> "SuiteResult":
    """A recording whose move to the start pose was stopped by the supervisor (the PLC's watchdog): 200
    cycles, the last one the stop, the harness's event naming it, the witness over the 2 s before."""
    path = tmp_path / "stop.mcap"
    with Recorder(path, None, {}, suite_attachments(SUITE), lossless=True) as rec:
        t_stop = time.monotonic_ns()
        for r in witness(t_stop - 2000 * MS, t_stop):
            rec.log(WITNESS_TOPIC, r["t_ns"], json.dumps(r).encode())
        for k in range(200):
            t = t_stop - (199 - k) * P_NS
            rec.cycle(t_ns=t, cycle=k, trial_time_s=k * 0.004, v_xd_mps=0.0, v_ar_mps=0.0, v_cmd_mps=-0.05, x_cmd_m=0.5,
                      x_r_m=0.5, v_xr_mps=-0.05, force_N=0.0, force_filtered_N=0.0, v_ac_mps=0.0, v_ac_sent_mps=0.0,
                      x_c_m=0.45, v_c_mps=0.0, state_age_s=0.001, crane_state=2, crane_faults=0,
                      supervisor=int(StopCode.CRANE_FAULT) if k == 199 else 0)
            rec.timing(cycle=k, scheduled_ns=t, wake_ns=t, compute_ns=100_000, cpu_ns=90_000, overrun=0)
        rec.event("error", "move to start: supervisor stop: crane PLC reports fault(s) WATCHDOG", stop_code=7)
    return analyze(load_recording(path))


def test_a_stop_before_any_trial_is_the_controllers_failure_with_a_quiet_witness(tmp_path):
    result = _stopped_before_the_trial(tmp_path, scripted_witness())
    [stop] = result.phase_stops
    assert stop.status is AttemptStatus.FAIL and "WATCHDOG" in stop.reason and stop.invalid_reasons == []
    [not_run] = result.trials
    assert not_run.status is AttemptStatus.FAIL and criterion(not_run, "supervisor_stops").passed is False
    assert result.exit_code() == 1


def test_a_stop_before_any_trial_with_steal_witnessed_is_invalid_not_failed(tmp_path):
    result = _stopped_before_the_trial(tmp_path, scripted_witness(steal_at=((1500 * MS, 3),)))   # 30 ms, 0.5 s before
    [stop] = result.phase_stops
    assert stop.status is AttemptStatus.INVALID and "witness_steal_ms" in stop.invalid_reasons[0]
    assert result.trials[0].status is AttemptStatus.INVALID and result.exit_code() == 3
    # steal 1.5 s before the stop is outside the second that judges it: the controllers' failure
    early = _stopped_before_the_trial(tmp_path / "early", scripted_witness(steal_at=((200 * MS, 3),)))
    assert early.phase_stops[0].status is AttemptStatus.FAIL and early.exit_code() == 1


def test_a_statistic_over_too_few_samples_is_na_never_a_pass(tmp_path):
    (trial,) = judge(tmp_path, state_every_cycles=20).trials      # 76 states in 6 s: 75 inter-arrivals
    jitter = criterion(trial, "state_jitter_p99_ms")
    assert jitter.measured is None and jitter.passed is None
    assert jitter.note.startswith("n/a: too few samples (n = 75 < 100)")
    assert trial.status is AttemptStatus.PASS                     # n/a is neither a pass nor a failure


def test_no_witness_in_the_recording_is_na(tmp_path):
    (trial,) = judge(tmp_path, witness=None).trials
    steal = criterion(trial, "witness_steal_ms")
    assert steal.measured is None and steal.passed is None and steal.note.startswith("n/a")


# --- the parts --------------------------------------------------------------------------------------

def test_the_grid_never_moves_and_late_deadlines_are_skipped_not_forgotten():
    clock = ScriptedClock(0)
    s = PeriodicScheduler(0.004, 0.0, clock)
    s.start(0)
    first = s.wait()
    assert (first.cycle, first.scheduled_ns, first.wake_ns, first.missed) == (0, 4 * MS, 4 * MS, 0)
    clock.work(13 * MS, 13 * MS)                   # runs until 17 ms: deadlines 8, 12 and 16 ms are past
    late = s.wait()
    assert (late.cycle, late.scheduled_ns, late.wake_ns, late.missed, late.last_cycle) == (1, 8 * MS, 17 * MS, 2, 3)
    nxt = s.wait()
    assert (nxt.cycle, nxt.scheduled_ns, nxt.missed) == (4, 20 * MS, 0)     # still on the original grid


def test_a_device_command_is_never_skipped_with_the_deadlines_that_were():
    # the 10 ms CAN command over a 4 ms loop: every 2nd cycle, never less often than the PLC expects
    crane = CommandCadence(0.010, 0.004)
    assert [k for k in range(12) if crane.due(k)] == [0, 2, 4, 6, 8, 10]
    # a wake-up after one skipped deadline runs cycle 13, then 15, 17, ... (odd from now on): each is due
    skips = CommandCadence(0.010, 0.004)
    cycles = [0, 1, 3, 4, 5, 7, 9, 11, 13, 14]
    sent = [k for k in cycles if skips.due(k)]
    assert sent == [0, 3, 4, 7, 9, 11, 13, 14] and max(b - a for a, b in zip(sent, sent[1:])) <= 3
    # the robot's 4 ms pose over a 1 ms loop: every 4th cycle; over a 4 ms loop: every cycle
    robot = CommandCadence(0.004, 0.001)
    assert [k for k in range(9) if robot.due(k)] == [0, 4, 8]
    every = CommandCadence(0.004, 0.004)
    assert all(every.due(k) for k in range(5))


def test_wake_error_counts_the_deadlines_the_loop_slept_through_not_its_own_overruns():
    dt = np.dtype([("cycle", "<i8"), ("scheduled_ns", "<i8"), ("wake_ns", "<i8"), ("compute_ns", "<i8"),
                   ("cpu_ns", "<i8"), ("overrun", "u1")])
    # woken 10 ms late for deadline 4 ms (asleep: platform), then a 6 ms cycle makes deadline 20 ms late (own)
    tim = np.array([(0, 4 * MS, 14 * MS, 1 * MS, 1 * MS, 0), (3, 16 * MS, 16 * MS, 6 * MS, 6 * MS, 1),
                    (4, 20 * MS, 22 * MS, 1 * MS, 1 * MS, 0)], dt)
    loop = loop_timing(tim, P_NS)
    assert (loop.lateness_ns / MS).tolist() == [10, 6, 2, 0, 2]
    assert loop.own.tolist() == [False, False, False, False, True]
    assert (loop.compute_overruns, loop.skipped, loop.overruns) == (1, 2, 3)
    assert loop.first.tolist() == [True, False, False, True, True]
    assert (loop.wake_error_ns / MS).tolist() == [10, 0]          # the wake-ups it slept for; skips are overruns


@pytest.mark.parametrize("as_written", [lambda c, s, e: {"cpu": c, "deadline_ns": s, "wake_ns": e},
                                        lambda c, s, e: [c, s, e]],       # recordings before 2026-12-22
                         ids=["objects", "triples"])
def test_canaries_late_together_is_the_intersection_across_cpus(as_written):
    assert _intersect([(0, 10), (20, 30)], [(5, 25)]) == [(5, 10), (20, 25)]
    recs = [{"t_ns": t, "tick_ns": TICK_NS, "steal_ticks": [0, 0], "runq_ns": {}, "canaries": {"cpus": [0, 1], "rt": True},
             "late": [as_written(0, 100 * MS, 107 * MS), as_written(1, 103 * MS, 110 * MS)] if t == 120 * MS else []}
            for t in range(0, 300 * MS, 10 * MS)]
    value, note = witness_criteria(recs, 0, 300 * MS, 100 * MS)["witness_canary_ms"]
    assert value == pytest.approx(4.0) and "cpu0 7.00 ms" in note
    recs[0]["canaries"]["rt"] = recs[-1]["canaries"]["rt"] = False
    assert witness_criteria(recs, 0, 300 * MS, 100 * MS)["witness_canary_ms"][0] is None     # not SCHED_FIFO: n/a


def _control_cpu_records(late_cpu: int, runq_ms: float | None, control_cpus: list[int]) -> list[dict]:
    """Witness messages over 300 ms: cpu ``late_cpu``'s canary woken 6 ms late at 100 ms, ``runq_ms`` of it
    on its run queue (None: a canary that did not report it), the control thread pinned to ``control_cpus``."""
    late = {"cpu": late_cpu, "deadline_ns": 100 * MS, "wake_ns": 106 * MS}
    if runq_ms is not None:
        late["runq_ns"] = int(runq_ms * MS)
    return [{"t_ns": t, "tick_ns": TICK_NS, "steal_ticks": [0, 0], "runq_ns": {}, "control_cpus": control_cpus,
             "canaries": {"cpus": [0, 1], "rt": True}, "late": [late] if t == 110 * MS else []}
            for t in range(0, 300 * MS, 10 * MS)]


def test_the_control_threads_own_cpu_not_taking_interrupts_is_a_bench_condition():
    # the control thread pinned to cpu1, its canary woken 6 ms late with 0.2 ms of it on its run queue: its
    # timer interrupt came 5.8 ms late (the vCPU not running) -- on 2026-12-22 two suites FAILed on one
    # deadline 4.3 and 7.0 ms late this way, the other CPU's canary on time (steal +2 ticks, then none)
    value, note = witness_criteria(_control_cpu_records(1, 0.2, [1]), 0, 300 * MS, 100 * MS)["witness_canary_ms"]
    assert value == pytest.approx(5.8) and "cpu1: its canary's timer 5.80 ms late" in note
    # woken on time and kept on its run queue (a controller hogging its CPU, a kernel server): not excused
    assert witness_criteria(_control_cpu_records(1, 5.9, [1]), 0, 300 * MS, 100 * MS)["witness_canary_ms"][0] == pytest.approx(0.1)
    # a canary that did not say (an older recording), the other CPU, the control thread not pinned
    assert witness_criteria(_control_cpu_records(1, None, [1]), 0, 300 * MS, 100 * MS)["witness_canary_ms"][0] == 0
    assert witness_criteria(_control_cpu_records(0, 0.2, [1]), 0, 300 * MS, 100 * MS)["witness_canary_ms"][0] == 0
    assert witness_criteria(_control_cpu_records(1, 0.2, [0, 1]), 0, 300 * MS, 100 * MS)["witness_canary_ms"][0] == 0


def test_the_canary_reports_its_own_run_queue_wait_with_each_late_wake():
    import subprocess
    import sys

    from rcbench.harness.live.canary import RECORD

    r, w = os.pipe()
    proc = subprocess.Popen([sys.executable, "-m", "rcbench.harness.live.canary", str(max(os.sched_getaffinity(0))),
                             str(w)], pass_fds=(w,))
    os.close(w)
    try:
        first = os.read(r, RECORD.size)
        assert RECORD.unpack(first)[0] == -1              # (-1, SCHED_FIFO obtained, 0)
        proc.send_signal(signal.SIGSTOP)                  # a 30 ms stop: one late wake-up, on no run queue
        time.sleep(0.03)
        proc.send_signal(signal.SIGCONT)
        assert select.select([r], [], [], 5.0)[0], "no late wake-up reported"
        deadline, wake, runq = RECORD.unpack(os.read(r, RECORD.size))
        assert wake - deadline >= 25 * MS and 0 <= runq < wake - deadline
    finally:
        proc.kill()
        proc.wait()
        os.close(r)


def test_every_criterion_has_a_kind_and_the_short_suite_judges_the_shipped_limits():
    shipped = load_suite()
    assert {kind for _, _, kind in CRITERIA.values()} == set(CriterionKind)
    model_based = {"velocity_error_rms_mps", "peak_force_N", "force_error_rms_N", "final_gap_m"}
    for name in CRITERIA:
        short, ship = SUITE.trial("short").criteria[name], shipped.trials[0].criteria[name]
        if name not in model_based:
            assert (short.min, short.max) == (ship.min, ship.max), name
    assert SUITE.analysis == shipped.analysis and SUITE.supervisor == shipped.supervisor


class Holding:
    """A runtime whose robot holds until the judge answers (or 30 s)."""

    def hold(self, duration_s, name, until):
        deadline = time.monotonic() + 30
        while not until() and time.monotonic() < deadline:
            time.sleep(0.01)
        return SimpleNamespace(completed=True, reason="")


def test_the_attempt_judge_starts_again_after_it_was_closed(tmp_path):
    """A stop while judging closes the judge; the next attempt's judging starts a new one instead of
    writing into the closed pipe (which ended a whole suite with a BrokenPipeError)."""
    from rcbench.harness.live.session import AttemptJudge

    judge = AttemptJudge()
    try:
        judge.close()
        status, why = judge.judge(Holding(), tmp_path / "missing.mcap", "A", 1)
        assert status == "unknown" and "could not be judged" in why and "missing.mcap" in why
    finally:
        judge.close()


def test_a_judge_that_does_not_answer_in_time_is_abandoned_without_waiting_and_replaced(tmp_path):
    """The control thread must be back in its loop within a PLC watchdog period: a judge that did not answer
    is killed, not waited for (a starved judge took 3.95 s to exit and the PLC's watchdog tripped); the next
    judging starts a new one, at the judge's nice level (never SCHED_IDLE)."""
    import os

    from rcbench.harness.verdict.analysis import JUDGE_NICE
    from rcbench.harness.live.session import AttemptJudge

    class TimedOut:                      # the hold ran out at once: no answer yet
        def hold(self, duration_s, name, until):
            return SimpleNamespace(completed=True, reason="")

    judge = AttemptJudge()
    try:
        first = judge.proc
        os.kill(first.pid, signal.SIGSTOP)          # a judge that cannot run (it cannot even die)
        t0 = time.monotonic()
        status, why = judge.judge(TimedOut(), tmp_path / "missing.mcap", "A", 1)
        assert time.monotonic() - t0 < 0.5 and (status, why) == ("unknown", "no answer in time")
        status, why = judge.judge(Holding(), tmp_path / "missing.mcap", "A", 1)
        assert judge.proc is not first and status == "unknown" and "missing.mcap" in why
        assert os.getpriority(os.PRIO_PROCESS, judge.proc.pid) == JUDGE_NICE
        assert os.sched_getscheduler(judge.proc.pid) == os.SCHED_OTHER
        os.kill(first.pid, signal.SIGCONT)          # now it can die; close() reaps it
    finally:
        judge.close()
    assert first.poll() is not None and judge.proc.poll() is not None


def test_an_attempt_stopped_while_being_judged_is_judged_again_and_keeps_its_re_run(tmp_path):
    """A supervisor stop in the hold while the judge reads the recording left the attempt "unknown", and an
    invalid attempt then got no re-run (exit 3 where a valid attempt was still possible)."""
    from rcbench.harness.live.session import run_attempts

    done = SimpleNamespace(completed=True, reason="")

    class Runtime:
        suite = SimpleNamespace(supervisor=SimpleNamespace(settle_s=0.0))
        phases: list[str] = []

        def run_trial(self, spec, attempt):
            self.phases.append(f"{spec.name}#{attempt}")
            return SimpleNamespace(completed=True, reason="", name=spec.name, extra={"attempt": attempt})

        def hold(self, duration_s, name):
            self.phases.append("hold")
            return done

        def move_to_start(self):
            self.phases.append("start")
            return done

    class Judge:                                # scripted answers, in order
        def __init__(self, answers):
            self.answers, self.asked = list(answers), []

        def judge(self, runtime, mcap, trial, attempt):
            self.asked.append((trial, attempt))
            return self.answers.pop(0)

    runtime, outcomes = Runtime(), []
    judge = Judge([("unknown", "stopped while judging: crane PLC reports fault(s) WATCHDOG"),
                   ("INVALID", "witness_steal_ms"), ("PASS", "")])
    run_attempts(runtime, [SimpleNamespace(name="A")], 3, tmp_path / "t.mcap", SimpleNamespace(print=lambda *a: None),
                 lambda: False, outcomes, judge)
    assert judge.asked == [("A", 1), ("A", 1), ("A", 2)]          # attempt 1 judged again, then re-run
    assert [o.extra["attempt"] for o in outcomes] == [1, 2]
    assert runtime.phases[:3] == ["A#1", "hold", "start"] and runtime.phases[-1] == "A#2"


def test_the_recorders_run_queue_wait_is_named_but_not_judged():
    """The recorder only observes (every message carries its source's stamp): its waiting is reported beside
    the witness's figure, which is the worst process in the loop (recordings without per-thread figures)."""
    from rcbench.harness.live.witness import witness_criteria

    records, wait = [], {"harness": 0, "iiwa": 0, "recorder": 0}
    for k in range(101):                                 # 1 s at 100 Hz
        wait["recorder"] += 5 * MS                       # 50 ms per 100 ms
        wait["iiwa"] += 3 * MS if 40 <= k < 44 else 0    # 12 ms in one 100 ms window
        records.append({"t_ns": k * 10 * MS, "tick_ns": TICK_NS, "steal_ticks": [0, 0], "runq_ns": dict(wait),
                        "late": [], "canaries": {"cpus": [0, 1], "rt": True}})
    figure, note = witness_criteria(records, 0, 1000 * MS, 100 * MS)["witness_runqueue_ms"]
    assert figure == pytest.approx(12.0) and note.startswith("iiwa at +0.3")
    assert "(worst process of harness, iiwa)" in note and "recorder 50.0 ms" in note and "not judged" in note


def test_the_witness_judges_the_worst_thread_not_the_sum_of_parallel_threads():
    """Two iiwa threads waiting 8 ms each in the same 100 ms: no work waited more than 8 ms (PASS at the
    10 ms limit), though the process's sum is 16 ms; a thread that starts mid-attempt counts from its start."""
    from rcbench.harness.live.witness import witness_criteria

    records, main, io, late = [], 0, 0, None
    for k in range(101):
        main += 2 * MS if 40 <= k < 44 else 0
        io += 2 * MS if 40 <= k < 44 else 0
        if k >= 50:                                       # a thread started at +0.5 s with 1 s of history
            late = 1000 * MS if late is None else late + (11 * MS if k == 70 else 0)
        threads = {"11 python": main, "12 tx-0": io, **({"13 rx-1": late} if late is not None else {})}
        records.append({"t_ns": k * 10 * MS, "tick_ns": TICK_NS, "steal_ticks": [0, 0],
                        "runq_ns": {"iiwa": main + io + (late or 0)}, "runq_thread_ns": {"iiwa": threads},
                        "late": [], "canaries": {"cpus": [0, 1], "rt": True}})
    figure, note = witness_criteria(records[:50], 0, 490 * MS, 100 * MS)["witness_runqueue_ms"]
    assert figure == pytest.approx(8.0) and note.startswith("iiwa thread 1") and " at +0.3" in note
    assert "iiwa 16.0 ms" in note                         # the sum, named, not judged
    figure, note = witness_criteria(records, 0, 1000 * MS, 100 * MS)["witness_runqueue_ms"]
    assert figure == pytest.approx(11.0) and note.startswith("iiwa thread 13 rx-1 at +0.6")


def test_the_witness_samples_the_control_thread_apart_from_its_process():
    import os
    import threading

    from rcbench.harness.live.witness import _parse_who, _RunQueue

    assert _parse_who(12) == (12, None, None) and _parse_who("12/13") == (12, 13, None)
    assert _parse_who("12/-13") == (12, None, 13)
    stop = threading.Event()
    helper = threading.Thread(target=stop.wait)
    helper.start()
    try:
        pid, main = os.getpid(), threading.get_native_id()
        assert set(_RunQueue(pid, only_tid=main).fds) == {main}
        rest = set(_RunQueue(pid, except_tid=main).fds)
        assert main not in rest and helper.native_id in rest
        assert set(_RunQueue(pid).fds) == rest | {main}
    finally:
        stop.set()
        helper.join()
