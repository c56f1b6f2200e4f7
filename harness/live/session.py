"""One suite run on the bench: the session that holds everything a run needs, and its trial loop.

:class:`SuiteBench` is a context manager: entering it starts, in order, the emulators (when the target
is emulated) and the harness's backplane session, the recorder, the device clients, the attempt judge,
the bench witness and the control thread's real-time conditions (SCHED_FIFO, its own CPU, PM QoS);
leaving it -- normally, on an error or on the operator's Ctrl-C / SIGTERM -- releases them in reverse,
the recorder closed after everything that writes to it, and what real-time conditions were obtained
written into the recording's metadata.  SIGINT and SIGTERM become ``KeyboardInterrupt`` while the
session is open, so the caller's handler can stop the robot and crane safely; from then on (and while the
session is released) a further one is only remembered, so nothing cuts the safe stop or the release
short.  After the release the previous handlers are back: another Ctrl-C then ends the report.

:func:`run_attempts` is the trial loop: each trial until an attempt is valid (PASS or FAIL) or the
attempts are spent, judged between attempts from the recording by :class:`AttemptJudge` while the robot
holds; :func:`reach_start` the move to the start pose with its retries.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from rcbench.protocols.backplane import BackplaneConfig

log = logging.getLogger("rcbench.harness.live.session")

EMULATORS = ("plant", "iiwa", "crane")
CONTROL_RT_PRIORITY = 50     # the control loop ...
EMULATOR_RT_PRIORITY = 40    # ... above the emulated devices' loops ...
RECORDER_RT_PRIORITY = 30    # ... above the recorder's writer ...
WITNESS_RT_PRIORITY = 20     # ... above the witness's sampler, which is above everything else (its canaries: 99)
ATTEMPT_JUDGE_TIMEOUT_S = 60.0
START_TRIES = 3              # a move to the start pose stopped by the supervisor is tried again, 3 tries in all


class SuiteBench:
    """Everything one suite run holds (see the module's docstring); ``with SuiteBench(...) as bench:``.

    ``args`` are ``rcbench trials``' parsed arguments (bench name and port, live port, attempts, and the
    ``--no-*`` switches of the witness and the real-time conditions); ``emulator_args`` each emulator's
    extra command line."""

    def __init__(self, suite, trials, target, args, emulator_args: dict[str, list[str]], out: Path, console) -> None:
        from rcbench.harness.live.placement import CpuPlacement, PmQos

        self.suite, self.trials, self.target, self.args = suite, trials, target, args
        self.emulator_args, self.out, self.console = emulator_args, out, console
        self.backplane = BackplaneConfig(args.bench, args.base_port) if target.emulated else None
        self.emulators = self.session = self.align_pub = None
        self.recorder = self.iiwa = self.crane = self.witness = self.judge = None
        #: what real-time conditions were obtained (or why not), for the console and the recording
        self.realtime: dict[str, str] = {}
        self.placement = None if args.no_affinity else CpuPlacement(isolate=args.isolate_control_cpu)
        self.pm_qos = PmQos()
        self.stop_signal: int | None = None          # the signal that interrupted the run, if any
        self.release_failures: list[str] = []        # what could not be released at the end (logged)
        self._previous_handlers: dict = {}

    @property
    def recording_path(self) -> Path:
        return self.out / "trials.mcap"

    # --- what the trial loop asks of the bench ---------------------------------------------------
    def dead(self) -> tuple[str, ...]:
        """The emulators that are no longer alive (none on real hardware)."""
        if self.emulators is None:
            return ()
        return tuple(n for n, ok in self.emulators.alive().items() if not ok)

    def align(self) -> None:
        """Ask the emulated world to bring the payload into contact (no wait: a trial starts with a rest)."""
        if self.align_pub is not None:
            self.align_pub.put(json.dumps({"align": True}))

    def place(self) -> None:
        """Control thread (the caller) on its CPU, every other bench thread elsewhere -- again at each
        attempt: a thread started meanwhile inherits its starter's CPU."""
        if self.placement is not None:
            self.realtime["affinity"] = self.placement.place(threading.get_native_id(), self._bench_pids())

    def _bench_pids(self) -> list[int]:
        procs = [*(self.emulators.processes.values() if self.emulators else ()),
                 self.witness and self.witness.proc, self.judge and self.judge.proc]
        return [os.getpid(), *(p.pid for p in procs if p is not None),
                *([self.recorder.writer_pid] if self.recorder else [])]

    # --- lifecycle ---------------------------------------------------------------------------------
    def __enter__(self) -> "SuiteBench":
        self._previous_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self._start()
        except BaseException:
            self.__exit__(*sys.exc_info())
            raise
        return self

    def _on_signal(self, signum, _frame) -> None:
        self.stop_signal = signum
        raise KeyboardInterrupt

    def _start(self) -> None:
        from rcbench.harness.live.crane_client import CraneClient
        from rcbench.harness.live.iiwa_client import IiwaClient
        from rcbench.harness.live.scheduler import enable_realtime
        from rcbench.harness.recording.recorder import Recorder, default_attachments, default_metadata

        suite, target, args, console = self.suite, self.target, self.args, self.console
        t_start = time.monotonic()
        if target.emulated:
            from rcbench.emulators.launcher import EmulatorSet
            from rcbench.protocols.backplane import open_session

            console.print(f"starting emulators {', '.join(EMULATORS)} on bench {self.backplane.bench!r} (loopback)")
            self.emulators = EmulatorSet(self.backplane, EMULATORS, self.emulator_args,
                                         log_dir=self.out / "emulator-logs",
                                         realtime_priority=EMULATOR_RT_PRIORITY if args.emulator_realtime else None)
            self.emulators.start(timeout_s=30.0)
            console.print(f"emulators alive after {time.monotonic() - t_start:.1f} s")
            self.session = open_session(self.backplane, "harness")
            self.align_pub = self.session.declare_publisher(self.backplane.keys.control("plant"))
        metadata = default_metadata({
            "suite": {"name": suite.name, "period_s": suite.period_s, "trials": ",".join(t.name for t in self.trials)},
            "target": {"emulated": target.emulated, "robot": f"{target.robot_ip}:{target.robot_port}",
                       "pc": f"{target.pc_ip}:{target.pc_port}", "crane_channel": target.crane_channel,
                       "emulator_profile": args.emulator_profile if target.emulated else "n/a",
                       "robot_kinematics": target.setup.kinematics.describe(), "crane_robot_x": str(target.setup.robot_x)},
        })
        self.recorder = Recorder(self.recording_path, self.backplane, metadata,
                                 default_attachments(suite.source_text), live_port=args.live,
                                 rope_m=suite.environment.rope_m)
        self.recorder.start()
        if target.emulated and args.emulator_realtime:
            # below the devices, above the bench's ordinary processes: as SCHED_OTHER its bursts (a batch
            # every 20 ms) waited 63-98 ms/s on the run queue behind the FIFO devices and the witness
            from rcbench.emulators.launcher import make_threads_realtime

            self.realtime["recorder"] = make_threads_realtime(self.recorder.writer_pid, RECORDER_RT_PRIORITY)
        setup = target.setup
        self.iiwa = IiwaClient((target.robot_ip, target.robot_port), (target.pc_ip, target.pc_port),
                               kinematics=setup.kinematics)
        self.crane = CraneClient(target.crane_channel, setup.rated_speeds, bitrate=setup.crane_bitrate,
                                 bus_options=setup.crane_bus_options, robot_x=setup.robot_x)
        if args.attempts > 1:
            self.judge = AttemptJudge()
        if not args.no_witness:
            from rcbench.harness.live.witness import Witness

            # started before the control thread goes SCHED_FIFO (its canaries raise themselves to
            # SCHED_FIFO 99); the control thread (this one) apart from the harness's other threads (its
            # Zenoh I/O)
            control = threading.get_native_id()
            pids = {"control": f"{os.getpid()}/{control}", "harness-io": f"{os.getpid()}/-{control}",
                    "recorder": self.recorder.writer_pid}
            if self.emulators is not None:
                pids.update({name: proc.pid for name, proc in self.emulators.processes.items()})
            self.witness = Witness(self.recorder, pids, canaries=not args.no_canaries)
            self.recorder.event("info", "bench witness: " + self.witness.start())
            if not args.no_realtime and args.emulator_realtime:
                # as SCHED_OTHER its 100 samples a second waited 18-23 ms/s on the run queue behind every
                # real-time thread of the bench (~100 us each); it uses 3 % of a core.  Below the devices:
                # with --no-emulator-realtime it stays ordinary, as they do
                from rcbench.emulators.launcher import make_threads_realtime

                self.realtime["witness"] = make_threads_realtime(self.witness.proc.pid, WITNESS_RT_PRIORITY)
        if not args.no_realtime:
            self.realtime.update(enable_realtime(CONTROL_RT_PRIORITY))
        self.realtime["affinity"] = "off (--no-affinity)"
        self.place()
        self.realtime["pm_qos"] = "off (--no-pm-qos)" if args.no_pm_qos else self.pm_qos.acquire()
        if self.emulators is not None:
            self.realtime.update({f"emulator {k}": v for k, v in self.emulators.realtime.items()})
        self.recorder.event("info", "realtime: " + "; ".join(f"{k}: {v}" for k, v in self.realtime.items()))

    def __exit__(self, exc_type, exc, tb) -> None:
        """Release everything, in order, whatever happens meanwhile: a further Ctrl-C or SIGTERM is only
        remembered (the release is bounded: each step has its own deadline), a step that fails is logged
        and the next one runs -- a recorder left open or emulators left running are worse than either."""
        self.defer_signals()
        if exc_type is KeyboardInterrupt and self.recorder is not None:
            self._release("the interruption event", lambda: self.recorder.event(
                "warning", "suite interrupted by the operator"))
        from rcbench.harness.live.scheduler import disable_realtime

        self._release("real-time priority", disable_realtime)
        self._release("PM QoS", self.pm_qos.release)
        if self.placement is not None:
            self._release("CPU placement", lambda: self.placement.release([os.getpid()]))
        if self.recorder is not None and self.realtime:
            # what was obtained, in the file ((RuntimeError, OSError): the recorder never started)
            self._release("the realtime metadata", lambda: self.recorder.add_metadata("realtime", self.realtime),
                          quiet=(RuntimeError, OSError))
        if self.witness is not None:     # before the recorder: it holds a write end of the recorder's pipe
            self._release("the witness", self.witness.stop)
        if self.judge is not None:
            self._release("the attempt judge", self.judge.close)
        for client in (self.iiwa, self.crane):
            if client is not None:
                self._release(type(client).__name__, client.close)
        if self.recorder is not None:
            self._release("the recorder", self.recorder.close)
        if self.session is not None:
            self._release("the backplane session", self.session.close)
        if self.emulators is not None:
            self._release("the emulators", self.emulators.stop)
        for s, handler in self._previous_handlers.items():
            signal.signal(s, handler)
        self._previous_handlers = {}

    def defer_signals(self) -> None:
        """From now on a Ctrl-C or SIGTERM is only remembered: what runs next (the safe stop, the release)
        must not be cut short by the operator pressing Ctrl-C again."""
        for s in self._previous_handlers:
            signal.signal(s, self._remember_signal)

    def _remember_signal(self, signum, _frame) -> None:
        self.stop_signal = self.stop_signal or signum

    def _release(self, what: str, step, quiet: tuple = ()) -> None:
        try:
            step()
        except quiet:
            pass
        except Exception as exc:         # noqa: BLE001 -- the next release must run
            log.warning("releasing %s failed: %s", what, exc)
            self.release_failures.append(f"{what}: {exc}")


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


