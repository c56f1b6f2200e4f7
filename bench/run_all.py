"""Run every benchmark in sequence and print one Markdown table of their figures (design.md §9).

Runs simulate, loop, recorder, analyze, latency, suite and load (``bench/bench_*.py --json``; their progress
goes to stderr), collects the figures from their JSON and prints: figure | measured | target |
baseline (same run) | command to reproduce, then the machine (CPU model, cores, kernel, Python, load).

A baseline is only ever one measured by the same bench, in the same run, under the same conditions as
the figure beside it; no figure borrows another bench's baseline (the suite's wake error is not set
beside bench_loop's idle-machine naive loop, nor its in-place recorder cost beside bench_recorder's).

    .venv/bin/python bench/run_all.py [--quick] [--only loop,latency] [--out bench-results.md]

``--quick`` skips the slow ones (analyze: generating the 1-hour file takes ~8 minutes; suite: three
full suite runs, ~4 minutes) and shortens loop, recorder and latency.  The whole set takes ~25 minutes.
The figures are only as quiet as the machine: run it with nothing else going on.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import machine  # noqa: E402

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Bench:
    name: str
    script: str
    args: tuple[str, ...]
    quick_args: tuple[str, ...] | None      # None: skipped with --quick


BENCHES = (
    Bench("simulate", "bench_simulate.py", ("--repeat", "3"), ("--repeat", "1")),
    Bench("loop", "bench_loop.py", ("--seconds", "10"), ("--seconds", "3")),
    Bench("recorder", "bench_recorder.py", ("--cycles", "5000"), ("--cycles", "2000")),
    Bench("analyze", "bench_analyze.py", ("--hours", "1"), None),
    Bench("latency", "bench_latency.py", ("--seconds", "20", "--zenoh-seconds", "8"),
          ("--seconds", "5", "--zenoh-seconds", "3")),
    Bench("suite", "bench_suite.py", (), None),
    # CPU and run-queue wait per bench process over the stock suite (one attempt per trial)
    Bench("load", "_procload.py", ("--start", "8", "--window", "30", "--json", "--", sys.executable, "-m", "rcbench",
                                   "trials", "--attempts", "1", "--no-figures", "--out", "runs/bench-load"),
          ("--start", "8", "--window", "10", "--json", "--", sys.executable, "-m", "rcbench", "trials",
           "--trial", "A", "--attempts", "1", "--no-figures", "--out", "runs/bench-load")),
)

def run_bench(bench: Bench, quick: bool) -> dict:
    args = bench.quick_args if quick else bench.args
    # (a bench whose own arguments end in a command to run puts its --json before that command)
    cmd = [sys.executable, str(HERE / bench.script), *args, *(() if "--json" in args else ("--json",))]
    print(f"\n=== {bench.name}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False)   # stderr: the bench's progress
    elapsed = time.monotonic() - t0
    try:
        data = json.loads(proc.stdout)
    except ValueError:
        data = {"bench": bench.name, "figures": [], "error": f"exit {proc.returncode}, no JSON result",
                "stdout_tail": proc.stdout[-2000:]}
    if proc.returncode != 0 and "error" not in data:
        data["error"] = f"exit {proc.returncode}"
    data["elapsed_s"] = elapsed
    print(f"=== {bench.name}: {elapsed:.0f} s{'; ' + data['error'] if 'error' in data else ''}", file=sys.stderr)
    return data


def _num(x: float) -> str:
    if x == 0:
        return "0"
    if abs(x) >= 100:
        return f"{x:.0f}"
    return f"{x:.3g}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _value(fig: dict) -> str:
    if fig.get("value") is None:
        return "n/a"
    unit = fig.get("unit", "")
    mark = {True: " ✓", False: " ✗", None: ""}[fig.get("met")]
    return f"{_num(fig['value'])} {unit}".rstrip() + mark


def _target(fig: dict) -> str:
    if fig.get("target") is None:
        return "—"
    sign = {"<=": "≤", ">=": "≥", "==": "="}.get(fig.get("comparator", "<="), "")
    return f"{sign} {_num(fig['target'])} {fig.get('unit', '')}".rstrip()


def _baseline(fig: dict) -> str:
    if fig.get("baseline") is None:
        return "—"
    return f"{_num(fig['baseline'])} {fig.get('unit', '')} ({fig.get('baseline_label', '')})".replace("  ", " ")


def markdown(results: dict[str, dict], skipped: list[str], mach_start: dict, mach_end: dict) -> str:
    lines = ["| figure | measured | target | baseline (same run) | command to reproduce |",
             "|---|---|---|---|---|"]
    for name, data in results.items():
        if "error" in data and not data.get("figures"):
            lines.append(f"| {name}: FAILED ({_cell(data['error'])}) | — | — | — | "
                         f"`{_cell(data.get('command', name))}` |")
            continue
        for fig in data.get("figures", []):
            figure = fig["name"] + (f" — {fig['note']}" if fig.get("note") else "")
            lines.append(f"| {_cell(figure)} | {_cell(_value(fig))} | {_cell(_target(fig))} | "
                         f"{_cell(_baseline(fig))} | `{_cell(fig.get('command') or data.get('command', ''))}` |")
    for name in skipped:
        lines.append(f"| {name}: skipped (--quick) | — | — | — | `.venv/bin/python bench/bench_{name}.py` |")
    m = mach_start
    lines += ["", (f"Machine: {m['cpu']}, {m['cores']} cores, kernel {m['kernel']} ({m['os']}), Python {m['python']}; "
                   f"load average {m['load_average']} at the start, {mach_end['load_average']} at the end.")]
    total = sum(d.get("elapsed_s", 0) for d in results.values())
    lines.append(f"Benchmarks took {total / 60:.1f} min. ✓/✗: target met / not met.")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip analyze and suite, shorten the others")
    ap.add_argument("--only", default=None, help=f"comma-separated subset of {', '.join(b.name for b in BENCHES)}")
    ap.add_argument("--out", type=Path, default=None, help="also write the Markdown table to this file")
    ap.add_argument("--json-out", type=Path, default=None, help="write every bench's JSON result to this file")
    args = ap.parse_args()
    only = None if args.only is None else {n.strip() for n in args.only.split(",") if n.strip()}
    unknown = (only or set()) - {b.name for b in BENCHES}
    if unknown:
        ap.error(f"unknown bench(es) {sorted(unknown)}")
    mach_start = machine()
    results: dict[str, dict] = {}
    skipped: list[str] = []
    for bench in BENCHES:
        if only is not None and bench.name not in only:
            continue
        if args.quick and bench.quick_args is None:
            skipped.append(bench.name)
            continue
        results[bench.name] = run_bench(bench, args.quick)
    text = markdown(results, skipped, mach_start, machine())
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    if args.json_out:
        args.json_out.write_text(json.dumps({"machine": mach_start, "results": results}, indent=1))
    failed = [n for n, d in results.items() if "error" in d]
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
