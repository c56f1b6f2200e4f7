"""The acceptance trial suite: parameters, trials and per-trial criteria, loaded from TOML (design.md §6, §8).

The shipped suite is ``harness/suites/paper_experiment.toml`` (the paper's section IV-B experiment).
Every limit is a table ``{ max = ..., source = "..." }`` (or ``min``, or both) so that every verdict can
name its limit and where the limit comes from.  A top-level ``[criteria]`` table holds defaults that
each ``[[trial]]`` may override in its own ``[trial.criteria]``.

Errors are :class:`SuiteError` (a ``ValueError``) naming the key path and the problem, e.g.
``trial[1].criteria.peak_force_N.max: expected a number > 0, got 'abc'``; unknown keys are rejected.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

from rcbench.controllers.admittance import AdmittanceParams
from rcbench.controllers.simulation import SchemeParams
from rcbench.controllers.trajectory import Trapezoid
from rcbench.tomlfile import ConfigError, integer, loads_toml, no_unknown, number, read_text, string, table

SHIPPED_SUITE = "paper_experiment.toml"


#: A suite or bench file that cannot be used; the message names the key and the problem.
SuiteError = ConfigError


class CriterionKind(str, Enum):
    """Whose behaviour a criterion judges: the controllers', or the bench's own conditions (which decide
    whether an attempt is valid at all, never its pass or fail)."""

    CONTROLLER = "controllers"
    BENCH = "bench conditions"


_C, _B = CriterionKind.CONTROLLER, CriterionKind.BENCH
#: Every criterion the analysis computes: name -> (unit, one-line meaning, kind).
CRITERIA: dict[str, tuple[str, str, CriterionKind]] = {
    "velocity_error_rms_mps": ("m/s", "RMS of measured v_xr - model v_xr over the motion window", _C),
    "peak_force_N": ("N", "peak measured contact force F", _C),
    "force_error_rms_N": ("N", "RMS of measured F - model F over the whole trial", _C),
    "final_gap_m": ("m", "|x_r - x_c| at the end, relative to its value at rest before the motion", _C),
    "residual_sway_deg": ("deg", "sway oscillation about its trend over the last sway_window_s", _C),
    "watchdog_trips": ("count", "rising edges of the crane's watchdog fault", _C),
    "robot_command_step_max_mm": ("mm", "largest distance between two consecutive pose commands sent (the robot "
                                  "executes any destination)", _C),
    "contact_losses": ("count", "F < contact_threshold_N for >= contact_min_duration_s while v_xd > "
                                "contact_speed_fraction of peak and model F > contact_gate_factor x threshold", _C),
    "loop_overruns": ("count", "control cycles whose work (wake -> commands sent, wall time) exceeded the period, "
                               "plus every deadline of the original grid that was skipped", _C),
    "supervisor_stops": ("count", "safety-supervisor stops of the trial", _C),
    "wake_error_p99_ms": ("ms", "p99 of wake time - deadline on the original grid, over the wake-ups the loop "
                                "was asleep for (a skipped deadline is a loop overrun)", _B),
    "udp_latency_p99_ms": ("ms", "p99 one-way UDP latency harness send -> iiwa receive", _B),
    "can_latency_p99_ms": ("ms", "p99 one-way CAN latency harness send -> crane receive", _B),
    "state_jitter_p99_ms": ("ms", "p99 of |state inter-arrival - median inter-arrival|", _B),
    "force_to_crane_p99_ms": ("ms", "p99 cycle wake (force read) -> crane receives the CAN command", _B),
    "witness_steal_ms": ("ms", "most steal time the host took from one CPU within any witness window (counted "
                               "in the kernel's 10 ms ticks)", _B),
    "witness_runqueue_ms": ("ms", "most run-queue wait of one bench process (all its threads) within any "
                                  "witness window", _B),
    "witness_canary_ms": ("ms", "most time every CPU's top-priority canary was late at once, within any "
                                "witness window, or the control thread's pinned CPU did not take its canary's "
                                "timer interrupt (a late wake-up less the canary's run-queue wait)", _B),
}


@dataclass(frozen=True)
class Limit:
    """An acceptance bound on one measured value: ``min <= measured <= max`` (either may be absent)."""

    max: float | None = None
    min: float | None = None
    source: str = ""

    def check(self, measured: float) -> bool:
        if measured is None or not math.isfinite(measured):
            return False
        return (self.max is None or measured <= self.max) and (self.min is None or measured >= self.min)

    @property
    def comparator(self) -> str:
        if self.min is not None and self.max is not None:
            return "in"
        return "<=" if self.max is not None else ">="


@dataclass(frozen=True)
class SupervisorLimits:
    """What the harness's safety supervisor enforces before anything is sent (design.md §5)."""

    max_force_N: float
    max_robot_speed_mps: float
    max_crane_speed_mps: float
    x_min_m: float
    x_max_m: float
    state_timeout_periods: int
    crane_status_timeout_s: float
    settle_s: float                  # hold time after each trial before the next one


@dataclass(frozen=True)
class Environment:
    mass_kg: float
    rope_m: float
    K_e: float                       # N/m, design stiffness (the slope of F_h(L))


@dataclass(frozen=True)
class AnalysisSettings:
    contact_threshold_N: float = 1.0
    contact_speed_fraction: float = 0.1
    contact_gate_factor: float = 5.0      # judge contact only where the model's F > factor x threshold
    contact_min_duration_s: float = 0.1   # a loss is F below the threshold for at least this long
    sway_window_s: float = 2.0
    latency_match_window_s: float = 0.1   # a receive stamp further than this from its send is no match
    min_samples: int = 100                # a p99 over fewer samples is "n/a: too few samples", never judged
    witness_window_s: float = 0.1         # the bench witness's criteria: the worst window of this length


@dataclass(frozen=True)
class TrialSpec:
    name: str
    description: str
    trapezoid: Trapezoid
    criteria: dict[str, Limit]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "trapezoid": asdict(self.trapezoid),
                "criteria": {k: asdict(v) for k, v in self.criteria.items()}}


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    period_s: float
    robot: AdmittanceParams
    crane: AdmittanceParams
    environment: Environment
    tau_r_s: float
    tau_c_s: float
    crane_command_period_s: float
    robot_command_period_s: float    # how often the absolute pose goes to the robot (>= period_s)
    start_x_m: float
    supervisor: SupervisorLimits
    analysis: AnalysisSettings
    trials: tuple[TrialSpec, ...]
    source_text: str = field(default="", repr=False, compare=False)   # the TOML it came from

    @property
    def scheme(self) -> SchemeParams:
        """The design model of the suite (what measurements are compared against)."""
        return SchemeParams(self.robot, self.crane, self.environment.K_e, self.tau_r_s, self.tau_c_s)

    def trial(self, name: str) -> TrialSpec:
        for t in self.trials:
            if t.name == name:
                return t
        raise KeyError(f"suite {self.name!r} has no trial {name!r}; trials: {[t.name for t in self.trials]}")


# --- validation helpers ------------------------------------------------------------------------------

def _admittance(data: Any, path: str) -> AdmittanceParams:
    t = table(data, path)
    no_unknown(t, {"M", "B", "K"}, path)
    return AdmittanceParams(number(t, "M", path, positive=True), number(t, "B", path, nonnegative=True),
                            number(t, "K", path, positive=True))


def _limit(data: Any, path: str) -> Limit:
    t = table(data, path)
    no_unknown(t, {"max", "min", "source"}, path)
    lo = number(t, "min", path, default=None, nonnegative=True)
    hi = number(t, "max", path, default=None, nonnegative=True)
    if lo is None and hi is None:
        raise SuiteError(f"{path}: needs max or min")
    if lo is not None and hi is not None and lo > hi:
        raise SuiteError(f"{path}: min ({lo:g}) > max ({hi:g})")
    return Limit(max=hi, min=lo, source=string(t, "source", path))


def _criteria(data: Any, path: str) -> dict[str, Limit]:
    t = table(data, path)
    no_unknown(t, CRITERIA, path)
    return {name: _limit(value, f"{path}.{name}") for name, value in t.items()}


def _trial(data: Any, path: str, defaults: dict[str, Limit]) -> TrialSpec:
    t = table(data, path)
    keys = {"name", "description", "v_peak_mps", "rest_s", "ramp_up_s", "cruise_s", "ramp_down_s",
            "duration_s", "criteria"}
    no_unknown(t, keys, path)
    v_peak = number(t, "v_peak_mps", path, positive=True)
    parts = {k: number(t, k, path, nonnegative=True) for k in ("rest_s", "ramp_up_s", "cruise_s", "ramp_down_s")}
    duration = number(t, "duration_s", path, positive=True)
    try:
        trapezoid = Trapezoid(v_peak, duration_s=duration, **parts)
    except ValueError as exc:
        raise SuiteError(f"{path}: {exc}") from None
    criteria = dict(defaults)
    criteria.update(_criteria(t.get("criteria", {}), f"{path}.criteria"))
    return TrialSpec(string(t, "name", path), string(t, "description", path, default=""), trapezoid, criteria)


def parse_suite(text: str, origin: str = "<suite>") -> Suite:
    """Parse and validate a suite TOML document."""
    data = loads_toml(text, origin)
    top = {"name", "description", "period_s", "crane_command_period_s", "robot_command_period_s", "start_x_m",
           "robot", "crane", "environment", "design", "supervisor", "analysis", "criteria", "trial"}
    no_unknown(data, top, "")
    design = table(data.get("design", {}), "design")
    no_unknown(design, {"tau_r_s", "tau_c_s"}, "design")
    supervisor = _supervisor(_required_table(data, "supervisor"))
    start_x = number(data, "start_x_m", "")
    if not (supervisor.x_min_m <= start_x <= supervisor.x_max_m):
        raise SuiteError(f"start_x_m: {start_x:g} outside the supervisor's travel window "
                         f"[{supervisor.x_min_m:g}, {supervisor.x_max_m:g}]")
    try:
        return Suite(
            name=string(data, "name", ""), description=string(data, "description", "", default=""),
            period_s=number(data, "period_s", "", default=0.004, positive=True),
            robot=_admittance(_required_table(data, "robot"), "robot"),
            crane=_admittance(_required_table(data, "crane"), "crane"),
            environment=_environment(_required_table(data, "environment")),
            tau_r_s=number(design, "tau_r_s", "design", default=0.02, positive=True),
            tau_c_s=number(design, "tau_c_s", "design", default=0.1, positive=True),
            crane_command_period_s=number(data, "crane_command_period_s", "", default=0.010, positive=True),
            robot_command_period_s=number(data, "robot_command_period_s", "", default=0.004, positive=True),
            start_x_m=start_x, supervisor=supervisor,
            analysis=_analysis_settings(table(data.get("analysis", {}), "analysis")),
            trials=_trials(data.get("trial"), _criteria(data.get("criteria", {}), "criteria")), source_text=text,
        )
    except SuiteError:
        raise
    except ValueError as exc:          # e.g. AdmittanceParams' own checks
        raise SuiteError(str(exc)) from None


def _required_table(data: dict, key: str) -> dict:
    if key not in data:
        raise SuiteError(f"{key}: missing")
    return table(data[key], key)


def _environment(t: dict) -> Environment:
    no_unknown(t, {"mass_kg", "rope_m", "K_e"}, "environment")
    return Environment(number(t, "mass_kg", "environment", positive=True),
                       number(t, "rope_m", "environment", positive=True),
                       number(t, "K_e", "environment", positive=True))


def _supervisor(t: dict) -> SupervisorLimits:
    path = "supervisor"
    no_unknown(t, {"max_force_N", "max_robot_speed_mps", "max_crane_speed_mps", "x_min_m", "x_max_m",
                   "state_timeout_periods", "crane_status_timeout_s", "settle_s"}, path)
    limits = SupervisorLimits(
        max_force_N=number(t, "max_force_N", path, positive=True),
        max_robot_speed_mps=number(t, "max_robot_speed_mps", path, positive=True),
        max_crane_speed_mps=number(t, "max_crane_speed_mps", path, positive=True),
        x_min_m=number(t, "x_min_m", path),
        x_max_m=number(t, "x_max_m", path),
        state_timeout_periods=integer(t, "state_timeout_periods", path),
        crane_status_timeout_s=number(t, "crane_status_timeout_s", path, positive=True),
        settle_s=number(t, "settle_s", path, nonnegative=True),
    )
    if limits.x_min_m >= limits.x_max_m:
        raise SuiteError(f"supervisor.x_min_m: must be < x_max_m ({limits.x_min_m:g} >= {limits.x_max_m:g})")
    return limits


def _analysis_settings(t: dict) -> AnalysisSettings:
    """The analysis's tunables; each has a default (AnalysisSettings)."""
    path, d = "analysis", AnalysisSettings()
    no_unknown(t, {"contact_threshold_N", "contact_speed_fraction", "contact_gate_factor", "contact_min_duration_s",
                   "sway_window_s", "latency_match_window_s", "min_samples", "witness_window_s"}, path)
    positive = {name: number(t, name, path, default=getattr(d, name), positive=True)
                for name in ("contact_threshold_N", "contact_speed_fraction", "contact_gate_factor",
                             "contact_min_duration_s", "sway_window_s", "latency_match_window_s", "witness_window_s")}
    return AnalysisSettings(**positive, min_samples=integer(t, "min_samples", path, default=d.min_samples))


def _trials(raw: Any, defaults: dict[str, Limit]) -> tuple[TrialSpec, ...]:
    if not isinstance(raw, list) or not raw:
        raise SuiteError("trial: expected at least one [[trial]] table")
    trials = tuple(_trial(t, f"trial[{i}]", defaults) for i, t in enumerate(raw))
    names = [t.name for t in trials]
    if len(set(names)) != len(names):
        raise SuiteError(f"trial: names must be unique, got {names}")
    return trials


def load_suite(path: str | Path | None = None) -> Suite:
    """Load a suite TOML; ``None`` = the shipped paper-experiment suite."""
    if path is None:
        text = resources.files("rcbench.harness").joinpath("suites", SHIPPED_SUITE).read_text(encoding="utf-8")
        return parse_suite(text, SHIPPED_SUITE)
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"suite file {'is not a file' if p.exists() else 'not found'}: {p}")
    return parse_suite(read_text(p), str(p))


# --- real-hardware bench file ------------------------------------------------------------------------

def load_bench(path: str | Path):
    """The bench file (``harness/benches/example_real.toml``): :func:`rcbench.harness.live.hardware.load_bench`."""
    from rcbench.harness.live.hardware import load_bench as load_hardware_bench

    return load_hardware_bench(path)
