"""Offline simulation speed (design.md §9: the paper's 20 s scenario, target <= 0.5 s), timed as the command.

Each figure is the wall time of ``python -m rcbench simulate ... --out <tmp>`` as a subprocess, launch to
exit (what a user waits for: interpreter start-up and imports, the simulation, the figures, the MCAP),
median of ``--repeat`` runs after one warm-up run (which fills the OS file cache and matplotlib's font
cache, as any second use does):

* ``rcbench simulate --only paper``: the paper's 20 s scenario alone (5001 steps, 4 ms, Euler), its
  Fig. 7 PNG and its MCAP: the figure the target is about;
* ``rcbench simulate``: everything the command does by default (9 runs, 3 PNGs, one MCAP);
* the numerical core alone, in this process (``simulate_scheme`` of the paper's scenario), for context.

The command prints its own split (simulation / figures / MCAP); the rest of the wall time is start-up.

    .venv/bin/python bench/bench_simulate.py [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rcbench.controllers.simulation import PAPER_SIMULATION, PAPER_SIMULATION_PROFILE, simulate_scheme

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, MachineLoad, emit, log  # noqa: E402

SCRIPT = "bench/bench_simulate.py"
SPLIT = re.compile(r"time: simulation ([0-9.]+) s, figures ([0-9.]+) s, MCAP ([0-9.]+) s")


def time_command(args: list[str], out: Path) -> dict[str, float]:
    """One run of ``python -m rcbench simulate <args>``: wall time and the command's own split, s."""
    cmd = [sys.executable, "-m", "rcbench", "simulate", *args, "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    m = SPLIT.search(proc.stdout)
    sim, fig, mcap = (float(x) for x in m.groups()) if m else (float("nan"),) * 3
    return {"wall_s": wall, "simulation_s": sim, "figures_s": fig, "mcap_s": mcap,
            "startup_s": wall - sim - fig - mcap}


def median_runs(args: list[str], repeat: int, work: Path) -> dict[str, float]:
    time_command(args, work / "warm-up")
    runs = [time_command(args, work / f"run{k}") for k in range(repeat)]
    out = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out["walls_s"] = [r["wall_s"] for r in runs]
    return out


def core_ms(repeat: int) -> tuple[float, float]:
    simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)          # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = simulate_scheme(PAPER_SIMULATION, PAPER_SIMULATION_PROFILE)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, float(result.t_s[-1] - result.t_s[0])


def _split_note(r: dict) -> str:
    return (f"median of {len(r['walls_s'])}: start-up {r['startup_s']:.2f} + simulation {r['simulation_s']:.2f} + "
            f"figures {r['figures_s']:.2f} + MCAP {r['mcap_s']:.2f} s; runs "
            + ", ".join(f"{w:.2f}" for w in r["walls_s"]) + " s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of each command (after a warm-up run)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = parser.parse_args()
    with MachineLoad() as load, tempfile.TemporaryDirectory(prefix="rcbench-bench-simulate-") as tmp:
        work = Path(tmp)
        log("[simulate] rcbench simulate --only paper")
        paper = median_runs(["--only", "paper"], args.repeat, work / "paper")
        log("[simulate] rcbench simulate")
        full = median_runs([], args.repeat, work / "all")
        core, scenario_s = core_ms(5)
    log(f"[simulate] {load.text()}")
    cmd = f".venv/bin/python {SCRIPT} --repeat {args.repeat}"
    out = BenchResult("simulate", cmd, details={"paper_only": paper, "all": full, "core_ms": core, "scenario_s": scenario_s,
                              "machine_load": load.result})
    out.add(
        Figure("simulate.command_paper.wall_s", "`rcbench simulate --only paper` (the 20 s scenario, PNG, MCAP), "
               "launch → exit", paper["wall_s"], "s", 0.5, target_source="design.md §9",
               note=_split_note(paper) + "; " + load.text()),
        Figure("simulate.command_all.wall_s", "`rcbench simulate` (9 runs, 3 PNGs, MCAP), launch → exit",
               full["wall_s"], "s", note=_split_note(full)),
        Figure("simulate.core_paper.median_ms", "the 20 s scenario's numerical core alone, in-process (median of 5)",
               core, "ms", note=f"{scenario_s:g} s of scenario, {scenario_s / (core / 1e3):.0f}x real time"),
    )
    emit(out, args.json)


if __name__ == "__main__":
    main()
