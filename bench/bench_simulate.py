"""Offline simulation speed: the paper's 20 s scenario (4 ms, Euler), target <= 0.5 s (SPEC 8).

    python bench/bench_simulate.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from rcbench.controllers.simulation import PAPER_SIMULATION, PAPER_SIMULATION_PROFILE, simulate_scheme


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        result = simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)
        times.append(time.perf_counter() - t0)
    s = result.summary()
    print(f"simulate 20 s @ 4 ms (5001 steps): median {statistics.median(times) * 1e3:.1f} ms, "
          f"min {min(times) * 1e3:.1f} ms over {args.repeat} runs (target <= 500 ms); "
          f"peak F {s['peak_force_N']:.1f} N, peak v_ac {s['peak_v_ac_mps']:.4f} m/s")


if __name__ == "__main__":
    main()
