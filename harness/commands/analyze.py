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

from rcbench.harness.recording.reader import RecordingError
from rcbench.harness.verdict.analysis import SuiteResult, analyze, read_for_analysis


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", metavar="FILE.mcap", help="one recording, or two to compare")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    parser.add_argument("--out", type=Path, default=None, help="report directory (default: <file stem>_report/ beside each file; with two files, "
                             "OUT/run1 and OUT/run2)")
    parser.add_argument("--suite", type=Path, default=None,
                        help="judge against this suite TOML instead of the one attached to the file")
    parser.add_argument("--no-report", action="store_true", help="do not write report files")


def report_dir(path: Path, out: Path | None, run: int | None) -> Path:
    """Where the report of ``path`` goes: ``out`` (``out/run1``, ``out/run2`` when two files are compared:
    two runs' files are usually both called trials.mcap), else ``<stem>_report/`` beside the file."""
    if out is None:
        return path.with_name(path.stem + "_report")
    return out / f"run{run}" if run is not None else out


def _analyze_one(path: Path, suite_path: Path | None) -> tuple:
    from rcbench.harness.recording import schema as rs
    from rcbench.harness.verdict.suite import load_suite

    suite = load_suite(suite_path) if suite_path else None     # a bad suite is named first
    rec = read_for_analysis(path)
    no_trials = "/trial" not in rec.topics and not rec.trial_records()   # `rcbench trials` registers it first
    if no_trials and not rec.truncated:
        raise RecordingError(f"no trial records in {path}: a `rcbench simulate` recording? analyze judges "
                             f"`rcbench trials` recordings")
    if suite is None and rs.SUITE_ATTACHMENT not in rec.attachments:
        raise RecordingError(f"{path}: no {rs.SUITE_ATTACHMENT} attachment, so no limits to judge against "
                             f"(pass one with --suite FILE)")
    if no_trials:
        raise RecordingError(f"no trial records in {path}: the file is truncated before them")
    return rec, analyze(rec, suite)


def _check_out_dirs(paths: list[Path], out: Path | None, no_report: bool) -> None:
    """Every report folder must be a folder (or not exist yet): checked before any file is analysed."""
    if no_report:
        return
    from rcbench.harness.commands.export import check_output_folder

    flag = "--out" if out is not None else "report folder (another with --out DIR, or --no-report)"
    for k, path in enumerate(paths, start=1):
        check_output_folder(flag, report_dir(path, out, k if len(paths) == 2 else None))


def print_tables(result: SuiteResult, path: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if Console().is_terminal else 160)
    for w in result.warnings:
        console.print(f"[yellow]warning:[/] {w}")
    for t in result.trials:
        state = t.status.value + (f" — {'; '.join(t.invalid_reasons)}" if t.invalid_reasons else "")
        table = Table(title=f"{path.name} — trial {t.name} (attempt {t.attempt}): {state}"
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
    console.print(f"suite {result.suite_name}: {suite_verdict_text(result)}"
                  + (" (recording truncated)" if result.truncated else ""))


#: the suite's verdict by exit code (analysis.SuiteResult.exit_code), as the summary line says it
SUITE_VERDICTS = {0: "[green]PASS[/]", 1: "[red]FAIL[/]",
                  3: "[yellow]INVALID[/]: a trial has no valid attempt (the bench's conditions failed; "
                     "the controllers were not judged)"}


def suite_verdict_text(result: SuiteResult) -> str:
    code = result.exit_code()
    return SUITE_VERDICTS.get(code, f"exit {code}")


def console_for(table) -> "Console":
    """A console for printing ``table`` whole: on a terminal, the terminal's width; otherwise (a pipe, a
    file, a CI log, where rich would assume 80 columns and cut the cells short with "…") as wide as the
    table needs."""
    from rich.console import Console

    probe = Console()
    if probe.is_terminal:
        return probe
    return Console(width=Console(width=100_000).measure(table).maximum)


def _deciding_attempts(result: SuiteResult) -> dict:
    """Trial name -> its last recorded attempt (the one that decides its verdict), in suite order."""
    return {t.name: t for t in result.trials}


def _criterion_cell(c) -> str:
    if c is None:
        return "—"
    v = "n/a" if c.measured is None else f"{c.measured:.4g}"
    return f"{v} {'PASS' if c.passed else 'n/a' if c.passed is None else 'FAIL'}"


def comparison_table(a: SuiteResult, b: SuiteResult, pa: Path, pb: Path):
    """Criterion by criterion, the deciding attempt of each trial of run 1 beside run 2's."""
    from rich.table import Table

    table = Table(title=f"{pa} (1) vs {pb} (2)", title_justify="left")
    for col in ("trial", "criterion", "limit", "run 1", "run 2", "change"):
        table.add_column(col, no_wrap=True)
    at = {name: {c.name: c for c in t.criteria} for name, t in _deciding_attempts(a).items()}
    bt = {name: {c.name: c for c in t.criteria} for name, t in _deciding_attempts(b).items()}
    # every trial and criterion of either run: run 1's order, then what only run 2 has
    for name in dict.fromkeys([*at, *bt]):
        ca, cb = at.get(name, {}), bt.get(name, {})
        for crit in dict.fromkeys([*ca, *cb]):
            c, other = ca.get(crit), cb.get(crit)
            ref = c if c is not None else other
            lim = f"[{ref.limit[0]:g}, {ref.limit[1]:g}]" if isinstance(ref.limit, tuple) else f"{ref.limit:g}"
            if c is not None and other is not None and other.limit != c.limit:
                lim2 = (f"[{other.limit[0]:g}, {other.limit[1]:g}]" if isinstance(other.limit, tuple)
                        else f"{other.limit:g}")
                lim = f"{lim} (2: {other.comparator} {lim2})"
            change = ""
            if c is not None and other is not None and c.measured is not None and other.measured is not None:
                change = f"{other.measured - c.measured:+.3g}"
            table.add_row(name, crit, f"{ref.comparator} {lim}", _criterion_cell(c), _criterion_cell(other), change)
    return table


def _print_comparison(a: SuiteResult, b: SuiteResult, pa: Path, pb: Path) -> None:
    table = comparison_table(a, b, pa, pb)
    console_for(table).print(table)


def run(args: argparse.Namespace) -> int:
    if len(args.files) > 2:
        raise ValueError("give one recording, or two to compare")
    _check_out_dirs([Path(f) for f in args.files], args.out, args.no_report)
    results, written = [], []
    for k, f in enumerate(args.files, start=1):
        path = Path(f)
        try:
            rec, result = _analyze_one(path, args.suite)
        except RecordingError as exc:
            print(f"rcbench analyze: error: {exc}", file=sys.stderr)
            return 2
        results.append((path, rec, result))
        if not args.no_report:
            from rcbench.harness.verdict.report import write_report

            written.append(report_dir(path, args.out, k if len(args.files) == 2 else None))
            write_report(result, rec, written[-1])
    if args.json:
        if len(results) == 1:
            body = results[0][2].to_dict()
        else:   # keyed by run (the same file may be given twice), each with its path
            body = {f"run{k}": {"path": str(p), **r.to_dict()} for k, (p, _, r) in enumerate(results, start=1)}
        print(json.dumps(body, indent=2, default=str))
    elif len(results) == 1:
        print_tables(results[0][2], results[0][0])
    else:
        _print_comparison(results[0][2], results[1][2], results[0][0], results[1][0])
    for d in written:           # stderr: --json's stdout stays one JSON document
        print(f"wrote the report to {d}/ (report.html, report.md, junit.xml)", file=sys.stderr)
    codes = [r.exit_code() for _, _, r in results]
    return 1 if 1 in codes else max(codes)
