"""The full shipped suite, run for real: wall time and overhead, loop timing, recorder cost in place and
force -> crane-command latency over the whole suite (design.md §9).

Each run is ``python -m rcbench trials --suite S --out DIR --bench bench-suite-N --base-port ...`` on this
bench's ports, started as a subprocess and timed from launch to exit (what a user waits for: Python
start-up, emulators, trials, report).  Its figures come from its own recording
(``rcbench.harness.verdict.analysis``):

* trials' own real time = the sum of the trapezoid durations of every trial attempt recorded (a trial
  re-run after a platform stall counts twice); overhead = wall time - that (target <= 10 s), split into
  start-up (launch -> recorder open), approach (-> first trial start), between trials, and the end
  (last trial end -> exit: safe stop, emulators stopped, analysis, report and figures);
* wake error p50/p99/max over every control cycle of the suite (trials, moves and holds; target p99
  <= 50 µs), compute overruns (target 0), platform stalls (late wake-ups / preemption, not counted as
  overruns: see harness/live/runtime.py);
* force -> crane latency (``bench/_force_to_crane.py``): from the world's contact-force sample (its own
  stamp) that a state datagram carried to the PLC's kernel receipt of the first CAN command computed
  from it, per state datagram in contact during the trials (target p99 <= 2 ms), with the hops between;
  beside it the same from every world sample in contact (adds the wait for the next state), and the
  cycle wake -> PLC receipt that ``rcbench analyze`` judges, named as such;
* recorder cost on the control thread, in place: the child process wraps the Recorder's control-thread
  methods (cycle, timing, wire, log) with ``perf_counter_ns`` and sums them per cycle (the timing record
  closes a cycle).  The wrapper adds one timer read (~0.1 µs) per call; nothing else differs from
  ``python -m rcbench trials``.

Runs (``--runs``): ``stock-4ms`` (the shipped suite, stock iiwa profile), ``fast-4ms``
(``--emulator-profile fast``) and ``stock-1ms`` (a copy of the suite with period_s = 0.001 and the
state timeout rescaled to the same 100 ms: 25 periods of 1 ms would be shorter than one 36 ms state
period).

    .venv/bin/python bench/bench_suite.py [--runs stock-4ms,fast-4ms,stock-1ms] [--keep DIR] [--json]

Ports (bench ranges): Zenoh base 17850-17880, UDP 36100-36399, CAN multicast 43610-43613.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, MachineLoad, emit, log  # noqa: E402
from _force_to_crane import force_to_crane, iiwa_truth  # noqa: E402

SCRIPT = "bench/bench_suite.py"
ZENOH_BASE, UDP_BASE, CAN_BASE = 17850, 36100, 43610


@dataclass(frozen=True)
class RunConfig:
    name: str
    profile: str
    period_s: float | None        # None: the suite's own


RUNS = {
    "stock-4ms": RunConfig("stock-4ms", "stock", None),
    "fast-4ms": RunConfig("fast-4ms", "fast", None),
    "stock-1ms": RunConfig("stock-1ms", "stock", 0.001),
    "fast-1ms": RunConfig("fast-1ms", "fast", 0.001),
}


# --- the instrumented child: `python -m rcbench <argv>` with the recorder's calls timed ------------------

def child_main(cost_path: str, argv: list[str]) -> int:
    import atexit
    import threading
    from array import array
    from time import perf_counter_ns

    from rcbench.harness.commands import cli
    from rcbench.harness.recording.recorder import Recorder

    control_thread = threading.get_ident()
    pending = [0]
    per_cycle = array("q")

    def timed(fn, closes_cycle: bool = False):
        def wrapper(self, *args, **kwargs):          # (cycle and timing take keywords only)
            if threading.get_ident() != control_thread:
                return fn(self, *args, **kwargs)
            t0 = perf_counter_ns()
            fn(self, *args, **kwargs)
            pending[0] += perf_counter_ns() - t0
            if closes_cycle:
                per_cycle.append(pending[0])
                pending[0] = 0
        return wrapper

    for name in ("cycle", "wire", "log", "udp_tx", "udp_rx", "can_tx", "can_rx"):
        setattr(Recorder, name, timed(getattr(Recorder, name)))
    Recorder.timing = timed(Recorder.timing, closes_cycle=True)
    atexit.register(lambda: np.save(cost_path, np.frombuffer(per_cycle, np.int64)))
    return cli.main(argv)


# --- one run --------------------------------------------------------------------------------------------

def suite_text_for(config: RunConfig, source_text: str) -> str:
    """The suite's TOML, with period_s replaced (and the state timeout kept the same in seconds)."""
    from rcbench.harness.verdict.suite import parse_suite

    if config.period_s is None:
        return source_text
    suite = parse_suite(source_text)
    timeout_s = suite.supervisor.state_timeout_periods * suite.period_s
    text, n = re.subn(r"^period_s\s*=\s*[0-9.eE+-]+", f"period_s = {config.period_s!r}", source_text, flags=re.MULTILINE)
    if n != 1:
        raise ValueError("suite TOML: no top-level period_s line to replace")
    periods = round(timeout_s / config.period_s)
    text, n = re.subn(r"^state_timeout_periods\s*=\s*\d+", f"state_timeout_periods = {periods}", text, flags=re.MULTILINE)
    if n != 1:
        raise ValueError("suite TOML: no state_timeout_periods line to replace")
    parse_suite(text)           # still valid
    return text


def run_one(config: RunConfig, index: int, suite_source: str, trials: list[str], work: Path) -> dict:
    from rcbench.harness.recording.reader import load_recording
    from rcbench.harness.verdict.analysis import analyze, attached_suite, platform_stalls

    out = work / config.name
    out.mkdir(parents=True, exist_ok=True)
    suite_path = out / "suite.toml"
    suite_path.write_text(suite_text_for(config, suite_source))
    cost_path = out / "recorder_cost_ns.npy"
    zenoh_base, udp_base, can_port = ZENOH_BASE + 10 * index, UDP_BASE + 100 * index, CAN_BASE + index
    argv = ["trials", "--suite", str(suite_path), "--out", str(out), "--bench", f"bench-suite-{index}",
            "--base-port", str(zenoh_base), "--command-port", str(udp_base + 2), "--state-port", str(udp_base + 8),
            "--can-channel", f"udp_multicast:239.74.163.2:{can_port}", "--emulator-profile", config.profile]
    for name in trials:
        argv += ["--trial", name]
    cmd = [sys.executable, __file__, "--child", str(cost_path), "--", *argv]
    log(f"[suite] {config.name}: python -m rcbench {' '.join(argv)}")
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())     # how quiet the machine was
    console = out / "console.log"
    with console.open("wb") as f, MachineLoad() as load:
        t_launch = time.monotonic_ns()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, timeout=900, check=False)
        t_exit = time.monotonic_ns()
    wall_s = (t_exit - t_launch) / 1e9
    log(f"[suite] {config.name}: exit {proc.returncode} after {wall_s:.1f} s")
    if not (out / "trials.mcap").exists():
        tail = console.read_text(errors="replace")[-3000:]
        raise RuntimeError(f"{config.name}: no recording; console tail:\n{tail}")
    rec = load_recording(out / "trials.mcap", None)      # every topic: the force samples, the iiwa's ticks
    result = analyze(rec)
    attempts = [t for t in result.trials if t.t_start_ns > 0 and t.spec is not None]
    measured = [(t.t_end_ns - t.t_start_ns) / 1e9 for t in attempts]
    # a trial's own real time is its trapezoid's duration; one the supervisor cut short ran for less
    trial_time_s = sum(t.spec.trapezoid.duration_s if t.complete and not t.stop_reason else m
                       for t, m in zip(attempts, measured))
    measured_s = sum(measured)
    rec_start = int(rec.metadata.get("recording", {}).get("start_monotonic_ns", t_launch))
    first = min((t.t_start_ns for t in attempts), default=rec_start)
    last = max((t.t_end_ns for t in attempts), default=rec_start)
    overhead = {"startup_s": (rec_start - t_launch) / 1e9, "approach_s": (first - rec_start) / 1e9,
                "between_trials_s": (last - first) / 1e9 - measured_s, "end_s": (t_exit - last) / 1e9}
    tim = rec.array("/control/timing")
    stalls = platform_stalls(tim)
    tm = result.timing

    def us(d: dict) -> dict:
        return {k: (v * 1e3 if k != "n" else v) for k, v in d.items()}

    # Force -> crane, from the world's contact-force sample to the PLC's receipt (bench/_force_to_crane.py)
    f2c = force_to_crane(rec, iiwa_truth(out / "trials.mcap"), int(result_window_s(rec) * 1e9))
    cost = np.load(cost_path) if cost_path.exists() else np.zeros(0)
    recorder = ({"n": len(cost), "median_us": float(np.median(cost) / 1e3),
                 "p99_us": float(np.percentile(cost, 99) / 1e3), "max_us": float(cost.max() / 1e3)}
                if len(cost) else {"n": 0})
    deciding = list({t.name.split("#")[0]: t for t in result.trials}.values())   # the last attempt decides
    failures = [f"{t.name}: {c.name} {c.measured if c.measured is None else round(c.measured, 4)} {c.unit}"
                for t in deciding for c in t.failures()]
    failures += [f"{t.name}: {t.stop_reason}" for t in deciding if t.stop_reason]
    not_run = [t.name for t in result.trials if t.t_start_ns == 0]
    failures += [f"{name}: not run (the suite stopped before it)" for name in not_run]
    d = {
        "run": config.name, "profile": config.profile, "period_s": attached_suite(rec).period_s, "exit_code": proc.returncode,
        "passed": result.passed, "failures": failures, "wall_s": wall_s, "trials_s": trial_time_s,
        "trials_measured_s": measured_s, "attempts": len(attempts),
        "reruns": len(attempts) - len({t.name.split("#")[0] for t in attempts}), "overhead_s": wall_s - trial_time_s,
        "complete": not not_run and all(t.complete and not t.stop_reason for t in deciding),
        "overhead_parts": overhead, "wake_error_us": us(tm["wake_error_ms"]), "compute_us": us(tm["compute_ms"]),
        "overruns": tm["overruns"]["n"], "platform_stalls": stalls, "force_to_crane_ms": f2c,
        "force_to_crane_ms_analysis": tm["force_to_crane_ms"], "udp_latency_ms": tm["udp_latency_ms"],
        "can_latency_ms": tm["can_latency_ms"], "state_inter_arrival_ms": tm.get("state_inter_arrival_ms", {}),
        "recorder_cost": recorder, "recording": str(out / "trials.mcap"), "command": "python -m rcbench " + " ".join(argv),
        "load_average_before": load_before, "machine_load": load.result, "machine_load_text": load.text(),
    }
    if proc.returncode != 0:
        d["console_tail"] = console.read_text(errors="replace")[-1500:]
    log(f"[suite] {config.name}: {'PASS' if result.passed else 'FAIL'}; trials {trial_time_s:.1f} s, overhead "
        f"{d['overhead_s']:.1f} s {overhead}; wake p99 {d['wake_error_us'].get('p99', float('nan')):.1f} µs; "
        f"overruns {d['overruns']}; stalls {stalls}; recorder {recorder}; f2c {f2c}")
    if failures:
        log(f"[suite] {config.name}: failing: {failures}")
    return d


def result_window_s(rec) -> float:
    from rcbench.harness.verdict.analysis import attached_suite

    suite = attached_suite(rec)
    return suite.analysis.latency_match_window_s if suite is not None else 0.1


# --- figures --------------------------------------------------------------------------------------------

def figures(result: BenchResult, runs: list[dict]) -> None:
    for r in runs:
        n = r["run"]
        cmd = f".venv/bin/python {SCRIPT} --runs {n}"
        parts = r["overhead_parts"]
        wake, f2c, rc = r["wake_error_us"], r["force_to_crane_ms"], r["recorder_cost"]
        stalls = r["platform_stalls"]
        result.add(
            Figure(f"suite.{n}.wall_s", f"suite {n}: wall time (launch → exit)", r["wall_s"], "s", command=cmd,
                   note=f"{'PASS' if r['passed'] else 'FAIL: ' + '; '.join(r['failures'])[:200]}; "
                        f"{r['machine_load_text']} (the bench's own processes included)"),
            Figure(f"suite.{n}.trials_s", f"suite {n}: trials' own real time", r["trials_s"], "s", command=cmd,
                   note=f"{r['attempts']} attempts, {r['reruns']} re-run(s) after a platform stall"),
            # an aborted suite's overhead says nothing about the target: no verdict then
            Figure(f"suite.{n}.overhead_s", f"suite {n}: overhead beyond the trials", r["overhead_s"], "s",
                   10.0 if r["complete"] else None, target_source="design.md §9", command=cmd,
                   note=("" if r["complete"] else "suite did not run to the end, not comparable: ") +
                        "start-up {startup_s:.1f} + approach {approach_s:.1f} + between {between_trials_s:.1f} + "
                        "end {end_s:.1f} s".format(**parts)),
            Figure(f"suite.{n}.wake_p99_us", f"suite {n}: loop wake error p99 ({r['period_s'] * 1e3:g} ms)",
                   wake.get("p99"), "µs", 50.0, target_source="design.md §9", command=cmd,
                   note=f"p50 {wake.get('p50', 0):.1f}, max {wake.get('max', 0):.0f} µs over {wake.get('n', 0)} cycles"),
            Figure(f"suite.{n}.overruns", f"suite {n}: compute overruns", float(r["overruns"]), "", 0.0,
                   target_source="design.md §9", command=cmd),
            Figure(f"suite.{n}.platform_stalls", f"suite {n}: platform stalls (not overruns)",
                   float(stalls["cycles"]), "cycles", command=cmd, note=f"longest {stalls['max_ms']:.2f} ms"),
            Figure(f"suite.{n}.recorder_median_us", f"suite {n}: recorder cost per cycle, median (in place)",
                   rc.get("median_us"), "µs", 10.0, target_source="design.md §9", command=cmd,
                   note=f"p99 {rc.get('p99_us', 0):.1f}, max {rc.get('max_us', 0):.0f} µs over {rc.get('n', 0)} cycles"),
        )
        f2c_figures(result, n, r["force_to_crane_ms"], cmd)


def f2c_figures(result: BenchResult, n: str, f2c: dict, cmd: str) -> None:
    """Force -> crane: from the world's sample (the design.md §9 figure), every sample, and the cycle wake."""
    rows = (("from_sample", "force → crane command, world's contact-force sample → PLC receipt", 2.0),
            ("any_sample", "force → crane command, any world sample in contact (incl. the wait for the next "
                           "state) → PLC receipt", None),
            ("cycle_wake_to_plc", "crane command, cycle wake → PLC receipt (what `rcbench analyze` judges)", None))
    for key, name, target in rows:
        d = f2c.get(key, {})
        for stat in ("p50", "p99", "max"):
            note = ""
            if stat == "p99":
                note = d.get("why", "") or _f2c_note(key, d)
            result.add(Figure(f"suite.{n}.f2c.{key}.{stat}_ms", f"suite {n}: {name}, {stat}", d.get(stat), "ms",
                              target if stat == "p99" else None, target_source="design.md §9" if target and stat == "p99"
                              else "", command=cmd, note=note))


def _f2c_note(key: str, d: dict) -> str:
    if key == "from_sample":
        hops = d.get("hops_p50_ms", {})
        hop_text = " + ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in hops.items() if v is not None)
        return (f"{d.get('n', 0)} state datagrams in contact during trials (of {d.get('states_in_trials', 0)}; "
                f"{d.get('not_in_contact', 0)} out of contact, {d.get('sample_unknown', 0)} with the sample "
                f"unknown); p50 per hop, ms: {hop_text}")
    if key == "any_sample":
        return f"{d.get('n', 0)} world samples (1 kHz) in contact during trials"
    return (f"{d.get('n', 0)} CAN commands sent by a cycle; {d.get('outside_cycles', 0)} sent outside cycles "
            f"excluded; {d.get('lost', 0)} never received")


def main() -> int:
    if len(sys.argv) >= 3 and sys.argv[1] == "--child":
        rest = sys.argv[3:]
        if rest and rest[0] == "--":
            rest = rest[1:]
        return child_main(sys.argv[2], rest)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="stock-4ms,fast-4ms,stock-1ms",
                    help=f"comma-separated, of {', '.join(RUNS)} (default %(default)s)")
    ap.add_argument("--suite", type=Path, default=None, help="suite TOML (default: the shipped one)")
    ap.add_argument("--trial", action="append", default=[], help="run only this trial (repeatable)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the runs (recordings, reports) in this folder")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = ap.parse_args()
    from rcbench.harness.verdict.suite import load_suite

    names = [n.strip() for n in args.runs.split(",") if n.strip()]
    unknown = [n for n in names if n not in RUNS]
    if unknown:
        ap.error(f"unknown run(s) {unknown}; known: {', '.join(RUNS)}")
    source = load_suite(args.suite).source_text
    command = f".venv/bin/python {SCRIPT} --runs {','.join(names)}"
    result = BenchResult("suite", command)
    work = Path(tempfile.mkdtemp(prefix="rcbench-bench-suite-")) if args.keep is None else args.keep
    runs = []
    try:
        for name in names:
            runs.append(run_one(RUNS[name], list(RUNS).index(name), source, args.trial, work))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    figures(result, runs)
    result.details = {"runs": runs}
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
