"""Offline simulation speed: the paper's 20 s scenario (4 ms, Euler), target <= 0.5 s (SPEC 8).

Times ``simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)`` (5001 steps of both admittances,
the velocity loops and the pendulum); the figure is the median of ``--repeat`` runs after one warm-up
run (imports and first-call costs are not the simulation's).  No baseline exists; the real-time factor
(20 s of scenario / the time it took) is given beside it.

    .venv/bin/python bench/bench_simulate.py [--repeat 5] [--json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from rcbench.controllers.simulation import PAPER_SIMULATION, PAPER_SIMULATION_PROFILE, simulate_scheme

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, emit  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = parser.parse_args()
    t0 = time.perf_counter()
    result = simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        result = simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)
        times.append(time.perf_counter() - t0)
    s = result.summary()
    median_ms = statistics.median(times) * 1e3
    scenario_s = float(result.t_s[-1] - result.t_s[0])
    out = BenchResult("simulate", f".venv/bin/python bench/bench_simulate.py --repeat {args.repeat}",
                      details={"times_ms": [t * 1e3 for t in times], "first_run_ms": first_s * 1e3,
                               "steps": len(result.t_s), "summary": s})
    out.add(Figure("simulate.paper_20s.median_ms", f"simulate the paper's {scenario_s:g} s scenario (median)",
                   median_ms, "ms", 500.0, target_source="spec 8",
                   note=f"{len(result.t_s)} steps, min {min(times) * 1e3:.1f} ms, first run {first_s * 1e3:.0f} ms; "
                        f"{scenario_s / (median_ms / 1e3):.0f}x real time; peak F {s['peak_force_N']:.1f} N"))
    emit(out, args.json)


if __name__ == "__main__":
    main()
