"""``rcbench trials``: the acceptance trial suite (SPEC 7).

With no arguments: start the plant, iiwa and crane emulators as separate processes on loopback, wait for
their liveliness tokens, run the suite's trials in real time with a progress display, stop the
emulators, and write ``runs/<timestamp>/`` with ``trials.mcap``, ``report.md`` (+ figures) and
``junit.xml``.  The verdicts are computed from the recording itself (the same code as ``rcbench
analyze``), so the two always agree.  Exit 0 only if every criterion of every trial passes.

Real hardware: ``--robot-ip/--pc-ip/--crane-channel`` (or ``--bench-file``) select the same code path
with no emulator; it refuses to run without ``--confirm-hardware`` and prints what it will command.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from rcbench.protocols.backplane import DEFAULT_BASE_PORT, DEFAULT_BENCH, BackplaneConfig
from rcbench.protocols.iiwa import COMMAND_PORT, STATE_PORT

EMULATORS = ("plant", "iiwa", "crane")
CONTROL_RT_PRIORITY = 50     # the control loop ...
EMULATOR_RT_PRIORITY = 40    # ... above the emulated devices' loops, which are above everything else


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", type=Path, default=None, help="suite TOML (default: the shipped paper experiment)")
    parser.add_argument("--trial", action="append", default=None, metavar="NAME", help="run only this trial (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default runs/<timestamp>)")
    parser.add_argument("--emulator-profile", choices=("stock", "fast"), default="stock",
                        help="iiwa state period: stock 36 ms, fast 4 ms")
    parser.add_argument("--method", choices=("euler", "tustin"), default="euler", help="controller discretisation")
    parser.add_argument("--no-realtime", action="store_true", help="do not ask for SCHED_FIFO / mlockall")
    parser.add_argument("--emulator-realtime", action="store_true",
                        help="also run the emulators' device loops under SCHED_FIFO (below the control loop): "
                             "steadier device timing under load, but here it made the control loop's own "
                             "wake-ups late at times, so it is off by default")
    parser.add_argument("--stall-retries", type=int, default=1, metavar="N",
                        help="run a trial again (at most N times) when the platform stalled its loop for at least "
                             "--stall-threshold-ms; every attempt is recorded and reported (default 1)")
    parser.add_argument("--stall-threshold-ms", type=float, default=10.0,
                        help="platform stall that makes a trial's result unrepresentative (default 10 ms)")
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
    hw.add_argument("--crane-channel", help="python-can channel spec of the crane PLC, e.g. socketcan:can0")
    hw.add_argument("--bench-file", type=Path, help="TOML bench file with the addresses (harness/benches/)")
    hw.add_argument("--confirm-hardware", action="store_true",
                    help="required to command real hardware: I have checked the limits and the workspace")


@dataclass
class Target:
    """Where the controllers' wires go."""

    emulated: bool
    robot_ip: str
    robot_port: int
    pc_ip: str
    pc_port: int
    crane_channel: str
    rated_speeds: dict | None = None


def _target(args) -> Target:
    from rcbench.protocols.canbus import DEFAULT_CHANNEL_SPEC

    hardware = any([args.robot_ip, args.pc_ip, args.crane_channel, args.bench_file])
    if not hardware:
        return _checked(Target(True, "127.0.0.1", args.command_port, "127.0.0.1", args.state_port,
                               args.can_channel or DEFAULT_CHANNEL_SPEC))
    if args.can_channel:
        raise ValueError("--can-channel selects the emulated crane's bus; for real hardware use --crane-channel")
    rated = None
    robot_ip, robot_port, pc_ip, pc_port, channel = args.robot_ip, args.command_port, args.pc_ip, args.state_port, args.crane_channel
    if args.bench_file:
        from rcbench.harness.suite import load_bench

        bench = load_bench(args.bench_file)
        robot_ip, robot_port = robot_ip or bench.robot_ip, bench.robot_port
        pc_ip, pc_port = pc_ip or bench.pc_ip, bench.pc_port
        channel = channel or bench.crane_channel
        rated = bench.rated_speed_mps
    missing = [flag for flag, v in (("--robot-ip", robot_ip), ("--pc-ip", pc_ip), ("--crane-channel", channel)) if not v]
    if missing:
        raise ValueError(f"real hardware needs {', '.join(missing)} (or a --bench-file)")
    return _checked(Target(False, robot_ip, robot_port, pc_ip, pc_port, channel, rated))


def _checked(target: Target) -> Target:
    """``target`` if its addresses, ports and CAN channel spec are usable; else ``ValueError`` naming the
    flag, so a typo is reported before anything is started."""
    import ipaddress

    from rcbench.protocols.canbus import parse_channel_spec

    for flag, ip in (("--robot-ip", target.robot_ip), ("--pc-ip", target.pc_ip)):
        try:
            ipaddress.ip_address(ip)
        except ValueError:
            raise ValueError(f"{flag}: not an IP address: {ip!r}") from None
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

    from rcbench.harness.suite import load_suite

    console = Console(stderr=True)
    # Every argument is checked before anything is started or written.
    suite = load_suite(args.suite)
    try:
        trials = [suite.trial(name) for name in args.trial] if args.trial else list(suite.trials)
    except KeyError as exc:
        raise ValueError(f"--trial: {exc.args[0]}") from None
    if args.stall_retries < 0:
        raise ValueError(f"--stall-retries: an integer >= 0, got {args.stall_retries}")
    if not (math.isfinite(args.stall_threshold_ms) and args.stall_threshold_ms > 0):
        raise ValueError(f"--stall-threshold-ms: a finite number > 0, got {args.stall_threshold_ms}")
    target = _target(args)
    if target.emulated:
        BackplaneConfig(args.bench, args.base_port)     # bench name, base port
        _emulator_args(args, target)                    # --emulator-arg NAME=ARG syntax
    if not target.emulated:
        _print_plan(console, suite, target, trials)
        if not args.confirm_hardware:
            console.print("[red]refusing to command real hardware without --confirm-hardware[/red]")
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
    from rcbench.emulators.launcher import EmulatorSet
    from rcbench.harness.crane_client import CraneClient
    from rcbench.harness.iiwa_client import IiwaClient
    from rcbench.harness.recorder import Recorder, default_attachments, default_metadata
    from rcbench.harness.runtime import ControlRuntime
    from rcbench.harness.scheduler import GcPause, disable_realtime, enable_realtime

    t_start = time.monotonic()
    backplane = BackplaneConfig(args.bench, args.base_port) if target.emulated else None
    emulators = None
    session = None
    stop_requested = {"signal": None}

    def on_signal(signum, _frame):
        stop_requested["signal"] = signum
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    recorder = runtime = iiwa = crane = None
    outcomes = []
    realtime: dict[str, str] = {}
    try:
        if target.emulated:
            console.print(f"starting emulators {', '.join(EMULATORS)} on bench {backplane.bench!r} (loopback)")
            emulators = EmulatorSet(backplane, EMULATORS, _emulator_args(args, target), log_dir=out / "emulator-logs",
                                    realtime_priority=EMULATOR_RT_PRIORITY if args.emulator_realtime else None)
            emulators.start(timeout_s=30.0)
            console.print(f"emulators alive after {time.monotonic() - t_start:.1f} s")
            from rcbench.protocols.backplane import open_session

            session = open_session(backplane, "harness")
        align_pub = session.declare_publisher(backplane.keys.control("plant")) if session else None
        metadata = default_metadata({
            "suite": {"name": suite.name, "period_s": suite.period_s, "trials": ",".join(t.name for t in trials)},
            "target": {"emulated": target.emulated, "robot": f"{target.robot_ip}:{target.robot_port}",
                       "pc": f"{target.pc_ip}:{target.pc_port}", "crane_channel": target.crane_channel,
                       "emulator_profile": args.emulator_profile if target.emulated else "n/a"},
        })
        recorder = Recorder(out / "trials.mcap", backplane, metadata, default_attachments(suite.source_text))
        recorder.start()
        iiwa = IiwaClient((target.robot_ip, target.robot_port), (target.pc_ip, target.pc_port))
        if target.rated_speeds:
            from rcbench.protocols.crane import RatedSpeeds

            crane = CraneClient(target.crane_channel, RatedSpeeds(**target.rated_speeds))
        else:
            crane = CraneClient(target.crane_channel)

        def dead() -> tuple[str, ...]:
            if emulators is None:
                return ()
            return tuple(n for n, ok in emulators.alive().items() if not ok)

        def align() -> None:
            if align_pub is not None:
                align_pub.put(json.dumps({"align": True}))   # no wait: the trial starts with a rest

        if not args.no_realtime:
            realtime = enable_realtime(CONTROL_RT_PRIORITY)
        if emulators is not None:
            realtime.update({f"emulator {k}": v for k, v in emulators.realtime.items()})
        recorder.event("info", "realtime: " + "; ".join(f"{k}: {v}" for k, v in realtime.items()))
        # No pause longer than the PLC watchdog (3 command periods) between phases: the collector stays
        # off for the whole suite (collected and frozen before it).
        with RichProgress(console, len(trials)) as progress, GcPause():
            runtime = ControlRuntime(suite, iiwa, crane, recorder, dead_emulators=dead, align_plant=align,
                                     progress=progress, method=args.method)
            runtime.connect(timeout_s=10.0)
            start = runtime.move_to_start()
            if not start.completed:
                # A supervisor stop before the first trial (fault, lost wire): never start a trial from a
                # pose it was not planned for, with a crane that was just disabled.
                console.print(f"[red]could not reach the start pose: {start.reason}; no trial run[/red]")
            def back_to_start(after: str) -> bool:
                hold = runtime.hold(suite.supervisor.settle_s, f"settle after {after}")
                back = runtime.move_to_start() if hold.completed else hold
                if not back.completed:
                    console.print(f"[red]could not return to the start pose: {back.reason}[/red]")
                return back.completed

            for i, spec in enumerate(trials if start.completed else []):
                for attempt in range(args.stall_retries + 1):
                    may_retry = attempt < args.stall_retries
                    outcome = runtime.run_trial(spec, args.stall_threshold_ms if may_retry else None)
                    outcomes.append(outcome)
                    if "superseded" not in outcome.extra:
                        break
                    console.print(f"[yellow]trial {spec.name}: {outcome.extra['superseded']}[/yellow]")
                    if not back_to_start(spec.name):
                        break          # no judged attempt: the analysis reports the trial as not run
                if not outcome.completed:
                    console.print(f"[red]trial {spec.name} stopped by the supervisor: {outcome.reason}[/red]")
                    if dead():
                        break
                    runtime.reenable_crane()
                if i == len(trials) - 1 or not back_to_start(spec.name):
                    break
            runtime.safe_stop()          # the orderly end: robot holds, crane zeroed then disabled
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted ({signal.Signals(stop_requested['signal'] or signal.SIGINT).name}); "
                      f"stopping safely[/yellow]")
        if recorder is not None:
            recorder.event("warning", "suite interrupted by the operator")
        if runtime is not None:
            runtime.safe_stop()
    finally:
        disable_realtime()
        for client in (iiwa, crane):
            if client is not None:
                client.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
        if recorder is not None:
            recorder.close()
        if session is not None:
            session.close()
        if emulators is not None:
            emulators.stop()
    wall_s = time.monotonic() - t_start
    for o in outcomes:
        console.print(f"trial {o.name}: {'completed' if o.completed else 'STOPPED: ' + o.reason} "
                      f"({o.cycles} cycles, {o.late_wakeups} late wake-ups)")
    if recorder is None:
        return 1
    # the trials' own real time: every attempt that ran (a re-run after a stall is trial time too)
    trial_time_s = sum(o.duration_s for o in outcomes) if outcomes else sum(t.trapezoid.duration_s for t in trials)
    return report(out, console, wall_s, trial_time_s, realtime, interrupted=stop_requested["signal"] is not None)


def report(out: Path, console, wall_s: float, trial_time_s: float, realtime: dict, interrupted: bool) -> int:
    from rcbench.harness.analysis import analyze, load_recording
    from rcbench.harness.analyze_cmd import print_tables
    from rcbench.harness.report import write_report

    recording = load_recording(out / "trials.mcap")
    result = analyze(recording)
    write_report(result, recording, out)
    print_tables(result, out / "trials.mcap")
    console.print(f"suite wall time {wall_s:.1f} s for {trial_time_s:.1f} s of trials "
                  f"(overhead {wall_s - trial_time_s:.1f} s); realtime: {realtime}")
    console.print(f"wrote {out / 'trials.mcap'}, {out / 'report.md'}, {out / 'junit.xml'}")
    return 0 if result.passed and not interrupted else 1
