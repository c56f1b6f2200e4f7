"""Control-loop wake error, like for like: rcbench's PeriodicScheduler against a naive ``time.sleep`` loop,
both measured in this run, under the same conditions and with the same metric (design.md §9).

The metric, for every loop: wake error = the time the loop woke − the time it asked to wake at.

* ``scheduler``: ``PeriodicScheduler`` (absolute deadlines ``t0 + k·period``, sleep until 300 µs before
  each, then spin); it asked for the deadline.
* ``naive``: ``time.sleep(period)`` after each wake, what a first attempt does; it asked for the moment
  it went to sleep + one period.  (Its grid drifts by the wake errors; that drift is not counted.)
* ``absolute sleep``: the scheduler's deadlines with ``spin_s = 0`` (a sleep until each deadline, no
  spin): what the spin buys.

Conditions, each applied to all three loops alike:

* ``realtime``: what ``rcbench trials`` gives its control loop: SCHED_FIFO priority 50 and mlockall
  (``enable_realtime``), garbage collector collected, frozen and off (``GcPause``).  The rows with the
  design.md §9 target;
* ``default``: SCHED_OTHER, collector on: what the naive loop gets in a plain script.

Per period (4 ms, 1 ms) and condition, the loops run in ``--segments`` interleaved slices of equal length
(scheduler, naive, absolute, scheduler, ...), so that a noisy second of the machine falls on all of them.
Needs root for the realtime condition (the rows say what was obtained).

    .venv/bin/python bench/bench_loop.py [--seconds 10] [--segments 5] [--json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from rcbench.harness.live.scheduler import GcPause, PeriodicScheduler, disable_realtime, enable_realtime

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, MachineLoad, emit, log  # noqa: E402

SCRIPT = "bench/bench_loop.py"
CONTROL_RT_PRIORITY = 50        # as harness/live/session.py gives the control loop
LOOPS = ("scheduler", "naive", "absolute")
LOOP_LABEL = {"scheduler": "PeriodicScheduler", "naive": "naive time.sleep(period) loop",
              "absolute": "absolute-deadline sleep, no spin"}
CONDITIONS = ("realtime", "default")


def naive(period_s: float, n: int) -> tuple[np.ndarray, int]:
    """``time.sleep(period)`` after each wake; error = wake − (moment it slept + period)."""
    period_ns = int(round(period_s * 1e9))
    errors = np.empty(n, np.int64)
    for k in range(n):
        asked = time.monotonic_ns() + period_ns
        time.sleep(period_s)
        errors[k] = time.monotonic_ns() - asked
    return errors, 0


def scheduled(period_s: float, n: int, spin_s: float | None = None) -> tuple[np.ndarray, int]:
    """``PeriodicScheduler.wait()``; error = wake − deadline (``Wake.error_ns``)."""
    s = PeriodicScheduler(period_s) if spin_s is None else PeriodicScheduler(period_s, spin_s)
    errors = np.empty(n, np.int64)
    s.start()
    for k in range(n):
        errors[k] = s.wait().error_ns
    return errors, s.late_wakeups


def run_loop(loop: str, period_s: float, n: int) -> tuple[np.ndarray, int]:
    if loop == "naive":
        return naive(period_s, n)
    return scheduled(period_s, n, 0.0 if loop == "absolute" else None)


def measure(condition: str, period_s: float, seconds: float, segments: int) -> tuple[dict, str]:
    """Every loop under one condition, interleaved in ``segments`` slices; per loop its errors (ns)."""
    n = max(1, int(seconds / segments / period_s))
    errors = {loop: [] for loop in LOOPS}
    late = dict.fromkeys(LOOPS, 0)
    obtained = "SCHED_OTHER, GC on"
    if condition == "realtime":
        rt = enable_realtime(CONTROL_RT_PRIORITY)
        obtained = f"{rt['scheduler']}, memory {rt.get('memory', '?')}, GC off"
        gc_pause = GcPause()
        gc_pause.__enter__()
    try:
        for _ in range(segments):
            for loop in LOOPS:
                e, lw = run_loop(loop, period_s, n)
                errors[loop].append(e)
                late[loop] += lw
    finally:
        if condition == "realtime":
            gc_pause.__exit__(None, None, None)
            disable_realtime()
    return {loop: stats(np.concatenate(errors[loop])) | {"late_wakeups": late[loop]} for loop in LOOPS}, obtained


def stats(errors_ns: np.ndarray) -> dict[str, float]:
    us = errors_ns / 1e3
    return {"n": len(us), "p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "over_1ms": int(np.count_nonzero(us > 1000.0))}


def add_figures(result: BenchResult, results: dict, obtained: dict, seconds: float, loads: dict) -> None:
    for period in ("4ms", "1ms"):
        p = period[:-2]
        for condition in CONDITIONS:
            r = results[condition][period]
            sched, base = r["scheduler"], r["naive"]
            cond = f"{condition}: {obtained[condition][period]}"
            label = "naive time.sleep loop, same conditions"
            target = condition == "realtime"
            for stat in ("p50", "p99", "max"):
                # design.md §9: p99 <= 50 µs at both periods; the loop alone at 1 ms: max <= 1 ms
                limit = 50.0 if stat == "p99" else 1000.0 if (stat == "max" and period == "1ms") else None
                note = ""
                if stat == "p99":
                    ab = r["absolute"]
                    note = (f"{cond}; {seconds:g} s per loop, interleaved; absolute-deadline sleep without spin: "
                            f"p99 {ab['p99_us']:.1f} µs, max {ab['max_us']:.0f} µs; scheduler "
                            f"{sched['late_wakeups']} late wake-up(s) (deadlines skipped); "
                            f"{loads[condition][period].text()}")
                elif stat == "max":
                    note = (f"wake-ups > 1 ms late: scheduler {sched['over_1ms']}, naive {base['over_1ms']} "
                            f"of {sched['n']}")
                result.add(Figure(f"loop.{condition}.scheduler_{period}.{stat}",
                                  f"loop wake error {stat} @ {p} ms, {condition} (PeriodicScheduler)",
                                  sched[f"{stat}_us"], "µs", limit if target else None,
                                  target_source="design.md §9" if target and limit else "",
                                  baseline=base[f"{stat}_us"], baseline_label=label, note=note))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per loop, period and condition")
    parser.add_argument("--segments", type=int, default=5, help="interleaved slices per loop")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = parser.parse_args()
    results: dict = {c: {} for c in CONDITIONS}
    obtained: dict = {c: {} for c in CONDITIONS}
    loads: dict = {c: {} for c in CONDITIONS}
    for period in (0.004, 0.001):
        ms = f"{period * 1e3:g}ms"
        for condition in CONDITIONS:
            log(f"[loop] {ms}, {condition}: {', '.join(LOOPS)} interleaved, {args.seconds:g} s each")
            with MachineLoad() as load:
                results[condition][ms], obtained[condition][ms] = measure(condition, period, args.seconds,
                                                                          args.segments)
            loads[condition][ms] = load
            log(f"[loop]   " + "; ".join(f"{loop} p99 {r['p99_us']:.1f} max {r['max_us']:.0f} µs"
                                        for loop, r in results[condition][ms].items()) + f"; {load.text()}")
    command = f".venv/bin/python {SCRIPT} --seconds {args.seconds:g} --segments {args.segments}"
    result = BenchResult("loop", command, details={"results": results, "conditions": obtained,
                                                   "machine_load": {c: {ms: l.result for ms, l in v.items()}
                                                                    for c, v in loads.items()}})
    add_figures(result, results, obtained, args.seconds, loads)
    emit(result, args.json)


if __name__ == "__main__":
    main()
