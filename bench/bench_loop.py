"""Control-loop wake error: rcbench's PeriodicScheduler (absolute deadlines + spin, SCHED_FIFO where
permitted) against a naive ``time.sleep(period)`` loop, both measured in this run (SPEC 8).

    python bench/bench_loop.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rcbench.harness.scheduler import GcPause, PeriodicScheduler, disable_realtime, enable_realtime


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
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {}
    for period in (0.004, 0.001):
        results[f"naive_sleep_{period * 1e3:g}ms"] = stats(naive(period, args.seconds))
        rt = enable_realtime()
        with GcPause():
            errors, late = scheduled(period, args.seconds)
        disable_realtime()
        results[f"scheduler_{period * 1e3:g}ms"] = stats(errors) | {"late_wakeups": late, "realtime": rt["scheduler"]}
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for name, r in results.items():
        extra = f"  late wake-ups (deadlines skipped) {r['late_wakeups']}  ({r['realtime']})" if "late_wakeups" in r else ""
        print(f"{name:<22} wake error p50 {r['p50_us']:7.1f} us  p99 {r['p99_us']:7.1f} us  max {r['max_us']:8.1f} us{extra}")


if __name__ == "__main__":
    main()
