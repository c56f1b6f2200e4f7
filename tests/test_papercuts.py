"""The papercuts a new user hit (issue 12.3), each pinned by a test."""

from __future__ import annotations

import io
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from rcbench.harness.commands import analyze

from rcbench.harness.commands import cli
from rcbench.harness.recording.recorder import git_state

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("flag, what", [("--robot-K", "K (stiffness, N/m)"), ("--crane-K", "K (stiffness, N/m)"),
                                        ("--robot-M", "M (virtual mass, kg)"), ("--K-e", "K_e (environment")])
def test_design_names_the_flag_that_is_wrong_not_a_derived_damping(flag, what, capsys):
    assert cli.main(["design", flag, "-5", "--no-figure"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rcbench design: error: {flag}: {what}")
    assert "must be > 0, got -5.0" in err[0] and "B (damping" not in err[0]


def test_design_rejects_a_non_finite_value_under_its_flag(capsys):
    assert cli.main(["design", "--robot-K", "nan", "--no-figure"]) == 2
    assert "--robot-K: K (stiffness, N/m) must be a finite number" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["-v", "design"], ["design", "-v"], ["design", "--verbose", "--json"]])
def test_verbose_is_taken_before_and_after_the_sub_command(argv):
    assert cli.build_parser(argv).parse_args(argv).verbose is True


def test_verbose_after_the_sub_command_is_off_unless_given():
    argv = ["design", "--json"]
    assert cli.build_parser(argv).parse_args(argv).verbose is False


def test_example_bench_file_names_the_flag_that_loads_it():
    path = REPO / "harness" / "benches" / "example_real.toml"
    command = re.search(r"`(rcbench trials [^`]*)`", path.read_text()).group(1)
    argv = shlex.split(command)[1:]
    args = cli.build_parser(argv).parse_args(argv)
    assert args.bench_file is not None and (REPO / args.bench_file).resolve() == path.resolve()


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_git_state_is_unknown_outside_a_checkout_and_known_inside(tmp_path):
    installed = tmp_path / "site-packages" / "rcbench"     # an installed package: no checkout around it
    installed.mkdir(parents=True)
    assert git_state(installed) == {"revision": "unknown", "dirty": "unknown"}

    repo = tmp_path / "checkout"
    repo.mkdir()
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@example.invalid"]
    subprocess.run([*git, "init", "-q"], check=True)
    (repo / "a.txt").write_text("a\n")
    subprocess.run([*git, "add", "a.txt"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "a"], check=True)
    state = git_state(repo)
    assert re.fullmatch(r"[0-9a-f]{40}", state["revision"]) and state["dirty"] == "false"
    (repo / "a.txt").write_text("b\n")
    assert git_state(repo)["dirty"] == "true"

    inner = repo / "pkg"           # a folder inside some other checkout is not a checkout of rcbench
    inner.mkdir()
    assert git_state(inner) == {"revision": "unknown", "dirty": "unknown"}


def _result(trial: str, criteria: list[tuple[str, float]]):
    """Just the fields the comparison reads, for two runs with long names."""
    return SimpleNamespace(trials=[SimpleNamespace(name=trial, criteria=[
        SimpleNamespace(name=n, measured=m, limit=50.0, comparator="<=", passed=m <= 50.0) for n, m in criteria])])


def test_comparison_table_is_printed_whole_without_a_terminal(monkeypatch, capsys):
    monkeypatch.delenv("COLUMNS", raising=False)
    name = "force to crane command latency from the contact-force sample, p99"
    a = _result("A", [(name, 12.3456), ("loop wake error p99", 61.5)])
    b = _result("A", [(name, 13.0), ("loop wake error p99", 48.25)])
    pa = Path("runs/2026-12-17T07-00-00-a-rather-long-folder-name/trials.mcap")
    pb = Path("runs/2026-12-17T08-00-00-another-long-folder-name/trials.mcap")
    analyze._print_comparison(a, b, pa, pb)     # capsys: stdout is not a terminal, as in CI
    out = capsys.readouterr().out
    assert "…" not in out
    for text in (name, str(pa), str(pb), "12.35 PASS", "13 PASS", "61.5 FAIL", "48.25 PASS", "-13.2"):
        assert text in out


def test_console_for_a_file_is_as_wide_as_the_table():
    from rich.table import Table

    table = Table()
    table.add_column("c", no_wrap=True)
    table.add_row("x" * 300)
    console = analyze.console_for(table)
    console.file = io.StringIO()
    console.print(table)
    assert "x" * 300 in console.file.getvalue()


def test_output_into_a_closed_pipe_is_no_error():
    """`rcbench design --json | head -1`: the reader goes away; rcbench stops quietly (exit 141)."""
    proc = subprocess.Popen([sys.executable, "-m", "rcbench", "design", "--json", "--no-figure"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()                          # before rcbench has imported anything, let alone printed
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert err == ""


def test_top_level_help_says_what_rcbench_is_and_where_to_start(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "robot-crane collaboration bench" in out and "rcbench trials" in out


def test_two_runs_compared_into_one_folder_do_not_overwrite_each_other(tmp_path):
    a, b = tmp_path / "2026-a" / "trials.mcap", tmp_path / "2026-b" / "trials.mcap"
    out = tmp_path / "cmp"
    assert {analyze.report_dir(a, out, 1), analyze.report_dir(b, out, 2)} == {out / "run1", out / "run2"}
    assert analyze.report_dir(a, None, 1) == a.parent / "trials_report"
    assert analyze.report_dir(a, out, None) == out


@pytest.mark.parametrize("code, word", [(0, "PASS"), (1, "FAIL"), (3, "INVALID")])
def test_analyze_summary_says_invalid_when_no_attempt_was_valid(code, word):
    """exit 3 (no valid attempt) must not read "FAIL": the controllers were not judged."""
    text = analyze.suite_verdict_text(SimpleNamespace(exit_code=lambda: code))
    assert word in text and (code != 3 or "FAIL" not in text)


def test_design_exit_code_counts_the_discretised_design_too(capsys):
    """Continuous-time stable, but Euler at dt = 1 s is not: exit 1, as the printed verdict says."""
    assert cli.main(["design", "--robot-K", "2000", "--dt", "1", "--no-figure"]) == 1
    assert "-> UNSTABLE" in capsys.readouterr().out
    assert cli.main(["design", "--no-figure"]) == 0


@pytest.mark.parametrize("dt, said", [("0.05", "the simulation diverged at --dt 0.05 s with --method euler"),
                                      ("100", "--dt: a step of more than 0 and at most 1 s"),
                                      ("0", "--dt: a step of more than 0 and at most 1 s")])
def test_simulate_names_a_diverged_or_impossible_step_under_its_flag(dt, said, tmp_path, capsys):
    assert cli.main(["simulate", "--only", "paper", "--dt", dt, "--out", str(tmp_path / "sim")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and said in err[0] and not (tmp_path / "sim").exists()


@pytest.mark.parametrize("argv, field, value", [
    (["fault", "crane", "--timeout-s", "5", "estop=true"], "settings", ["estop=true"]),
    (["analyze", "A.mcap", "--no-report", "B.mcap"], "files", ["A.mcap", "B.mcap"]),
    (["-v", "emulate", "iiwa", "--profile", "fast", "crane"], "emulators", ["iiwa", "crane"])])
def test_options_may_stand_between_a_sub_commands_positional_arguments(argv, field, value):
    args = cli.parse(cli.build_parser(argv), argv)
    assert getattr(args, field) == value and args.verbose is (argv[0] == "-v")


def test_a_wrong_option_after_a_sub_command_is_that_sub_commands_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["analyze", "A.mcap", "--jsn"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "rcbench analyze: error: unrecognized arguments: --jsn"


def test_an_unknown_option_before_the_sub_command_is_still_an_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--bogus", "design"])
    assert exc.value.code == 2 and "unrecognized arguments: --bogus" in capsys.readouterr().err
