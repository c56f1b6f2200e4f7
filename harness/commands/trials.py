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
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from rcbench.protocols.backplane import DEFAULT_BASE_PORT, DEFAULT_BENCH, BackplaneConfig
from rcbench.protocols.iiwa import COMMAND_PORT, STATE_PORT

if TYPE_CHECKING:
    from rcbench.harness.live.hardware import HardwareSetup

EMULATORS = ("plant", "iiwa", "crane")
CONTROL_RT_PRIORITY = 50     # the control loop ...
EMULATOR_RT_PRIORITY = 40    # ... above the emulated devices' loops, which are above everything else
DEFAULT_ATTEMPTS = 3         # an INVALID attempt is run again, up to 3 attempts per trial in all
ATTEMPT_JUDGE_TIMEOUT_S = 60.0
START_TRIES = 3              # a move to the start pose stopped by the supervisor is tried again, 3 tries in all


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
                        help="do not run the emulators' threads under SCHED_FIFO (by default they do, below the "
                             "control loop: the devices keep their timing ahead of the "
                             "recorder and the witness; measured: state jitter p99 0.6 ms instead of 6 ms)")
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
    from rcbench.emulators.launcher import EmulatorSet
    from rcbench.harness.live.crane_client import CraneClient
    from rcbench.harness.live.iiwa_client import IiwaClient
    from rcbench.harness.recording.recorder import Recorder, default_attachments, default_metadata
    from rcbench.harness.live.runtime import ControlRuntime
    from rcbench.harness.live.placement import CpuPlacement, PmQos
    from rcbench.harness.live.scheduler import GcPause, disable_realtime, enable_realtime
    from rcbench.harness.live.witness import Witness

    t_start = time.monotonic()
    backplane = BackplaneConfig(args.bench, args.base_port) if target.emulated else None
    emulators = None
    session = None
    stop_requested = {"signal": None}

    def on_signal(signum, _frame):
        stop_requested["signal"] = signum
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    recorder = runtime = iiwa = crane = witness = judge = None
    outcomes = []
    realtime: dict[str, str] = {}
    placement = None if args.no_affinity else CpuPlacement(isolate=args.isolate_control_cpu)
    pm_qos = PmQos()

    def bench_pids() -> list[int]:
        procs = [*(emulators.processes.values() if emulators else ()), witness and witness.proc, judge and judge.proc]
        return [os.getpid(), *(p.pid for p in procs if p is not None), *([recorder.writer_pid] if recorder else [])]

    def place() -> None:
        """Control thread (this one) on its CPU, every other bench thread elsewhere (again at each attempt:
        a thread started meanwhile inherits its starter's CPU)."""
        if placement is not None:
            realtime["affinity"] = placement.place(threading.get_native_id(), bench_pids())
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
                       "emulator_profile": args.emulator_profile if target.emulated else "n/a",
                       "robot_kinematics": target.setup.kinematics.describe(), "crane_robot_x": str(target.setup.robot_x)},
        })
        recorder = Recorder(out / "trials.mcap", backplane, metadata, default_attachments(suite.source_text),
                            live_port=args.live)
        recorder.start()
        setup = target.setup
        iiwa = IiwaClient((target.robot_ip, target.robot_port), (target.pc_ip, target.pc_port),
                          kinematics=setup.kinematics)
        crane = CraneClient(target.crane_channel, setup.rated_speeds, bitrate=setup.crane_bitrate,
                            bus_options=setup.crane_bus_options, robot_x=setup.robot_x)

        def dead() -> tuple[str, ...]:
            if emulators is None:
                return ()
            return tuple(n for n, ok in emulators.alive().items() if not ok)

        def align() -> None:
            if align_pub is not None:
                align_pub.put(json.dumps({"align": True}))   # no wait: the trial starts with a rest

        if args.attempts > 1:
            judge = AttemptJudge()
        if not args.no_witness:
            # before the control thread goes SCHED_FIFO: the witness is an ordinary process (its canaries
            # raise themselves to SCHED_FIFO 99)
            # the control thread (this one) apart from the harness's other threads (its Zenoh I/O)
            control = threading.get_native_id()
            pids = {"control": f"{os.getpid()}/{control}", "harness-io": f"{os.getpid()}/-{control}",
                    "recorder": recorder.writer_pid}
            if emulators is not None:
                pids.update({name: proc.pid for name, proc in emulators.processes.items()})
            witness = Witness(recorder, pids, canaries=not args.no_canaries)
            recorder.event("info", "bench witness: " + witness.start())
        if not args.no_realtime:
            realtime.update(enable_realtime(CONTROL_RT_PRIORITY))
        realtime["affinity"] = "off (--no-affinity)"
        place()
        realtime["pm_qos"] = "off (--no-pm-qos)" if args.no_pm_qos else pm_qos.acquire()
        if emulators is not None:
            realtime.update({f"emulator {k}": v for k, v in emulators.realtime.items()})
        recorder.event("info", "realtime: " + "; ".join(f"{k}: {v}" for k, v in realtime.items()))
        # No pause longer than the PLC watchdog (3 command periods) between phases: the collector stays
        # off for the whole suite (collected and frozen before it).
        with RichProgress(console, len(trials)) as progress, GcPause():
            runtime = ControlRuntime(suite, iiwa, crane, recorder, dead_emulators=dead, align_plant=align,
                                     progress=progress, method=args.method)
            runtime.connect(timeout_s=10.0)
            start = reach_start(runtime, START_TRIES, dead, console)
            if not start.completed:
                # A supervisor stop before the first trial (fault, lost wire): never start a trial from a
                # pose it was not planned for, with a crane that was just disabled.
                console.print(f"[red]could not reach the start pose: {start.reason}; no trial run[/red]")
            else:
                run_attempts(runtime, trials, args.attempts, out / "trials.mcap", console, dead, outcomes, judge,
                             before_attempt=place)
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
        pm_qos.release()
        if placement is not None:
            placement.release([os.getpid()])
        if recorder is not None and realtime:
            try:
                recorder.add_metadata("realtime", realtime)     # what was obtained, in the file
            except (RuntimeError, OSError):
                pass                                             # (the recorder never started)
        if witness is not None:
            witness.stop()               # before the recorder: it holds a write end of the recorder's pipe
        if judge is not None:
            judge.close()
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
        console.print(f"trial {o.name} attempt {o.extra.get('attempt', 1)}: "
                      f"{'completed' if o.completed else 'STOPPED: ' + o.reason} "
                      f"({o.cycles} cycles, {o.overruns} overruns, {o.late_wakeups} late wake-ups)")
    if recorder is None:
        return 1
    # the trials' own real time: every attempt that ran (a re-run of an invalid attempt is trial time too)
    trial_time_s = sum(o.duration_s for o in outcomes) if outcomes else sum(t.trapezoid.duration_s for t in trials)
    return report(out, console, wall_s, trial_time_s, realtime, interrupted=stop_requested["signal"] is not None,
                  figures_on=not args.no_figures)


def run_attempts(runtime, trials, max_attempts: int, mcap: Path, console, dead, outcomes: list,
                 judge: "AttemptJudge | None", before_attempt=lambda: None) -> None:
    """Each trial until an attempt is valid (PASS or FAIL) or ``max_attempts`` were run; between attempts
    the robot holds while the recording judges the attempt."""
    suite = runtime.suite

    def back_to_start(after: str) -> bool:
        hold = runtime.hold(suite.supervisor.settle_s, f"settle after {after}")
        back = reach_start(runtime, START_TRIES, dead, console) if hold.completed else hold
        if not back.completed:
            console.print(f"[red]could not return to the start pose: {back.reason}[/red]")
        return back.completed

    for i, spec in enumerate(trials):
        for attempt in range(1, max_attempts + 1):
            before_attempt()
            outcome = runtime.run_trial(spec, attempt)
            outcomes.append(outcome)
            if not outcome.completed:
                console.print(f"[red]trial {spec.name} attempt {attempt} stopped by the supervisor: "
                              f"{outcome.reason}[/red]")
                if dead():
                    return           # (the next phase re-enables the crane: ControlRuntime.run_phase)
            if attempt == max_attempts or judge is None:
                break
            status, why = judge.judge(runtime, mcap, spec.name, attempt)
            if status == "unknown":
                # stopped (or no answer) while judging: the attempt is in the recording all the same, so
                # it is judged again from the start pose -- an invalid attempt must not lose its re-run
                console.print(f"[yellow]trial {spec.name} attempt {attempt} not judged ({why}); "
                              f"judging it again from the start pose[/yellow]")
                if not back_to_start(f"an unjudged {spec.name} attempt"):
                    return
                status, why = judge.judge(runtime, mcap, spec.name, attempt)
            console.print(f"trial {spec.name} attempt {attempt}: {status}" + (f" — {why}" if why else ""))
            if status != "INVALID":
                break
            if not back_to_start(spec.name):
                return
        if i == len(trials) - 1 or not back_to_start(spec.name):
            return


def reach_start(runtime, tries: int, dead, console):
    """The move to the start pose, tried again (up to ``tries`` in all) after a supervisor stop: the crane
    re-enabled, a settle, another move.  Every stop stays in the recording and in the verdict: the analysis
    judges it the controllers' failure unless the bench witness saw interference before it."""
    start = runtime.move_to_start()
    for attempt in range(2, tries + 1):
        if start.completed or dead():
            break
        console.print(f"[yellow]move to start stopped: {start.reason}; the crane re-enabled, trying again "
                      f"({attempt} of {tries}; the stop stays in the verdict)[/yellow]")
        hold = runtime.hold(runtime.suite.supervisor.settle_s, "settle after a stop")   # (re-enables the crane)
        start = runtime.move_to_start() if hold.completed else hold
    return start


class AttemptJudge:
    """A low-priority process (``python -m rcbench.harness.verdict.analysis --serve``, started before the suite)
    that judges an attempt from the recording while the robot holds and the crane is fed: the same
    analysis as the final verdict, nothing forked from the real-time process mid-run."""

    def __init__(self) -> None:
        self._abandoned: list = []          # killed mid-suite, not yet reaped
        self._start()

    def _start(self) -> None:
        import subprocess

        self._abandoned = [p for p in self._abandoned if p.poll() is None]      # (poll reaps the dead)

        self.proc = subprocess.Popen([sys.executable, "-m", "rcbench.harness.verdict.analysis", "--serve"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def judge(self, runtime, mcap: Path, trial: str, attempt: int) -> tuple[str, str]:
        """(status, why); ("unknown", why) if it could not be judged."""
        import select

        if self.proc.stdin.closed or self.proc.poll() is not None:
            self._start()          # abandoned after a stop or a timeout while judging (or it ended): a new one
        try:
            self.proc.stdin.write(f"{mcap}\t{trial}\t{attempt}\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError) as exc:     # (ValueError: its pipe closed)
            self.abandon()
            return "unknown", f"the judge could not be asked: {exc}"
        answered = lambda: bool(select.select([self.proc.stdout], [], [], 0)[0])   # noqa: E731
        hold = runtime.hold(ATTEMPT_JUDGE_TIMEOUT_S, f"judging {trial} attempt {attempt}", until=answered)
        if not answered():
            self.abandon()
            return "unknown", f"stopped while judging: {hold.reason}" if not hold.completed else "no answer in time"
        body = json.loads(self.proc.stdout.readline() or '{"error": "the judge ended"}')
        if "error" in body:
            return "unknown", f"the attempt could not be judged: {body['error']}"
        return body["status"], "; ".join(body["invalid_reasons"] or body["failures"])

    def abandon(self) -> None:
        """Kill the judge without waiting for it: mid-suite the control thread must be back in its loop
        within a PLC watchdog period, and a process's exit takes as long as its scheduler gives it.
        Reaped by :meth:`close` (or when the next one is started)."""
        if self.proc.poll() is None:
            self.proc.kill()
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except (BrokenPipeError, OSError):
                pass
        self._abandoned.append(self.proc)

    def close(self) -> None:
        """At the end of the suite: the judge (and every abandoned one) killed and reaped."""
        self.abandon()
        for proc in self._abandoned:
            proc.wait()
        self._abandoned.clear()


def report(out: Path, console, wall_s: float, trial_time_s: float, realtime: dict, interrupted: bool,
           figures_on: bool = True) -> int:
    from rcbench.harness.verdict.analysis import analyze, load_recording
    from rcbench.harness.commands.analyze import print_tables
    from rcbench.harness.verdict.report import write_report

    recording = load_recording(out / "trials.mcap")
    result = analyze(recording)
    write_report(result, recording, out, figures_on=figures_on)
    print_tables(result, out / "trials.mcap")
    console.print(f"suite wall time {wall_s:.1f} s for {trial_time_s:.1f} s of trials "
                  f"(overhead {wall_s - trial_time_s:.1f} s); realtime: {realtime}")
    console.print(f"wrote {out / 'trials.mcap'}, {out / 'report.md'}, {out / 'junit.xml'}")
    return 1 if interrupted else result.exit_code()
