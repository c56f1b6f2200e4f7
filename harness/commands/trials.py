"""``rcbench trials``: the acceptance trial suite (design.md §6).

With no arguments: start the plant, iiwa and crane emulators as separate processes on loopback, wait for
their liveliness tokens, run the suite's trials in real time with a progress display, stop the
emulators, and write ``runs/<timestamp>/`` with ``trials.mcap``, ``report.md`` (+ figures) and
``junit.xml``.  The verdicts are computed from the recording itself (the same code as ``rcbench
analyze``), so the two always agree.

A bench-health witness (``harness/live/witness.py``) records the platform's interference beside the trials.
An attempt whose bench conditions fail is INVALID and the trial is run again, up to ``--attempts`` (3)
attempts in all; the decision comes from the recording too (``analysis.attempt_result``, run in a
low-priority process while the robot holds).  Every attempt stays in the recording and the report.
Exit 0: every trial PASS; 1: a trial FAIL (or the run was interrupted); 3: a trial had no valid attempt;
2: a usage or configuration error.

Real hardware: ``--robot-ip/--pc-ip/--crane-channel`` (or ``--bench-file``) select the same code path
with no emulator; it refuses to run without ``--confirm-hardware`` and without the bench file's robot
model, flange, rated speeds and axis mapping, and prints what it will command.  ``--dry-run`` checks
the hardware sending nothing (``rcbench.harness.live.hardware``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from rcbench.harness.live.session import EMULATORS
from rcbench.protocols.backplane import DEFAULT_BASE_PORT, DEFAULT_BENCH, BackplaneConfig
from rcbench.protocols.iiwa import COMMAND_PORT, STATE_PORT

if TYPE_CHECKING:
    from rcbench.harness.live.hardware import HardwareSetup

DEFAULT_ATTEMPTS = 3         # an INVALID attempt is run again, up to 3 attempts per trial in all


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", type=Path, default=None, help="suite TOML (default: the shipped paper experiment)")
    parser.add_argument("--trial", action="append", default=None, metavar="NAME", help="run only this trial (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default runs/<timestamp>)")
    parser.add_argument("--emulator-profile", choices=("stock", "fast"), default="stock",
                        help="iiwa state period: stock 36 ms, fast 4 ms")
    parser.add_argument("--method", choices=("euler", "tustin"), default="euler", help="controller discretisation")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO / mlockall")
    parser.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                        help="serve every recorded channel to the Foxglove app on ws://127.0.0.1:PORT (8765)")
    parser.add_argument("--no-emulator-realtime", dest="emulator_realtime", action="store_false",
                        help="do not run the emulators' and the recorder writer's threads under SCHED_FIFO (by "
                             "default they do: the devices at 40, below the control loop -- they keep their timing "
                             "ahead of the recorder and the witness; measured: state jitter p99 0.6 ms instead of "
                             "6 ms --, the writer at 30 below them: its run-queue wait 24-26 ms/s instead of 63-98)")
    parser.add_argument("--attempts", type=int, default=DEFAULT_ATTEMPTS, metavar="N",
                        help="attempts per trial in all: an attempt whose bench conditions fail (INVALID) is run "
                             f"again until one is valid or N were run; every attempt is reported (default {DEFAULT_ATTEMPTS})")
    parser.add_argument("--no-figures", action="store_true",
                        help="write the report and JUnit without the PNG figures (2-3 s less per run)")
    parser.add_argument("--no-affinity", action="store_true",
                        help="do not pin the control thread to a CPU (every bench thread on every CPU)")
    parser.add_argument("--isolate-control-cpu", action="store_true",
                        help="the control thread's CPU runs nothing else of the bench (on 2 CPUs every other "
                             "bench thread then shares one: measured, their run-queue waits make most attempts "
                             "INVALID)")
    parser.add_argument("--no-pm-qos", action="store_true",
                        help="do not hold /dev/cpu_dma_latency at 0 us during the suite")
    parser.add_argument("--no-witness", action="store_true",
                        help="do not run the bench-health witness (its criteria are then n/a)")
    parser.add_argument("--no-canaries", action="store_true",
                        help="run the witness without its SCHED_FIFO 99 canary per CPU")
    emu = parser.add_argument_group("emulated bench (the default)")
    emu.add_argument("--bench", default=DEFAULT_BENCH, help="Zenoh bench name")
    emu.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="Zenoh base port")
    emu.add_argument("--command-port", type=int, default=COMMAND_PORT, help="iiwa command UDP port")
    emu.add_argument("--state-port", type=int, default=STATE_PORT, help="PC state UDP port")
    emu.add_argument("--can-channel", default=None, metavar="SPEC",
                     help="CAN channel of the emulated crane (default udp_multicast 239.74.163.2:43120)")
    emu.add_argument("--emulator-arg", action="append", default=[], metavar="NAME=ARG",
                     help="extra argument for one emulator, e.g. iiwa=--loss-pct=5 (repeatable)")
    hw = parser.add_argument_group("real hardware (starts no emulator)")
    hw.add_argument("--robot-ip", help="the iiwa controller's address")
    hw.add_argument("--pc-ip", help="this PC's address configured in the robot application")
    hw.add_argument("--crane-channel", help="python-can INTERFACE:CHANNEL of the crane PLC, e.g. socketcan:can0, "
                         "pcan:PCAN_USBBUS1, kvaser:0")
    hw.add_argument("--bench-file", type=Path, help="TOML bench file: addresses, robot model/flange/tool, CAN bitrate, "
                         "rated speeds, axis mapping (harness/benches/example_real.toml)")
    hw.add_argument("--confirm-hardware", action="store_true",
                    help="required to command real hardware: I have checked the limits and the workspace")
    hw.add_argument("--dry-run", action="store_true",
                    help="connect, read robot states and PLC status, run every check, print the checklist and "
                         "what would be commanded; send nothing")
    robot = parser.add_argument_group("robot kinematics (over the bench file's [robot])")
    robot.add_argument("--robot-model", default=None, help="iiwa14_r820 | iiwa7_r800 (default iiwa14_r820)")
    robot.add_argument("--flange", default=None, help="media flange: none | media_flange_electric | "
                       "media_flange_pneumatic | media_flange_io | media_flange_touch_pneumatic")
    robot.add_argument("--flange-offset-mm", type=float, default=None,
                       help="instead of --flange: the distance Sunrise's flange frame adds beyond the bare flange")


@dataclass
class Target:
    """Where the controllers' wires go."""

    emulated: bool
    robot_ip: str
    robot_port: int
    pc_ip: str
    pc_port: int
    crane_channel: str
    setup: HardwareSetup | None = None     # kinematics, crane parameters, what the bench file lacks


def _target(args) -> Target:
    from rcbench.harness.live.hardware import resolve
    from rcbench.protocols.canbus import DEFAULT_CHANNEL_SPEC

    hardware = any([args.robot_ip, args.pc_ip, args.crane_channel, args.bench_file])
    flags = (args.robot_model, args.flange, args.flange_offset_mm)
    if not hardware:
        return _checked(Target(True, "127.0.0.1", args.command_port, "127.0.0.1", args.state_port,
                               args.can_channel or DEFAULT_CHANNEL_SPEC, resolve(True, None, *flags)))
    if args.can_channel:
        raise ValueError("--can-channel selects the emulated crane's bus; for real hardware use --crane-channel")
    bench = None
    robot_ip, robot_port, pc_ip, pc_port, channel = args.robot_ip, args.command_port, args.pc_ip, args.state_port, args.crane_channel
    if args.bench_file:
        from rcbench.harness.verdict.suite import load_bench

        bench = load_bench(args.bench_file)
        robot_ip, robot_port = robot_ip or bench.robot_ip, bench.robot_port
        pc_ip, pc_port = pc_ip or bench.pc_ip, bench.pc_port
        channel = channel or bench.crane_channel
    missing = [flag for flag, v in (("--robot-ip", robot_ip), ("--pc-ip", pc_ip), ("--crane-channel", channel)) if not v]
    if missing:
        raise ValueError(f"real hardware needs {', '.join(missing)} (or a --bench-file)")
    return _checked(Target(False, robot_ip, robot_port, pc_ip, pc_port, channel, resolve(False, bench, *flags)))


def _checked(target: Target) -> Target:
    """``target`` if its addresses, ports and CAN channel spec are usable; else ``ValueError`` naming the
    flag, so a typo is reported before anything is started."""
    from rcbench.protocols.canbus import parse_channel_spec
    from rcbench.validate import check_ipv4

    for flag, ip in (("--robot-ip", target.robot_ip), ("--pc-ip", target.pc_ip)):
        check_ipv4(flag, ip)
    for flag, port in (("--command-port", target.robot_port), ("--state-port", target.pc_port)):
        if not 1 <= port <= 65535:
            raise ValueError(f"{flag}: a UDP port 1..65535, got {port}")
    parse_channel_spec(target.crane_channel)
    return target


def _emulator_args(args, target: Target) -> dict[str, list[str]]:
    extra: dict[str, list[str]] = {
        "iiwa": ["--bind", target.robot_ip, "--command-port", str(target.robot_port), "--pc-address", target.pc_ip,
                 "--state-port", str(target.pc_port), "--profile", args.emulator_profile],
        "crane": ["--channel", target.crane_channel],
        "plant": [],
    }
    for item in args.emulator_arg:
        name, sep, arg = item.partition("=")
        if not sep or name not in extra:
            raise ValueError(f"--emulator-arg {item!r}: expected NAME=ARG with NAME one of {EMULATORS}")
        extra[name].append(arg)
    return extra


def _print_plan(console, suite, target: Target, trials) -> None:
    sup = suite.supervisor
    console.print("[bold]Real hardware: what will be commanded[/bold]")
    console.print(f"  robot {target.robot_ip}:{target.robot_port} (absolute flange poses, 48-byte UDP, every "
                  f"{suite.period_s * 1e3:g} ms); state accepted only from {target.robot_ip} on {target.pc_ip}:{target.pc_port}")
    console.print(f"  crane PLC on {target.crane_channel} (speed reference, cyclic {suite.crane_command_period_s * 1e3:g} ms)")
    from rich.markup import escape

    for line in target.setup.describe():
        console.print(f"  {escape(line)}", highlight=False)
    console.print(f"  start x {suite.start_x_m:g} m; travel window [{sup.x_min_m:g}, {sup.x_max_m:g}] m; |F| <= "
                  f"{sup.max_force_N:g} N; robot <= {sup.max_robot_speed_mps:g} m/s; crane <= {sup.max_crane_speed_mps:g} m/s")
    for t in trials:
        p = t.trapezoid
        console.print(f"  trial {t.name}: v_peak {p.v_peak_mps:g} m/s, ramps {p.ramp_up_s:g}/{p.ramp_down_s:g} s, "
                      f"cruise {p.cruise_s:g} s, desired travel {p.distance_m:.3f} m, duration {p.duration_s:g} s")


class RichProgress:
    """The progress display (updated from the control loop's slack, see runtime)."""

    def __init__(self, console, total_trials: int) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(TextColumn("{task.description:<16}"), BarColumn(), TextColumn("{task.fields[info]}"),
                                 TimeRemainingColumn(), console=console, auto_refresh=False, transient=False)
        self.task = None
        self.current = None
        self.total_trials = total_trials

    def __enter__(self):
        self.progress.start()
        return self

    def __exit__(self, *exc):
        self.progress.stop()

    def update(self, phase: str, t_s: float, duration_s: float, info: str) -> None:
        if phase != self.current:
            if self.task is not None:
                self.progress.update(self.task, completed=self.progress.tasks[self.task].total)
            self.task = self.progress.add_task(phase, total=duration_s, info="")
            self.current = phase
        self.progress.update(self.task, completed=min(t_s, duration_s), info=info)
        self.progress.refresh()


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from rcbench.harness.verdict.suite import load_suite

    console = Console(stderr=True)
    # Every argument is checked before anything is started or written.
    suite = load_suite(args.suite)
    try:
        trials = [suite.trial(name) for name in args.trial] if args.trial else list(suite.trials)
    except KeyError as exc:
        raise ValueError(f"--trial: {exc.args[0]}") from None
    if args.attempts < 1:
        raise ValueError(f"--attempts: an integer >= 1, got {args.attempts}")
    target = _target(args)
    if target.emulated:
        BackplaneConfig(args.bench, args.base_port)     # bench name, base port
        _emulator_args(args, target)                    # --emulator-arg NAME=ARG syntax
    if args.dry_run and target.emulated:
        raise ValueError("--dry-run checks real hardware: give --robot-ip/--pc-ip/--crane-channel or --bench-file")
    if args.dry_run:
        from rcbench.harness.live.hardware import dry_run

        passed = dry_run(console, (target.robot_ip, target.robot_port), (target.pc_ip, target.pc_port),
                         target.crane_channel, target.setup)
        _print_plan(console, suite, target, trials)
        console.print("dry run: nothing was sent" + ("" if passed else "; fix the failed checks first"))
        return 0 if passed else 1
    if not target.emulated:
        _print_plan(console, suite, target, trials)
        if not args.confirm_hardware:
            console.print("[red]refusing to command real hardware without --confirm-hardware[/red]")
            return 2
        if target.setup.missing:
            console.print("refusing to command real hardware: the bench file lacks\n  "
                          + "\n  ".join(target.setup.missing), markup=False, highlight=False)
            return 2
    out = args.out or Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    from rcbench.emulators.launcher import EmulatorStartError

    try:
        return run_suite(suite, trials, target, args, out, console)
    except EmulatorStartError as exc:      # e.g. a bad --emulator-arg: the emulator's own message
        print(f"rcbench trials: error: {exc}", file=sys.stderr)
        return 2


def run_suite(suite, trials, target: Target, args, out: Path, console) -> int:
    """The suite on a :class:`SuiteBench`: connect, reach the start pose, the trials; then the verdict from
    the recording.  Ctrl-C or SIGTERM stops the robot and the crane safely before the bench is released."""
    from rcbench.harness.live.session import SuiteBench

    t_start = time.monotonic()
    outcomes: list = []
    bench = SuiteBench(suite, trials, target, args, _emulator_args(args, target), out, console)
    try:
        with bench:
            _run_trials(bench, trials, args, console, outcomes)
    except KeyboardInterrupt:        # while the bench started or stopped: nothing to stop safely yet / any more
        _print_interrupted(console, bench)
    wall_s = time.monotonic() - t_start
    for o in outcomes:
        console.print(f"trial {o.name} attempt {o.extra.get('attempt', 1)}: "
                      f"{'completed' if o.completed else 'STOPPED: ' + o.reason} "
                      f"({o.cycles} cycles, {o.overruns} overruns, {o.late_wakeups} late wake-ups)")
    if bench.recorder is None or any(f.startswith("the recorder") for f in bench.release_failures):
        return 1                   # no file, or one its writer could not finish: nothing to judge
    # the trials' own real time: every attempt that ran (a re-run of an invalid attempt is trial time too)
    trial_time_s = sum(o.duration_s for o in outcomes) if outcomes else sum(t.trapezoid.duration_s for t in trials)
    return report(out, console, wall_s, trial_time_s, bench.realtime, interrupted=bench.stop_signal is not None,
                  figures_on=not args.no_figures)


def _run_trials(bench, trials, args, console, outcomes: list) -> None:
    """Connect, the start pose, every trial's attempts, the orderly end -- or, interrupted, the safe stop."""
    from rcbench.harness.live.runtime import ControlRuntime
    from rcbench.harness.live.scheduler import GcPause
    from rcbench.harness.live.session import START_TRIES, reach_start, run_attempts

    runtime = None
    try:
        # No pause longer than the PLC watchdog (3 command periods) between phases: the collector stays
        # off for the whole suite (collected and frozen before it).
        with RichProgress(console, len(trials)) as progress, GcPause():
            runtime = ControlRuntime(bench.suite, bench.iiwa, bench.crane, bench.recorder, dead_emulators=bench.dead,
                                     align_plant=bench.align, progress=progress, method=args.method)
            runtime.connect(timeout_s=10.0)
            start = reach_start(runtime, START_TRIES, bench.dead, console)
            if not start.completed:
                # A supervisor stop before the first trial (fault, lost wire): never start a trial from a
                # pose it was not planned for, with a crane that was just disabled.
                console.print(f"[red]could not reach the start pose: {start.reason}; no trial run[/red]")
            else:
                run_attempts(runtime, trials, args.attempts, bench.recording_path, console, bench.dead, outcomes,
                             bench.judge, before_attempt=bench.place)
            runtime.safe_stop()          # the orderly end: robot holds, crane zeroed then disabled
    except KeyboardInterrupt:
        bench.defer_signals()      # a second Ctrl-C must not cut the safe stop short
        _print_interrupted(console, bench)
        bench.recorder.event("warning", "suite interrupted by the operator")
        if runtime is not None:
            runtime.safe_stop()


def _print_interrupted(console, bench) -> None:
    name = signal.Signals(bench.stop_signal or signal.SIGINT).name
    console.print(f"[yellow]interrupted ({name}); stopping safely[/yellow]")


def report(out: Path, console, wall_s: float, trial_time_s: float, realtime: dict, interrupted: bool,
           figures_on: bool = True) -> int:
    from rcbench.harness.verdict.analysis import analyze, read_for_analysis
    from rcbench.harness.commands.analyze import print_tables
    from rcbench.harness.verdict.report import write_report

    recording = read_for_analysis(out / "trials.mcap")
    result = analyze(recording)
    write_report(result, recording, out, figures_on=figures_on)
    print_tables(result, out / "trials.mcap")
    console.print(f"suite wall time {wall_s:.1f} s for {trial_time_s:.1f} s of trials "
                  f"(overhead {wall_s - trial_time_s:.1f} s); realtime: {realtime}")
    console.print(f"wrote {out / 'trials.mcap'}, {out / 'report.md'}, {out / 'junit.xml'}")
    return 1 if interrupted else result.exit_code()
