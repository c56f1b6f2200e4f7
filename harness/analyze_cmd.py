"""``rcbench analyze FILE.mcap [FILE2.mcap] [--json] [--out DIR] [--suite TOML]``.

One file: the verdict of every criterion of every trial (measured value and limit), the report
(Markdown, Fig. 9-style PNGs, JUnit XML) in ``--out`` (default: ``<file stem>_report/`` beside the file).
Two files: criterion-by-criterion comparison of the two runs.  Exit code 0 iff every criterion of every
given file passes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcbench.harness.analysis import RecordingError, SuiteResult, analyze, load_recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE.mcap", help="one recording, or two to compare")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    parser.add_argument("--out", type=Path, default=None, help="report directory (default: beside the file)")
    parser.add_argument("--suite", type=Path, default=None,
                        help="judge against this suite TOML instead of the one attached to the file")
    parser.add_argument("--no-report", action="store_true", help="do not write report files")


def _analyze_one(path: Path, suite_path: Path | None) -> tuple:
    from rcbench.harness.suite import load_suite

    rec = load_recording(path)
    suite = load_suite(suite_path) if suite_path else None
    return rec, analyze(rec, suite)


def print_tables(result: SuiteResult, path: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if Console().is_terminal else 160)
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {w}")
    for t in result.trials:
        state = ('PASS' if t.passed else 'FAIL') + (f" — superseded: {t.superseded}" if t.superseded else "")
        table = Table(title=f"{path.name} — trial {t.name}: {state}"
                      + (f" (stopped: {t.stop_reason})" if t.stop_reason else ""), title_justify="left")
        for col in ("criterion", "measured", "limit", "unit", "verdict"):
            table.add_column(col, no_wrap=True)
        table.add_column("source", overflow="fold")
        for c in t.criteria:
            lim = f"[{c.limit[0]:g}, {c.limit[1]:g}]" if isinstance(c.limit, tuple) else f"{c.limit:g}"
            verdict = "[green]PASS[/]" if c.passed else "[dim]n/a[/]" if c.passed is None else "[red]FAIL[/]"
            table.add_row(c.name, "n/a" if c.measured is None else f"{c.measured:.4g}", f"{c.comparator} {lim}",
                          c.unit, verdict, c.source)
        for n in t.notes:
            table.caption = n
        console.print(table)
    console.print(f"suite {result.suite_name}: [{'green' if result.passed else 'red'}]"
                  f"{'PASS' if result.passed else 'FAIL'}[/]" + (" (recording truncated)" if result.truncated else ""))


def _print_comparison(a: SuiteResult, b: SuiteResult, pa: Path, pb: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{pa} (1) vs {pb} (2)", title_justify="left")
    for col in ("trial", "criterion", "limit", "run 1", "run 2", "change"):
        table.add_column(col, no_wrap=True)
    bt = {t.name: {c.name: c for c in t.criteria} for t in b.trials}
    for t in a.trials:
        for c in t.criteria:
            other = bt.get(t.name, {}).get(c.name)
            lim = f"[{c.limit[0]:g}, {c.limit[1]:g}]" if isinstance(c.limit, tuple) else f"{c.limit:g}"

            def cell(x):
                if x is None:
                    return "—"
                v = "n/a" if x.measured is None else f"{x.measured:.4g}"
                return f"{v} {'PASS' if x.passed else 'n/a' if x.passed is None else 'FAIL'}"

            change = ""
            if other is not None and c.measured is not None and other.measured is not None:
                change = f"{other.measured - c.measured:+.3g}"
            table.add_row(t.name, c.name, f"{c.comparator} {lim}", cell(c), cell(other), change)
    Console().print(table)


def run(args: argparse.Namespace) -> int:
    if len(args.files) > 2:
        raise ValueError("give one recording, or two to compare")
    results = []
    for f in args.files:
        path = Path(f)
        try:
            rec, result = _analyze_one(path, args.suite)
        except RecordingError as exc:
            print(f"rcbench analyze: error: {exc}", file=sys.stderr)
            return 2
        results.append((path, rec, result))
        if not args.no_report:
            from rcbench.harness.report import write_report

            out = args.out if args.out is not None else path.with_name(path.stem + "_report")
            if len(args.files) == 2 and args.out is not None:
                out = out / path.stem
            write_report(result, rec, out)
    if args.json:
        body = {str(p): r.to_dict() for p, _, r in results}
        print(json.dumps(body if len(results) > 1 else next(iter(body.values())), indent=2, default=str))
    elif len(results) == 1:
        print_tables(results[0][2], results[0][0])
    else:
        _print_comparison(results[0][2], results[1][2], results[0][0], results[1][0])
    return 0 if all(r.passed for _, _, r in results) else 1
