"""Control-loop wake error: rcbench's PeriodicScheduler (absolute deadlines + spin, SCHED_FIFO where
permitted) against a naive ``time.sleep(period)`` loop, both measured in this run (SPEC 8).

    python bench/bench_loop.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from rcbench.harness.scheduler import GcPause, PeriodicScheduler, disable_realtime, enable_realtime

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, emit, log  # noqa: E402


def naive(period_s: float, seconds: float) -> np.ndarray:
    n = int(seconds / period_s)
    errors = np.empty(n)
    next_t = time.monotonic_ns() + int(period_s * 1e9)
    for k in range(n):
        time.sleep(period_s)                      # what a first attempt does: sleep one period
        now = time.monotonic_ns()
        errors[k] = now - next_t
        next_t += int(period_s * 1e9)             # the ideal grid it should have hit
    return np.abs(np.diff(errors))                # drift-free: lateness relative to the previous wake


def scheduled(period_s: float, seconds: float) -> tuple[np.ndarray, int]:
    s = PeriodicScheduler(period_s)
    n = int(seconds / period_s)
    errors = np.empty(n)
    s.start()
    for k in range(n):
        w = s.wait()
        errors[k] = w.error_ns
    return errors, s.late_wakeups


def stats(errors_ns: np.ndarray) -> dict[str, float]:
    us = errors_ns / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="per configuration")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = parser.parse_args()
    results = {}
    for period in (0.004, 0.001):
        ms = f"{period * 1e3:g}ms"
        log(f"[loop] naive time.sleep loop at {ms} for {args.seconds:g} s")
        results[f"naive_sleep_{ms}"] = stats(naive(period, args.seconds))
        log(f"[loop] PeriodicScheduler at {ms} for {args.seconds:g} s")
        rt = enable_realtime()
        with GcPause():
            errors, late = scheduled(period, args.seconds)
        disable_realtime()
        results[f"scheduler_{ms}"] = stats(errors) | {"late_wakeups": late, "realtime": rt["scheduler"]}
    command = f".venv/bin/python bench/bench_loop.py --seconds {args.seconds:g}"
    result = BenchResult("loop", command, details=results)
    for ms in ("4ms", "1ms"):
        sched, base = results[f"scheduler_{ms}"], results[f"naive_sleep_{ms}"]
        label = "naive time.sleep(period) loop"
        note = f"{sched['realtime']}; {sched['late_wakeups']} late wake-up(s) (deadlines skipped)"
        result.add(
            Figure(f"loop.scheduler_{ms}.p50", f"loop wake error p50 @ {ms[:-2]} ms (PeriodicScheduler)",
                   sched["p50_us"], "µs", baseline=base["p50_us"], baseline_label=label),
            Figure(f"loop.scheduler_{ms}.p99", f"loop wake error p99 @ {ms[:-2]} ms (PeriodicScheduler)",
                   sched["p99_us"], "µs", 50.0, target_source="spec 8", baseline=base["p99_us"],
                   baseline_label=label, note=note),
            Figure(f"loop.scheduler_{ms}.max", f"loop wake error max @ {ms[:-2]} ms (PeriodicScheduler)",
                   sched["max_us"], "µs", baseline=base["max_us"], baseline_label=label),
        )
    emit(result, args.json)


if __name__ == "__main__":
    main()
