"""Offline analysis of an rcbench MCAP recording: metrics and verdicts from the file alone (design.md §6).

:func:`analyze` segments a recording (read by :mod:`rcbench.harness.recording.reader`) by its ``/trial``
records and judges every trial against the limits of the suite TOML attached to the file (so the verdicts
need nothing but the file); each measured signal is compared with the design model (``simulate_scheme``)
of that suite.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from functools import cached_property
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.reader import Recording, RecordingError, load_recording
from rcbench.harness.live.witness import WITNESS_TOPIC, witness_criteria
from rcbench.harness.verdict.suite import CRITERIA, CriterionKind, Limit, Suite, SuiteError, TrialSpec, parse_suite

log = logging.getLogger("rcbench.harness.verdict.analysis")

#: Topics decoded by default (what :func:`analyze` needs); every other topic is only counted.
ANALYSIS_TOPICS = ("/control/cycle", "/control/timing", "/iiwa/command", "/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx",
                   "/wire/can/rx", "/emulator/iiwa/wire_rx", "/emulator/crane/wire_rx", "/plant/truth",
                   "/plant/contact_force", "/trial", "/events", WITNESS_TOPIC)



def read_for_analysis(path: str | Path, log_warnings: bool = True) -> Recording:
    """The recording with the topics :func:`analyze` reads decoded (the rest only counted): the fast path."""
    return load_recording(path, ANALYSIS_TOPICS, log_warnings)


def attached_suite(rec: Recording) -> Suite | None:
    """The suite the run attached to its file (its limits are the verdict's), or None."""
    toml = rec.suite_toml
    return None if toml is None else parse_suite(*toml)


# --- results -----------------------------------------------------------------------------------------

class AttemptStatus(str, Enum):
    """One attempt's verdict: INVALID when a bench condition failed (the bench could not judge the
    controllers), else PASS or FAIL on every controllers' criterion, nothing excused."""

    PASS = "PASS"
    FAIL = "FAIL"
    INVALID = "INVALID"


#: exit codes of ``rcbench trials`` / ``rcbench analyze`` (2 is a usage or configuration error)
EXIT_PASS, EXIT_FAIL, EXIT_USAGE, EXIT_NO_VALID_ATTEMPT = 0, 1, 2, 3


@dataclass
class CriterionResult:
    name: str
    measured: float | None          # None: not measured, or too few samples (see note)
    limit: float | tuple[float, float]
    comparator: str                 # "<=", ">=", "in"
    unit: str
    passed: bool | None             # None: n/a (not measured on this bench, or too few samples)
    source: str
    note: str = ""
    kind: CriterionKind = CriterionKind.CONTROLLER

    def verdict_text(self) -> str:
        lim = f"[{self.limit[0]:g}, {self.limit[1]:g}]" if isinstance(self.limit, tuple) else f"{self.limit:g}"
        m = "n/a" if self.measured is None else f"{self.measured:.4g}"
        state = "PASS" if self.passed else "n/a" if self.passed is None else "FAIL"
        text = f"{state} {self.name}: measured {m} {self.unit}, limit {self.comparator} {lim} {self.unit}"
        return f"{text} ({self.note})" if self.passed is None and self.note else text

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind.value, "measured": self.measured, "limit": self.limit,
                "comparator": self.comparator, "unit": self.unit, "passed": self.passed, "source": self.source,
                "note": self.note}


@dataclass
class TrialResult:
    """One attempt of one trial (``name`` is the trial's, ``attempt`` counts from 1; 0 = never run)."""

    name: str
    spec: TrialSpec | None
    criteria: list[CriterionResult]
    stop_reason: str | None
    complete: bool                  # the recording holds the trial's end record
    t_start_ns: int = 0
    t_end_ns: int = 0
    signals: dict[str, np.ndarray] = field(default_factory=dict, repr=False)   # measured, for plots
    model: dict[str, np.ndarray] = field(default_factory=dict, repr=False)     # design model, for plots
    notes: list[str] = field(default_factory=list)
    attempt: int = 1
    status: AttemptStatus = AttemptStatus.FAIL
    invalid_reasons: list[str] = field(default_factory=list)   # the failed bench criteria, with figures

    @property
    def passed(self) -> bool:
        return self.status is AttemptStatus.PASS

    def failures(self) -> list[CriterionResult]:
        return [c for c in self.criteria if c.passed is False]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "attempt": self.attempt, "status": self.status.value, "passed": self.passed,
                "invalid_reasons": self.invalid_reasons, "complete": self.complete,
                "stop_reason": self.stop_reason, "duration_s": (self.t_end_ns - self.t_start_ns) / 1e9,
                "t_start_ns": self.t_start_ns, "t_end_ns": self.t_end_ns,
                "notes": self.notes, "criteria": [c.to_dict() for c in self.criteria]}


def classify(criteria: list[CriterionResult], complete: bool, stop_reason: str | None) -> tuple[AttemptStatus, list[str]]:
    """INVALID if any bench condition failed (its verdict text is the reason); else FAIL if the attempt is
    incomplete, was stopped, or failed any controllers' criterion; else PASS."""
    reasons = [c.verdict_text() + (f" ({c.note})" if c.note else "") for c in criteria
               if c.kind is CriterionKind.BENCH and c.passed is False]
    if reasons:
        return AttemptStatus.INVALID, reasons
    failed = any(c.passed is False for c in criteria)
    if failed or not complete or stop_reason:
        return AttemptStatus.FAIL, []
    return AttemptStatus.PASS, []


@dataclass
class PhaseStop:
    """A supervisor stop outside every trial (the move to a start pose, a settle, the hold while an attempt
    is judged).  The controllers' failure (FAIL) unless the bench witness measured interference beyond its
    limits in the second before it (INVALID: the bench could not keep its conditions)."""

    t_ns: int
    reason: str
    witness: list[CriterionResult]           # the witness's criteria over the second before the stop

    @property
    def invalid_reasons(self) -> list[str]:
        return [c.verdict_text() + (f" ({c.note})" if c.note else "") for c in self.witness if c.passed is False]

    @property
    def status(self) -> AttemptStatus:
        return AttemptStatus.INVALID if self.invalid_reasons else AttemptStatus.FAIL

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns, "reason": self.reason, "status": self.status.value,
                "invalid_reasons": self.invalid_reasons}


@dataclass
class SuiteResult:
    suite_name: str
    trials: list[TrialResult]                # every attempt, in the order run
    truncated: bool
    warnings: list[str]
    timing: dict[str, dict[str, float]]      # overall statistics (ms): name -> {p50, p99, max, n}
    phase_stops: list[PhaseStop] = field(default_factory=list)

    def trial_names(self) -> list[str]:
        return list(dict.fromkeys(t.name for t in self.trials))

    def attempts(self, trial: str) -> list[TrialResult]:
        return [t for t in self.trials if t.name == trial]

    def verdict(self, trial: str) -> AttemptStatus:
        """The deciding (last) attempt's status."""
        attempts = self.attempts(trial)
        if not attempts:
            raise KeyError(f"no attempt of trial {trial!r}")
        return attempts[-1].status

    def exit_code(self) -> int:
        """0 every trial PASS; 1 any trial's deciding attempt FAIL (or a truncated recording); 3 a trial
        had no valid attempt."""
        verdicts = [self.verdict(n) for n in self.trial_names()]
        if not verdicts or self.truncated or AttemptStatus.FAIL in verdicts \
                or any(s.status is AttemptStatus.FAIL for s in self.phase_stops):
            return EXIT_FAIL
        if AttemptStatus.INVALID in verdicts:
            return EXIT_NO_VALID_ATTEMPT
        return EXIT_PASS

    @property
    def passed(self) -> bool:
        return self.exit_code() == EXIT_PASS

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite_name, "passed": self.passed, "exit_code": self.exit_code(),
                "verdicts": {n: self.verdict(n).value for n in self.trial_names()}, "truncated": self.truncated,
                "warnings": self.warnings, "timing": self.timing, "trials": [t.to_dict() for t in self.trials],
                "phase_stops": [p.to_dict() for p in self.phase_stops]}


# --- metric helpers ----------------------------------------------------------------------------------

def match_latency_ns(tx_t: np.ndarray, tx_digest: np.ndarray, rx_t: np.ndarray, rx_digest: np.ndarray,
                     window_ns: int) -> np.ndarray:
    """For each send, the delay to the first receive of the same digest at or after it (ns); -1 if none
    within ``window_ns``; -1 too where the same payload was also sent within ``window_ns`` before or after:
    a receive cannot be told apart then (a robot holding its pose sends identical commands every cycle, and
    a lost one must not be matched to the next one's arrival a period later).  Vectorised: one lexsort by
    (digest, time)."""
    if len(tx_t) == 0:
        return np.zeros(0, np.int64)
    if len(rx_t) == 0:
        return np.full(len(tx_t), -1, np.int64)
    dig = np.concatenate((tx_digest.astype(np.uint64), rx_digest.astype(np.uint64)))
    t = np.concatenate((tx_t.astype(np.int64), rx_t.astype(np.int64)))
    is_rx = np.concatenate((np.zeros(len(tx_t), bool), np.ones(len(rx_t), bool)))
    # at equal times a receive sorts after its send (is_rx as the last key)
    order = np.lexsort((is_rx, t, dig))
    d_s, t_s, rx_s = dig[order], t[order], is_rx[order]
    n = len(order)
    pos = np.where(rx_s, np.arange(n), n)
    nxt = np.minimum.accumulate(pos[::-1])[::-1]       # index of the next receive at or after each row
    valid = nxt < n
    nxt_c = np.where(valid, nxt, 0)
    same = valid & (d_s[nxt_c] == d_s)
    lat = np.where(same, t_s[nxt_c] - t_s, -1)
    lat = np.where((lat >= 0) & (lat <= window_ns), lat, -1)
    tx_rows = ~rx_s
    lat_tx, d_tx, t_tx = lat[tx_rows], d_s[tx_rows], t_s[tx_rows]     # the sends, by (digest, time)
    repeat = (d_tx[1:] == d_tx[:-1]) & (t_tx[1:] - t_tx[:-1] <= window_ns)
    ambiguous = np.concatenate(([False], repeat)) | np.concatenate((repeat, [False]))
    out = np.empty(len(tx_t), np.int64)
    out[order[tx_rows]] = np.where(ambiguous, -1, lat_tx)
    return out


def _p99_ms(x_ns: np.ndarray, n_min: int, note: str = "", stream_recorded: bool = False) -> tuple[float | None, str]:
    """p99 in ms, or None with "n/a: too few samples (n < N)": a percentile of too few samples is no figure.
    None samples: "n/a" too where the recording holds the stream (``stream_recorded``: a trial stopped
    within its first cycles has none of it), else not measured (a missing stream fails its criterion)."""
    if len(x_ns) == 0 and not stream_recorded:
        return None, note                   # not measured at all: judged as such by _criterion
    if len(x_ns) < n_min:
        return None, f"n/a: too few samples (n = {len(x_ns)} < {n_min})" + (f"; {note}" if note else "")
    return float(np.percentile(np.asarray(x_ns, np.float64), 99)) / 1e6, note


def platform_stalls(tim: np.ndarray) -> dict[str, float]:
    """Descriptive only (never an excuse): the cycles woken past one of their deadlines and the longest
    such lateness (ms)."""
    if len(tim) == 0:
        return {"cycles": 0, "max_ms": 0.0}
    hit = (tim["overrun"] & rs.OVERRUN_LATE_WAKE) != 0
    if not np.any(hit):
        return {"cycles": 0, "max_ms": 0.0}
    late = (tim["wake_ns"] - tim["scheduled_ns"]).astype(np.float64)
    return {"cycles": int(np.count_nonzero(hit)), "max_ms": float(np.max(late[hit]) / 1e6)}


@dataclass
class LoopTiming:
    """The control loop against its original grid (every deadline ``scheduled + j * period`` a cycle
    covered, skipped ones included).  ``own``: the deadline was already past when the loop finished its
    previous cycle (its own work made it late); the others it was asleep for (the platform woke it late)."""

    lateness_ns: np.ndarray          # one per deadline of the grid
    own: np.ndarray                  # bool, per deadline
    first: np.ndarray                # bool, per deadline: the one a cycle woke for (the others it skipped)
    compute_overruns: int            # cycles whose work took longer than the period (wall time)
    skipped: int                     # deadlines skipped

    @property
    def overruns(self) -> int:
        return self.compute_overruns + self.skipped

    @property
    def wake_error_ns(self) -> np.ndarray:
        """The bench's wake error: each wake-up's lateness against its deadline, where the loop was asleep.
        A skipped deadline is an overrun (the controllers'); counting its lateness here too would let one
        long hang of the controller move the bench's p99 and make its own attempt invalid."""
        return self.lateness_ns[self.first & ~self.own]

    def overrun_note(self) -> str:
        if not self.overruns:
            return ""
        worst = float(np.max(self.lateness_ns)) / 1e6 if len(self.lateness_ns) else 0.0
        return (f"{self.compute_overruns} cycle(s) over the period, {self.skipped} deadline(s) skipped; "
                f"latest deadline {worst:.1f} ms late")


def loop_timing(tim: np.ndarray, period_ns: int) -> LoopTiming:
    """:class:`LoopTiming` of ``/control/timing`` records.  A record covers the deadlines ``scheduled_ns +
    j * period`` for ``j = 0 .. (wake - scheduled) // period`` (the scheduler runs one cycle for all of
    them, see ``scheduler.PeriodicScheduler``)."""
    if len(tim) == 0:
        return LoopTiming(np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), 0, 0)
    sched = tim["scheduled_ns"].astype(np.int64)
    wake = tim["wake_ns"].astype(np.int64)
    missed = np.maximum((wake - sched) // period_ns, 0)
    j = np.arange(int(missed.sum()) + len(tim)) - np.repeat(np.cumsum(missed + 1) - (missed + 1), missed + 1)
    deadline = np.repeat(sched, missed + 1) + j * period_ns
    lateness = np.repeat(wake, missed + 1) - deadline
    prev_end = np.concatenate(([np.iinfo(np.int64).min], (wake + tim["compute_ns"].astype(np.int64))[:-1]))
    own = np.repeat(prev_end, missed + 1) > deadline
    compute = int(np.count_nonzero(tim["compute_ns"] > period_ns))
    return LoopTiming(lateness.astype(np.float64), own, j == 0, compute, int(missed.sum()))


def _runs_at_least(flag: np.ndarray, t_ns: np.ndarray, min_duration_ns: float) -> int:
    """Number of runs of True lasting at least ``min_duration_ns`` (first to last sample of the run)."""
    if len(flag) == 0:
        return 0
    f = np.concatenate([[0], flag.astype(np.int8), [0]])
    starts = np.flatnonzero(np.diff(f) == 1)
    ends = np.flatnonzero(np.diff(f) == -1) - 1
    return int(np.count_nonzero(t_ns[ends] - t_ns[starts] >= min_duration_ns))


def _edges(flag: np.ndarray) -> int:
    """Number of False -> True transitions (a flag already set at the start counts as one)."""
    if len(flag) == 0:
        return 0
    f = flag.astype(np.int8)
    return int(f[0] + np.count_nonzero(np.diff(f) == 1))


def _window(t: np.ndarray, a: int, b: int) -> slice:
    return slice(int(np.searchsorted(t, a, "left")), int(np.searchsorted(t, b, "right")))


def _stats_ms(x_ns: np.ndarray) -> dict[str, float]:
    if len(x_ns) == 0:
        return {"n": 0}
    x = x_ns / 1e6
    return {"n": int(len(x)), "p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x))}


# --- analysis ----------------------------------------------------------------------------------------

@dataclass
class _Derived:
    """Whole-file derived series, computed once and sliced per trial."""

    udp_tx_t: np.ndarray
    udp_lat: np.ndarray
    can_tx_t: np.ndarray
    can_lat: np.ndarray
    f2c_lat: np.ndarray              # per CAN send, from the producing cycle's wake; -1 if unmatched


def _derive(rec: Recording, window_ns: int) -> _Derived:
    udp_tx, can_tx = rec.array("/wire/udp/tx"), rec.array("/wire/can/tx")
    iiwa_rx, crane_rx = rec.array("/emulator/iiwa/wire_rx"), rec.array("/emulator/crane/wire_rx")
    udp_lat = match_latency_ns(udp_tx["t_ns"], udp_tx["digest"], iiwa_rx["t_ns"], iiwa_rx["digest"], window_ns)
    can_lat = match_latency_ns(can_tx["t_ns"], can_tx["digest"], crane_rx["t_ns"], crane_rx["digest"], window_ns)
    f2c = np.full(len(can_tx), -1, np.int64)
    tim = rec.array("/control/timing")
    if len(tim) and len(can_tx):
        # A command belongs to the cycle whose work window [wake, wake + compute] holds its send time;
        # frames sent outside any cycle (connecting, the safe stop) have no force behind them.
        wake = tim["wake_ns"]
        idx = np.searchsorted(wake, can_tx["t_ns"], "right") - 1
        inside = idx >= 0
        inside[inside] &= can_tx["t_ns"][inside] <= wake[idx[inside]] + tim["compute_ns"][idx[inside]]
        ok = inside & (can_lat >= 0)
        rx_t = can_tx["t_ns"] + can_lat
        f2c[ok] = rx_t[ok] - wake[idx[ok]]
    return _Derived(rec.column("/wire/udp/tx", "t_ns"), udp_lat, rec.column("/wire/can/tx", "t_ns"), can_lat, f2c)


def _segments(rec: Recording) -> list[dict]:
    """Trial segments from the /trial records: name, spec, start/end ns, outcome, complete."""
    segs: list[dict] = []
    open_seg: dict | None = None
    for r in sorted(rec.trial_records(), key=lambda r: r.get("t_ns", 0)):
        if r.get("kind") == "start":
            if open_seg is not None:
                open_seg["complete"] = False
                segs.append(open_seg)
            open_seg = {"name": str(r.get("trial")), "start": int(r["t_ns"]), "end": None,
                        "outcome": {}, "complete": False}
        elif r.get("kind") == "end" and open_seg is not None and str(r.get("trial")) == open_seg["name"]:
            open_seg.update(end=int(r["t_ns"]), outcome=r.get("outcome") or {}, complete=True)
            segs.append(open_seg)
            open_seg = None
    if open_seg is not None:
        segs.append(open_seg)
    cyc_t = rec.array("/control/cycle")["t_ns"]
    last_t = int(cyc_t[-1]) if len(cyc_t) else 0
    for s in segs:
        if s["end"] is None:
            s["end"] = max(last_t, s["start"])
    return segs


_model_cache: dict[tuple, Any] = {}


def _model(suite: Suite, spec: TrialSpec):
    from rcbench.controllers.simulation import simulate_scheme

    key = (suite.scheme, spec.trapezoid, suite.period_s)
    if key not in _model_cache:
        _model_cache[key] = simulate_scheme(suite.scheme, spec.trapezoid, dt_s=suite.period_s)
    return _model_cache[key]


def _criterion(name: str, measured: float | None, limit: Limit, note: str = "",
               not_measured_ok: bool = False) -> CriterionResult:
    unit = CRITERIA[name][0]
    lim: float | tuple[float, float]
    if limit.min is not None and limit.max is not None:
        lim = (limit.min, limit.max)
    else:
        lim = limit.max if limit.max is not None else limit.min
    if measured is None:
        passed = None if not_measured_ok or note.startswith("n/a") else False
        note = note or "not measured: the recording has no data for it"
    else:
        passed = limit.check(measured)
    return CriterionResult(name, measured, lim, limit.comparator, unit, passed, limit.source, note, CRITERIA[name][2])


Measured = tuple["float | None", str]          # a metric's value (None: not measured) and its note


@dataclass
class _TrialWindow:
    """One attempt's slice of the recording -- what every metric function reads."""

    rec: Recording
    suite: Suite
    spec: TrialSpec
    d: _Derived
    a: int                       # the attempt's first and last monotonic ns
    b: int
    cyc: np.ndarray              # /control/cycle within [a, b]
    tim: np.ndarray              # /control/timing within [a, b]
    timing_recorded: bool        # /control/timing is in the file at all
    model: Any                   # the design model's response to the trial's trapezoid

    @property
    def tt(self) -> np.ndarray:
        return self.cyc["trial_time_s"]

    @property
    def gap_m(self) -> np.ndarray:
        return self.cyc["x_r_m"] - self.cyc["x_c_m"]

    def model_force_N(self) -> np.ndarray:
        return np.interp(self.tt, self.model.t_s, self.model.force_N)

    @cached_property
    def loop(self) -> "LoopTiming":
        """The loop's timing against its original grid (overruns and wake error share it)."""
        return loop_timing(self.tim, int(round(self.suite.period_s * 1e9)))


# --- the controllers' criteria: one metric function each ------------------------------------------------

def _velocity_error_rms(w: _TrialWindow) -> Measured:
    lo, hi = w.spec.trapezoid.motion_window()
    motion = (w.tt >= lo) & (w.tt <= hi)
    if not motion.any():
        return None, ""
    m_vxr = np.interp(w.tt, w.model.t_s, w.model.v_xr_mps)
    return float(np.sqrt(np.mean((w.cyc["v_xr_mps"][motion] - m_vxr[motion]) ** 2))), ""


def _peak_force(w: _TrialWindow) -> Measured:
    return (float(np.max(w.cyc["force_N"])) if len(w.cyc) else None), ""


def _force_error_rms(w: _TrialWindow) -> Measured:
    if not len(w.cyc):
        return None, ""
    return float(np.sqrt(np.mean((w.cyc["force_N"] - w.model_force_N()) ** 2))), ""


def _final_gap(w: _TrialWindow) -> Measured:
    if not len(w.cyc):
        return None, ""
    tt, gap = w.tt, w.gap_m
    rest = tt < w.spec.trapezoid.rest_s
    base = float(np.mean(gap[rest])) if rest.any() else float(gap[0])
    tail = tt >= tt[-1] - 0.2
    return abs(float(np.mean(gap[tail])) - base), "relative to the gap at rest"


def _residual_sway(w: _TrialWindow) -> Measured:
    """The plant's truth if recorded, else from the gap (payload in contact with the flange)."""
    win_ns = int(w.suite.analysis.sway_window_s * 1e9)
    truth_all = w.rec.array("/plant/truth")
    truth = truth_all[_window(w.rec.column("/plant/truth", "t_ns"), w.b - win_ns, w.b)] if len(truth_all) else truth_all
    if len(truth) >= 3:
        sway, ts, how = truth["sway_rad"], truth["t_ns"], "from /plant/truth sway angle"
    elif len(w.cyc) >= 3:
        sel = w.cyc["t_ns"] >= w.b - win_ns
        sway = np.arcsin(np.clip(w.gap_m[sel] / w.suite.environment.rope_m, -1, 1))
        ts, how = w.cyc["t_ns"][sel], "estimated from x_r - x_c (no plant truth)"
    else:
        return None, ""
    if len(sway) < 3:
        return None, ""
    x = (ts - ts[0]) / 1e9
    coef = np.polyfit(x, sway, 1)
    return float(np.degrees(np.max(np.abs(sway - np.polyval(coef, x))))), how


def _robot_command_step_max(w: _TrialWindow) -> Measured:
    """The largest distance between two consecutive pose commands sent (mm): the robot executes any
    destination, so this is what stands between the controllers and a jump."""
    cmd = w.rec.array("/iiwa/command")
    cmd = cmd[_window(w.rec.column("/iiwa/command", "t_ns"), w.a, w.b)]
    if len(cmd) < 2:
        return None, "fewer than 2 pose commands recorded"
    p = np.column_stack((cmd["x_m"], cmd["y_m"], cmd["z_m"]))
    steps_mm = np.linalg.norm(np.diff(p, axis=0), axis=1) * 1000.0
    return float(steps_mm.max()), f"over {len(cmd)} commands"


def _watchdog_trips(w: _TrialWindow) -> Measured:
    if not len(w.cyc):
        return None, ""
    return float(_edges((w.cyc["crane_faults"] & rs.CRANE_FAULT_BITS["watchdog"]) != 0)), ""


def _contact_losses(w: _TrialWindow) -> Measured:
    if not len(w.cyc):
        return None, ""
    an, trap, cyc = w.suite.analysis, w.spec.trapezoid, w.cyc
    need_contact = ((cyc["v_xd_mps"] > an.contact_speed_fraction * trap.v_peak_mps)
                    & (w.model_force_N() > an.contact_gate_factor * an.contact_threshold_N))
    lost = need_contact & (cyc["force_N"] < an.contact_threshold_N)
    return float(_runs_at_least(lost, cyc["t_ns"], an.contact_min_duration_s * 1e9)), ""


def _loop_overruns(w: _TrialWindow) -> Measured:
    return (float(w.loop.overruns) if len(w.tim) else None), w.loop.overrun_note()


# --- the bench's conditions -------------------------------------------------------------------------------

def _wake_error_p99(w: _TrialWindow) -> Measured:
    return _p99_ms(w.loop.wake_error_ns, w.suite.analysis.min_samples, stream_recorded=w.timing_recorded)


def _matched_latency_p99(tx_t: np.ndarray, lat_ns: np.ndarray, w: _TrialWindow, what: str) -> Measured:
    lat = lat_ns[_window(tx_t, w.a, w.b)]
    matched = lat[lat >= 0]
    note = f"{len(matched)} of {len(lat)} {what} matched" if len(lat) else ""
    return _p99_ms(matched, w.suite.analysis.min_samples, note, stream_recorded=len(tx_t) > 0)


def _udp_latency_p99(w: _TrialWindow) -> Measured:
    return _matched_latency_p99(w.d.udp_tx_t, w.d.udp_lat, w, "commands")


def _can_latency_p99(w: _TrialWindow) -> Measured:
    return _matched_latency_p99(w.d.can_tx_t, w.d.can_lat, w, "frames")


def _force_to_crane_p99(w: _TrialWindow) -> Measured:
    f2c = w.d.f2c_lat[_window(w.d.can_tx_t, w.a, w.b)]
    return _p99_ms(f2c[f2c >= 0], w.suite.analysis.min_samples, stream_recorded=len(w.d.can_tx_t) > 0)


def _state_jitter_p99(w: _TrialWindow) -> Measured:
    rx_all_t = w.rec.column("/wire/udp/rx", "t_ns")
    rx_t = rx_all_t[_window(rx_all_t, w.a, w.b)]
    n_min = w.suite.analysis.min_samples
    if len(rx_t) < 3:
        return _p99_ms(np.zeros(0), n_min, stream_recorded=len(rx_all_t) > 0)
    ia = np.diff(rx_t).astype(np.float64)
    return _p99_ms(np.abs(ia - np.median(ia)), n_min, f"median inter-arrival {np.median(ia) / 1e6:.2f} ms")


#: The metric of each criterion of :data:`CRITERIA` but the witness's (:func:`witness_criteria` measures
#: those together) and ``supervisor_stops`` (the attempt's stop, which :func:`classify` also reads).
METRICS = {
    "velocity_error_rms_mps": _velocity_error_rms,
    "peak_force_N": _peak_force,
    "force_error_rms_N": _force_error_rms,
    "final_gap_m": _final_gap,
    "residual_sway_deg": _residual_sway,
    "robot_command_step_max_mm": _robot_command_step_max,
    "watchdog_trips": _watchdog_trips,
    "contact_losses": _contact_losses,
    "loop_overruns": _loop_overruns,
    "wake_error_p99_ms": _wake_error_p99,
    "udp_latency_p99_ms": _udp_latency_p99,
    "can_latency_p99_ms": _can_latency_p99,
    "force_to_crane_p99_ms": _force_to_crane_p99,
    "state_jitter_p99_ms": _state_jitter_p99,
}
#: bench conditions that only real hardware may leave unmeasured (the emulators always record both ends)
_HARDWARE_ONLY_GAPS = frozenset({"udp_latency_p99_ms", "can_latency_p99_ms", "force_to_crane_p99_ms"})


def _stop_reason(w: _TrialWindow, seg: dict) -> str | None:
    """The attempt's supervisor stop: its end record's reason, else the first code in /control/cycle."""
    stop = seg["outcome"].get("stop_reason") if seg["outcome"] else None
    sup_codes = w.cyc["supervisor"][w.cyc["supervisor"] != 0]
    if stop is None and len(sup_codes):
        stop = f"supervisor code {int(sup_codes[0])} in /control/cycle"
    return stop


def _analyze_trial(rec: Recording, suite: Suite, spec: TrialSpec, seg: dict, d: _Derived,
                   attempt: int = 1) -> TrialResult:
    a, b = seg["start"], seg["end"]
    tim_all = rec.array("/control/timing")
    w = _TrialWindow(rec, suite, spec, d, a, b,
                     cyc=rec.array("/control/cycle")[_window(rec.column("/control/cycle", "t_ns"), a, b)],
                     tim=tim_all[_window(rec.column("/control/timing", "wake_ns"), a, b)],
                     timing_recorded=len(tim_all) > 0, model=_model(suite, spec))
    notes: list[str] = []
    if len(w.cyc) == 0:
        notes.append("no control cycles recorded in this trial")
    if not seg["complete"]:
        notes.append("the recording ends before this trial's end record")
    stop = _stop_reason(w, seg)
    measured: dict[str, Measured] = {"supervisor_stops": (1.0 if stop else 0.0, stop or "")}
    if any(name not in METRICS and name != "supervisor_stops" for name in spec.criteria):
        measured.update(witness_criteria(rec.json.get(WITNESS_TOPIC, []), a, b,
                                         int(suite.analysis.witness_window_s * 1e9)))
    criteria = []
    for name in (n for n in CRITERIA if n in spec.criteria):
        value, note = METRICS[name](w) if name in METRICS else measured[name]
        criteria.append(_criterion(name, value, spec.criteria[name], note,
                                   not_measured_ok=name in _HARDWARE_ONLY_GAPS and not rec.emulated))
    cyc, model = w.cyc, w.model
    signals = {k: cyc[k].astype(np.float64) for k in ("trial_time_s", "v_xd_mps", "v_xr_mps", "force_N",
                                                          "v_ac_mps", "v_c_mps", "x_r_m", "x_c_m")}
    model_sig = {"t_s": model.t_s, "v_xd_mps": model.v_xd_mps, "v_xr_mps": model.v_xr_mps,
                 "force_N": model.force_N, "v_ac_mps": model.v_ac_mps, "v_c_mps": model.v_c_mps}
    status, reasons = classify(criteria, seg["complete"], stop)
    return TrialResult(seg["name"], spec, criteria, stop, seg["complete"], a, b, signals, model_sig, notes,
                       attempt, status, reasons)


def analyze(recording: Recording, suite: Suite | None = None) -> SuiteResult:
    """Judge every trial of the recording against its attached suite (or ``suite``, if given)."""
    warnings = list(recording.warnings)
    if suite is None:
        try:
            suite = attached_suite(recording)
        except SuiteError as exc:
            raise RecordingError(f"{recording.path}: the attached suite is invalid: {exc}") from None
        if suite is None:
            raise RecordingError(f"{recording.path}: no {rs.SUITE_ATTACHMENT} attachment, so no limits to "
                                 f"judge against (pass a suite explicitly)")
    d = _derive(recording, int(suite.analysis.latency_match_window_s * 1e9))
    results: list[TrialResult] = []
    seen: dict[str, int] = {}
    for seg in _segments(recording):
        try:
            spec = suite.trial(seg["name"])
        except KeyError:
            warnings.append(f"trial {seg['name']!r} in the recording is not in suite {suite.name!r}; skipped")
            continue
        seen[seg["name"]] = seen.get(seg["name"], 0) + 1
        results.append(_analyze_trial(recording, suite, spec, seg, d, seen[seg["name"]]))
    # The trials the run was asked for (``rcbench trials --trial``), else the whole suite.
    requested = recording.metadata.get("suite", {}).get("trials")
    expected = [t for t in suite.trials if t.name in requested.split(",")] if requested else list(suite.trials)
    phase_stops = _stops_outside_trials(recording, expected[0] if expected else None, suite)
    for p in phase_stops:
        warnings.append(f"supervisor stop outside the trials: {p.reason}: {p.status.value}"
                        + (f" ({'; '.join(p.invalid_reasons)})" if p.invalid_reasons else ""))
    for spec in expected:
        if spec.name in seen:
            continue
        if phase_stops:
            # The supervisor stopped a phase before this trial (the move to its start, a settle): judged on
            # the stop criterion like a stop inside a trial -- INVALID if the witness saw interference.
            # the controllers' failure if any stop was theirs; INVALID only if the witness explains every one
            last = next((p for p in phase_stops if p.status is AttemptStatus.FAIL), phase_stops[-1])
            criterion = _criterion("supervisor_stops", 1.0, spec.criteria["supervisor_stops"], last.reason)
            results.append(TrialResult(spec.name, spec, [criterion, *last.witness], last.reason, False, attempt=0,
                                       status=last.status, invalid_reasons=last.invalid_reasons,
                                       notes=[f"not run: the supervisor stopped the run before it ({last.reason})"]))
        else:
            # Not run (the suite ended before it) is no valid attempt: exit 3, unless a FAIL elsewhere or
            # a truncated file already makes the run exit 1.
            results.append(TrialResult(spec.name, spec, [], None, False, attempt=0, status=AttemptStatus.INVALID,
                                       notes=["not in the recording (not run, or the file was cut before it)"],
                                       invalid_reasons=["not run: no attempt of this trial in the recording"]))
    tim = recording.array("/control/timing")
    loop = loop_timing(tim, int(round(suite.period_s * 1e9)))
    timing = {
        "wake_error_ms": _stats_ms(loop.wake_error_ns),
        "deadline_lateness_ms": _stats_ms(loop.lateness_ns),
        "compute_ms": _stats_ms(tim["compute_ns"].astype(np.float64)),
        "udp_latency_ms": _stats_ms(d.udp_lat[d.udp_lat >= 0].astype(np.float64)),
        "can_latency_ms": _stats_ms(d.can_lat[d.can_lat >= 0].astype(np.float64)),
        "force_to_crane_ms": _stats_ms(d.f2c_lat[d.f2c_lat >= 0].astype(np.float64)),
    }
    rx_t = recording.array("/wire/udp/rx")["t_ns"]
    if len(rx_t) >= 2:
        timing["state_inter_arrival_ms"] = _stats_ms(np.diff(rx_t).astype(np.float64))
    # every phase, moves and holds included
    timing["overruns"] = {"n": loop.overruns, "compute": loop.compute_overruns, "skipped_deadlines": loop.skipped}
    timing["late_wakeups"] = {"n": platform_stalls(tim)["cycles"]}
    return SuiteResult(suite.name, results, recording.truncated, warnings, timing, phase_stops)


#: a stop outside the trials is judged by the witness over the second before it
PHASE_STOP_WITNESS_S = 1.0


def _stops_outside_trials(rec: Recording, spec: TrialSpec | None, suite: Suite) -> list[PhaseStop]:
    """Every supervisor stop outside every trial segment, as the harness's event names it, judged by the
    witness's criteria (``spec``'s limits) over the second before it."""
    from rcbench.harness.live.supervisor import StopCode

    cyc = rec.array("/control/cycle")
    stopped = cyc[cyc["supervisor"] != 0]
    inside = np.zeros(len(stopped), dtype=bool)
    for seg in _segments(rec):
        inside |= (stopped["t_ns"] >= seg["start"]) & (stopped["t_ns"] <= seg["end"])
    events = []
    for event in rec.json.get("/events", []):
        stamp = event.get("timestamp") or {}
        if "supervisor stop" in str(event.get("message", "")):     # (monotonic stamps, like t_ns)
            events.append((int(stamp.get("sec", 0)) * 1_000_000_000 + int(stamp.get("nsec", 0)), event["message"]))
    out = []
    for t_ns, code in zip(stopped["t_ns"][~inside].tolist(), stopped["supervisor"][~inside].tolist()):
        reason = next((m for e_ns, m in events if e_ns >= t_ns - 1_000_000), None)
        if reason is None:
            reason = f"supervisor stop {StopCode(code).name if code in StopCode._value2member_map_ else code}"
        witness = []
        if spec is not None:
            window_ns = int(suite.analysis.witness_window_s * 1e9)
            figures = witness_criteria(rec.json.get(WITNESS_TOPIC, []), t_ns - int(PHASE_STOP_WITNESS_S * 1e9),
                                       t_ns, window_ns)
            witness = [_criterion(name, value, spec.criteria[name], note) for name, (value, note) in figures.items()
                       if name in spec.criteria]
        out.append(PhaseStop(int(t_ns), reason, witness))
    return out


def attempt_result(path: str | Path, trial: str, attempt: int, wait_s: float = 10.0) -> TrialResult:
    """The verdict of one attempt, from a recording that may still be written (``rcbench trials`` asks this
    between attempts, in a separate low-priority process): waits up to ``wait_s`` for the attempt's end
    record to reach the file, then judges that attempt exactly as :func:`analyze` does."""
    deadline = time.monotonic() + wait_s
    while True:
        rec = read_for_analysis(path, log_warnings=False)   # a file still being written is "truncated"
        segs = [s for s in _segments(rec) if s["name"] == trial]
        if len(segs) >= attempt and segs[attempt - 1]["complete"] or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    if len(segs) < attempt:
        raise RecordingError(f"{path}: no attempt {attempt} of trial {trial!r} in the recording")
    suite = attached_suite(rec)
    d = _derive(rec, int(suite.analysis.latency_match_window_s * 1e9))
    return _analyze_trial(rec, suite, suite.trial(trial), segs[attempt - 1], d, attempt)


def _attempt_json(path: str, trial: str, attempt: int) -> str:
    try:
        r = attempt_result(path, trial, attempt)
    except (RecordingError, OSError, KeyError, ValueError) as exc:
        return json.dumps({"error": str(exc)})
    return json.dumps({"trial": r.name, "attempt": r.attempt, "status": r.status.value,
                       "invalid_reasons": r.invalid_reasons, "failures": [c.verdict_text() for c in r.failures()]})


JUDGE_NICE = 5


def _serve() -> int:
    """``--serve``: judge attempts asked on stdin (``FILE<TAB>TRIAL<TAB>N`` per line), one JSON line each on
    stdout.  ``rcbench trials`` starts it before the suite (nothing is started mid-run).  It runs at nice
    :data:`JUDGE_NICE`: below the recorder and the witness, which observe the hold it judges in, and far
    below the control loop and the emulators (SCHED_FIFO) -- but never SCHED_IDLE: beside two busy loops a
    SCHED_IDLE judge never ran (measured 2026-12-22: no answer in the 60 s, then 3.95 s for it to exit,
    during which the PLC's watchdog tripped)."""
    os.nice(JUDGE_NICE)
    for line in sys.stdin:
        path, trial, attempt = line.rstrip("\n").split("\t")
        print(_attempt_json(path, trial, int(attempt)), flush=True)
    return 0


def _main(argv: list[str]) -> int:
    """``python -m rcbench.harness.verdict.analysis --attempt FILE TRIAL N`` (one attempt's status as JSON) or
    ``--serve`` (see :func:`_serve`)."""
    if argv == ["--serve"]:
        return _serve()
    if len(argv) != 4 or argv[0] != "--attempt":
        print("usage: python -m rcbench.harness.verdict.analysis --attempt FILE.mcap TRIAL N | --serve", file=sys.stderr)
        return EXIT_USAGE
    print(_attempt_json(argv[1], argv[2], int(argv[3])))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
