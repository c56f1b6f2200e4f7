"""Bad input on the command line (issue 5): ``python -m rcbench ...`` with malformed arguments.

Every case must end with exit code 2, exactly one ``error:`` line on stderr, as its last line, naming
the problem -- and no traceback.  ``rcbench trials`` with a bad suite (or any bad argument) must fail
before it starts an emulator or writes anything.

The cases run as real subprocesses, a few at a time (one module fixture), so the whole file costs a
few seconds.  Ports: Zenoh base 17960-17980, UDP 37900-37999, CAN multicast 43790-43799, benches
fuzz-cli-*.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SHORT_SUITE = Path(__file__).parent / "data" / "short_suite.toml"
#: flags that keep a trials run that got through validation on this file's ports
BENCH = ["--bench", "fuzz-cli", "--base-port", "17960", "--command-port", "37900", "--state-port", "37901",
         "--can-channel", "udp_multicast:239.74.163.2:43790"]


def _files(root: Path) -> dict[str, Path]:
    """The bad input files of the cases, by name."""
    root.mkdir(parents=True, exist_ok=True)
    suite = SHORT_SUITE.read_text()
    files = {
        "file": root / "a-file",
        "dir": root / "a-dir",
        "suite_nan": root / "suite_nan.toml",
        "suite_deep": root / "suite_deep.toml",
        "suite_huge": root / "suite_huge.toml",
        "suite_syntax": root / "suite_syntax.toml",
        "suite_binary": root / "suite_binary.toml",
        "bench_bad": root / "bench_bad.toml",
        "not_mcap": root / "not.mcap",
        "magic_only": root / "magic_only.mcap",
    }
    files["file"].write_text("not a directory\n")
    files["dir"].mkdir(exist_ok=True)
    files["suite_nan"].write_text(suite.replace("period_s = 0.004", "period_s = nan"))
    files["suite_deep"].write_text(suite + "\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    files["suite_huge"].write_text(suite.replace("max_force_N = 120.0", "max_force_N = 1" + "0" * 400))
    files["suite_syntax"].write_text(suite.replace("[robot]", "[robot"))
    files["suite_binary"].write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe" + bytes(range(256)))
    files["bench_bad"].write_text('[robot]\nip = "127.0.0.1"\nport = 30002\n[pc]\nip = "127.0.0.1"\nport = 30008\n'
                                  '[crane]\nchannel = "vcan0"\nrated_speed_mps = { bridge = 0.5, trolley = 0.5, '
                                  'hoist = 0.1 }\n')
    files["not_mcap"].write_bytes(b"PK\x03\x04 this is a zip, not a recording" + bytes(200))
    files["magic_only"].write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    return files


#: (case id, argv with {name} placeholders for the files above / {out} for a fresh output path,
#:  what the error line must say)
CASES = [
    # top level
    ("unknown-command", ["launch"], "invalid choice: 'launch'"),
    # design
    ("design-unknown-flag", ["design", "--bogus"], "unrecognized arguments: --bogus"),
    ("design-bad-number", ["design", "--dt", "abc"], "argument --dt: invalid float value: 'abc'"),
    ("design-nan", ["design", "--dt", "nan", "--no-figure"], "--dt: dt (control period, s) must be a finite number, got nan"),
    ("design-negative-period", ["design", "--dt", "-0.004", "--no-figure"], "--dt: dt (control period, s) must be > 0"),
    ("design-negative-mass", ["design", "--robot-M", "-1", "--no-figure"], "must be > 0, got -1.0"),
    ("design-inf", ["design", "--K-e", "inf", "--no-figure"], "--K-e: K_e (environment stiffness, N/m) must be a finite number, got inf"),
    ("design-bad-choice", ["design", "--form", "guessed"], "argument --form: invalid choice"),
    ("design-out-is-a-file", ["design", "--out", "{file}"], "File exists"),
    # simulate
    ("simulate-nan", ["simulate", "--dt", "nan", "--out", "{out}"], "--dt: a step of more than 0 and at most 1 s"),
    ("simulate-negative-period", ["simulate", "--dt", "-1", "--out", "{out}"], "--dt: a step of more than 0 and at most 1 s"),
    ("simulate-zero-period", ["simulate", "--dt", "0", "--out", "{out}"], "--dt: a step of more than 0 and at most 1 s"),
    ("simulate-bad-method", ["simulate", "--method", "rk4"], "argument --method: invalid choice: 'rk4'"),
    # emulate (nothing valid enough to start anything)
    ("emulate-missing-name", ["emulate"], "the following arguments are required: EMULATOR"),
    ("emulate-unknown-emulator", ["emulate", "robot"], "invalid choice: 'robot'"),
    ("emulate-timeout-nan", ["emulate", "plant", "--timeout-s", "nan"], "--timeout-s: a finite number > 0"),
    ("emulate-timeout-negative", ["emulate", "plant", "--timeout-s", "-1"], "--timeout-s: a finite number > 0"),
    ("emulate-bad-port", ["emulate", "plant", "--base-port", "80"], "base_port 80 out of range"),
    ("emulate-port-not-a-number", ["emulate", "plant", "--base-port", "7k"], "invalid int value: '7k'"),
    ("emulate-bad-bench", ["emulate", "plant", "--bench", "a/b"], "bench name 'a/b'"),
    ("emulate-loss-nan", ["emulate", "plant", "--loss-pct", "nan"], "loss_pct: expected a finite number"),
    ("emulate-loss-over-100", ["emulate", "plant", "--loss-pct", "120"], "loss_pct: a percentage <= 100"),
    ("emulate-negative-delay", ["emulate", "plant", "--delay-s", "-0.1"], "delay_s: must be >= 0"),
    ("emulate-bad-channel", ["emulate", "crane", "--channel", "can0"], "unknown CAN channel spec 'can0'"),
    ("emulate-off-host-multicast", ["emulate", "crane", "--channel", "udp_multicast:224.0.0.1:43790"],
     "group must be in 239.0.0.0/8"),
    ("emulate-log-dir-is-a-file", ["emulate", "plant", "--log-dir", "{file}", "--bench", "fuzz-cli-emu",
                                   "--base-port", "17970"], "File exists"),
    ("emulate-bad-router", ["emulate", "plant", "--router", "localhost", "--bench", "fuzz-cli-emu",
                            "--base-port", "17970"], "rejected"),
    # fault
    ("fault-missing-emulator", ["fault"], "the following arguments are required"),
    ("fault-unknown-emulator", ["fault", "robot", "loss_pct=1"], "invalid choice: 'robot'"),
    ("fault-nothing", ["fault", "iiwa"], "nothing to set"),
    ("fault-no-value", ["fault", "iiwa", "loss_pct"], "expected key=value, got 'loss_pct'"),
    ("fault-nan", ["fault", "iiwa", "loss_pct=nan"], "loss_pct: expected a finite number, got nan"),
    ("fault-overflow", ["fault", "iiwa", "loss_pct=1e999"], "loss_pct: expected a finite number, got inf"),
    ("fault-not-a-number", ["fault", "iiwa", "delay_s=soon"], "delay_s: expected a number, got 'soon'"),
    ("fault-negative", ["fault", "iiwa", "jitter_s=-1"], "jitter_s: must be >= 0"),
    ("fault-bad-bool", ["fault", "crane", "estop=maybe"], "estop: expected true/false, got 'maybe'"),
    ("fault-timeout-nan", ["fault", "iiwa", "loss_pct=1", "--timeout-s", "nan"], "--timeout-s: a finite number > 0"),
    ("fault-timeout-zero", ["fault", "iiwa", "loss_pct=1", "--timeout-s", "0"], "--timeout-s: a finite number > 0"),
    ("fault-bad-port", ["fault", "iiwa", "loss_pct=1", "--base-port", "99999"], "base_port 99999 out of range"),
    ("fault-bad-router", ["fault", "iiwa", "loss_pct=1", "--router", "zenohd", "--timeout-s", "1"], "rejected"),
    # trials: every one must fail before an emulator is started or {out} is written
    ("trials-suite-missing", ["trials", "--suite", "{dir}/nope.toml", "--out", "{out}", *BENCH],
     "suite file not found"),
    ("trials-suite-is-a-dir", ["trials", "--suite", "{dir}", "--out", "{out}", *BENCH], "suite file is not a file"),
    ("trials-suite-nan", ["trials", "--suite", "{suite_nan}", "--out", "{out}", *BENCH],
     "period_s: expected a number > 0"),
    ("trials-suite-deep", ["trials", "--suite", "{suite_deep}", "--out", "{out}", *BENCH], "nested too deeply"),
    ("trials-suite-huge-int", ["trials", "--suite", "{suite_huge}", "--out", "{out}", *BENCH],
     "supervisor.max_force_N: expected a number > 0"),
    ("trials-suite-syntax", ["trials", "--suite", "{suite_syntax}", "--out", "{out}", *BENCH], "not valid TOML"),
    ("trials-suite-binary", ["trials", "--suite", "{suite_binary}", "--out", "{out}", *BENCH], "not UTF-8"),
    ("trials-unknown-trial", ["trials", "--suite", str(SHORT_SUITE), "--trial", "Z", "--out", "{out}", *BENCH],
     "--trial: suite 'short_test' has no trial 'Z'"),
    ("trials-zero-attempts", ["trials", "--suite", str(SHORT_SUITE), "--attempts", "0", "--out", "{out}",
                              *BENCH], "--attempts: an integer >= 1"),
    ("trials-command-port-0", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH, "--command-port", "0"],
     "--command-port: a UDP port 1..65535, got 0"),
    ("trials-state-port-too-big", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH,
                                   "--state-port", "70000"], "--state-port: a UDP port 1..65535, got 70000"),
    ("trials-bad-base-port", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH, "--base-port", "99999"],
     "base_port 99999 out of range"),
    ("trials-bad-channel", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH, "--can-channel", "can0"],
     "unknown CAN channel spec 'can0'"),
    ("trials-emulator-arg-syntax", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH,
                                    "--emulator-arg", "iiwa"], "--emulator-arg 'iiwa': expected NAME=ARG"),
    ("trials-emulator-arg-name", ["trials", "--suite", str(SHORT_SUITE), "--out", "{out}", *BENCH,
                                  "--emulator-arg", "robot=--loss-pct=5"], "expected NAME=ARG with NAME one of"),
    ("trials-bad-profile", ["trials", "--emulator-profile", "turbo"], "argument --emulator-profile: invalid choice"),
    ("trials-bench-file-missing", ["trials", "--suite", str(SHORT_SUITE), "--bench-file", "{dir}/nope.toml",
                                   "--out", "{out}"], "bench file not found"),
    ("trials-bench-file-bad-channel", ["trials", "--suite", str(SHORT_SUITE), "--bench-file", "{bench_bad}",
                                       "--out", "{out}"], "crane.channel: unknown CAN channel spec 'vcan0'"),
    ("trials-robot-ip-not-an-ip", ["trials", "--suite", str(SHORT_SUITE), "--robot-ip", "kuka.local", "--pc-ip",
                                   "127.0.0.1", "--crane-channel", "virtual:x", "--out", "{out}"],
     "--robot-ip: expected an IPv4 address, got 'kuka.local'"),
    ("trials-robot-ip-v6", ["trials", "--suite", str(SHORT_SUITE), "--robot-ip", "::1", "--pc-ip",
                            "127.0.0.1", "--crane-channel", "virtual:x", "--out", "{out}"],
     "--robot-ip: expected an IPv4 address, got '::1'"),
    ("trials-mixed-channels", ["trials", "--suite", str(SHORT_SUITE), "--robot-ip", "127.0.0.2", "--can-channel",
                               "virtual:x", "--out", "{out}"], "--can-channel selects the emulated crane's bus"),
    ("trials-out-is-a-file", ["trials", "--suite", str(SHORT_SUITE), "--trial", "short", *BENCH, "--out", "{file}"],
     "File exists"),
    # analyze
    ("analyze-no-file", ["analyze"], "the following arguments are required: FILE.mcap"),
    ("analyze-missing", ["analyze", "{dir}/nope.mcap"], "recording not found"),
    ("analyze-directory", ["analyze", "{dir}"], "recording is not a file"),
    ("analyze-not-mcap", ["analyze", "{not_mcap}"], "not an MCAP file (no MCAP magic at the start)"),
    ("analyze-magic-only", ["analyze", "{magic_only}", "--no-report"], "no suite.toml attachment"),
    ("analyze-bad-suite", ["analyze", "{magic_only}", "--suite", "{suite_nan}", "--no-report"],
     "period_s: expected a number > 0"),
    ("analyze-three-files", ["analyze", "{not_mcap}", "{not_mcap}", "{not_mcap}"], "give one recording, or two"),
]


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rcbench", *argv], capture_output=True, text=True, timeout=120,
                          check=False)


def _emulators_of(bench: str) -> bool:
    """Whether any process of ``bench`` is running (pgrep exits 1 when nothing matches)."""
    return subprocess.run(["pgrep", "-f", "--", f"--bench {bench}"], capture_output=True, check=False).returncode != 1


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """Every case, run 4 at a time: case id -> (argv, its output folder, CompletedProcess)."""
    root = tmp_path_factory.mktemp("bad-cli")
    files = _files(root / "files")
    argvs = {}
    for case_id, argv, _ in CASES:
        out = root / "out" / case_id
        argvs[case_id] = ([a.format(out=out, **files) for a in argv], out)
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {case_id: pool.submit(_run, argv) for case_id, (argv, _) in argvs.items()}
        return {case_id: (*argvs[case_id], future.result()) for case_id, future in futures.items()}


@pytest.mark.parametrize("case_id, expected", [(c, e) for c, _, e in CASES], ids=[c for c, _, _ in CASES])
def test_bad_argument_is_one_clear_error_line_and_exit_code_2(ran, case_id, expected):
    argv, out, result = ran[case_id]
    stderr_lines = result.stderr.strip().splitlines()
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.returncode == 2, (argv, result.returncode, result.stderr[-1000:])
    error_lines = [line for line in stderr_lines if "error:" in line]
    assert len(error_lines) == 1 and error_lines[0] == stderr_lines[-1], result.stderr[-1000:]
    assert error_lines[0].startswith("rcbench"), error_lines[0]
    assert expected in error_lines[0], error_lines[0]
    if case_id.startswith(("trials-", "simulate-")):
        assert not out.exists()                              # failed before writing anything
    if case_id.startswith("trials-"):
        assert "starting emulators" not in result.stderr     # ... and before starting any emulator


def test_a_bad_suite_fails_before_any_emulator_starts(tmp_path):
    """The brief's case spelled out: `rcbench trials --suite bad.toml` on a fresh bench.  It returns an
    error naming the key, no emulator process of that bench ever ran, nothing was written."""
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT_SUITE.read_text().replace("[environment]", "[environment]\nrope_length_m = 0.5"))
    out = tmp_path / "run"
    result = _run(["trials", "--suite", str(bad), "--out", str(out), "--bench", "fuzz-cli-suite",
                   "--base-port", "17980", "--command-port", "37910", "--state-port", "37911",
                   "--can-channel", "udp_multicast:239.74.163.2:43791"])
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1] == \
        "rcbench trials: error: environment.rope_length_m: unknown key (allowed: K_e, mass_kg, rope_m)"
    assert not out.exists() and "starting emulators" not in result.stderr
    assert not _emulators_of("fuzz-cli-suite")


def test_an_emulator_that_rejects_its_pass_through_argument_ends_trials_cleanly(tmp_path):
    """A bad ``--emulator-arg`` can only be judged by the emulator itself: trials starts the emulators,
    the iiwa exits with its own error, and trials reports that (exit 2, no traceback), stops the others
    and leaves no emulator behind."""
    out = tmp_path / "run"
    result = _run(["trials", "--suite", str(SHORT_SUITE), "--out", str(out), "--bench", "fuzz-cli-child",
                   "--base-port", "17970", "--command-port", "37920", "--state-port", "37921",
                   "--can-channel", "udp_multicast:239.74.163.2:43792", "--emulator-arg", "iiwa=--profile=turbo"])
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
    assert "rcbench trials: error: emulator 'iiwa' exited with code 2 before coming up" in result.stderr
    assert "invalid choice: 'turbo'" in result.stderr            # the emulator's own message, quoted
    assert not (out / "trials.mcap").exists()
    assert not _emulators_of("fuzz-cli-child")
