"""``rcbench emulate iiwa|crane|world|all``: start emulators as separate processes and supervise them.

``world`` (alias ``plant``, its backplane name) is the emulated world: the arm's motion, the payload and
the crane's drives in one loop; ``iiwa`` and ``crane`` are the devices' protocol processes.

Each emulator runs as its own OS process, ``python -m rcbench.emulators.<name> --bench B --base-port P
[extra flags]``.  :class:`EmulatorSet` is the reusable part (the trial runner uses it too): it spawns
the processes, waits for each one's liveliness token ``rcbench/<bench>/alive/<name>`` (declared by
the emulator once every socket is open), reports which one did not come up together with the tail
of its stderr log, and stops them (SIGTERM, then SIGKILL after a grace period).

The command line forwards only ``--bench``/``--base-port``/``--router``, the fault flags (to every
emulator; the ones that do not apply are ignored there), ``--profile`` (iiwa) and ``--channel``
(crane); anything else goes through ``--iiwa-args``, ``--crane-args``, ``--plant-args`` (one
shell-quoted string each), so the launcher does not depend on the emulators' own flags.

Children run in their own session (a Ctrl-C reaches only the launcher, which forwards it once) and,
on Linux, get SIGTERM if the process that started them dies, so no emulator outlives its harness.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import importlib.util
import math
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from rcbench.emulators.base import process_main
from rcbench.emulators.faults import add_fault_arguments, faults_from_args
from rcbench.protocols.canbus import parse_channel_spec
from rcbench.protocols.backplane import (
    DEFAULT_BASE_PORT, DEFAULT_BENCH, EMULATOR_ALIASES as ALIASES, EMULATOR_NAMES, BackplaneConfig, open_session,
)

MODULE_PREFIX = "rcbench.emulators."
STDERR_TAIL_CHARS = 2000
STOP_GRACE_S = 10.0   # after a forwarded SIGINT/SIGTERM, how long the children get before SIGKILL


class EmulatorStartError(RuntimeError):
    """An emulator did not come up; the message names it and quotes its stderr tail."""


def _die_with_parent() -> None:   # pragma: no cover - runs in the child between fork and exec
    """Linux: deliver SIGTERM to this child when its parent dies (PR_SET_PDEATHSIG)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


def stop_processes(procs: Iterable[subprocess.Popen | None], timeout_s: float = 5.0,
                   signum: int = signal.SIGTERM) -> None:
    """Ask every running process to stop (``signum``) and reap it; SIGKILL those still running after
    ``timeout_s`` (one deadline for all).  ``None`` entries are skipped."""
    procs = [p for p in procs if p is not None]
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signum)
    deadline = time.monotonic() + timeout_s
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def make_threads_realtime(pid: int, priority: int) -> str:
    """SCHED_FIFO ``priority`` for every thread process ``pid`` has now (threads it starts later inherit
    it); what was obtained, for the recording's ``realtime`` metadata."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    try:
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:
                continue                          # the thread ended meanwhile
        return f"SCHED_FIFO {priority} ({len(tids)} threads)"
    except (PermissionError, OSError, AttributeError) as exc:
        return f"SCHED_OTHER ({exc.__class__.__name__})"


class EmulatorSet:
    """A set of emulator processes on one bench.

    ``extra_args_by_name``: emulator name -> extra command-line arguments (after ``--bench`` and
    ``--base-port``).  ``log_dir``: where each child's stdout+stderr go (``<name>.log``); a fresh
    temporary directory if not given.  ``die_with_parent`` (Linux): the children get SIGTERM when
    the *thread* that called :meth:`start` ends (PR_SET_PDEATHSIG semantics) — call ``start`` from
    the thread that lives as long as the emulators should, or pass False.
    """

    def __init__(self, backplane: BackplaneConfig, names: Iterable[str],
                 extra_args_by_name: dict[str, list[str]] | None = None,
                 log_dir: str | Path | None = None, python: str = sys.executable,
                 module_prefix: str = MODULE_PREFIX, die_with_parent: bool = True,
                 realtime_priority: int | None = None) -> None:
        self.backplane = backplane
        self.names = list(dict.fromkeys(names))
        if not self.names:
            raise ValueError("no emulator to start")
        self.extra_args_by_name = {k: list(v) for k, v in (extra_args_by_name or {}).items()}
        unknown = sorted(set(self.extra_args_by_name) - set(self.names))
        if unknown:
            raise ValueError(f"extra arguments given for emulator(s) not started: {unknown}")
        self.log_dir = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="rcbench-emulators-"))
        self.python = python
        self.module_prefix = module_prefix
        self.die_with_parent = die_with_parent and sys.platform.startswith("linux")
        self.realtime_priority = realtime_priority
        self.realtime: dict[str, str] = {}
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}
        self._session = None
        self._token_sub = None
        self._alive: dict[str, bool] = {name: False for name in self.names}

    # --- lifecycle ----------------------------------------------------------------------------
    def command(self, name: str) -> list[str]:
        args = [self.python, "-m", self.module_prefix + name, "--bench", self.backplane.bench,
                "--base-port", str(self.backplane.base_port)]
        if self.backplane.router:
            args += ["--router", self.backplane.router]
        return args + self.extra_args_by_name.get(name, [])

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def start(self, timeout_s: float = 15.0) -> None:
        """Spawn every emulator and wait until all are alive; on failure stop them all and raise."""
        import zenoh

        if self.processes:
            raise RuntimeError("EmulatorSet already started")
        for name in self.names:
            if importlib.util.find_spec(self.module_prefix + name) is None:
                raise EmulatorStartError(f"emulator {name!r}: no module {self.module_prefix + name}")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._session = open_session(self.backplane, None)
        self._token_sub = self._session.liveliness().declare_subscriber(
            self.backplane.keys.alive_all, zenoh.handlers.FifoChannel(256), history=True)
        try:
            for name in self.names:
                log = self.log_path(name).open("ab")
                self._logs[name] = log
                self.processes[name] = subprocess.Popen(
                    self.command(name), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    start_new_session=True,
                    preexec_fn=_die_with_parent if self.die_with_parent else None)
            self._wait_alive(timeout_s)
            if self.realtime_priority is not None:
                self._make_realtime(self.realtime_priority)
        except BaseException:
            self.stop()
            raise

    def _wait_alive(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            alive = self.alive()
            if all(alive.values()):
                return
            for name, proc in self.processes.items():
                if proc.poll() is not None and not alive[name]:
                    raise EmulatorStartError(
                        f"emulator {name!r} exited with code {proc.returncode} before coming up; "
                        f"log {self.log_path(name)}:\n{self.log_tail(name)}")
            if time.monotonic() >= deadline:
                missing = [n for n, ok in alive.items() if not ok]
                tails = "\n".join(f"--- {n} ({self.log_path(n)}):\n{self.log_tail(n)}" for n in missing)
                raise EmulatorStartError(
                    f"emulator(s) {missing} not alive after {timeout_s:g} s on bench "
                    f"{self.backplane.bench!r}:\n{tails}")
            time.sleep(0.05)

    def _make_realtime(self, priority: int) -> None:
        """SCHED_FIFO for every thread of each emulator (its device loop and its Zenoh I/O), like the real
        devices' real-time controllers; below the harness's control loop, above the recorder and the
        witness.  Where not permitted, they stay as they are."""
        for name, proc in self.processes.items():
            self.realtime[name] = make_threads_realtime(proc.pid, priority)

    def alive(self) -> dict[str, bool]:
        """Emulator name -> its liveliness token is currently declared."""
        import zenoh

        if self._token_sub is not None:
            prefix = self.backplane.keys.alive("")
            while (sample := self._token_sub.try_recv()) is not None:
                name = str(sample.key_expr)[len(prefix):]
                if name in self._alive:
                    self._alive[name] = sample.kind == zenoh.SampleKind.PUT
        return dict(self._alive)

    def exit_codes(self) -> dict[str, int | None]:
        """Emulator name -> exit code, ``None`` while running."""
        return {name: proc.poll() for name, proc in self.processes.items()}

    def pid(self, name: str) -> int:
        return self.processes[name].pid

    def send_signal(self, signum: int, names: Iterable[str] | None = None) -> None:
        """Send ``signum`` to the (running) emulators named, default all."""
        for name in (self.names if names is None else names):
            proc = self.processes.get(name)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signum)

    def kill(self, name: str) -> int:
        """SIGKILL one emulator (fault tests: the harness must cope) and reap it."""
        proc = self.processes[name]
        if proc.poll() is None:
            proc.kill()
        return proc.wait()

    def stop(self, timeout_s: float = 5.0, signum: int = signal.SIGTERM) -> dict[str, int | None]:
        """Ask every emulator to stop (``signum``), SIGKILL those still running after ``timeout_s``."""
        stop_processes(self.processes.values(), timeout_s, signum)
        codes = self.exit_codes()
        for log in self._logs.values():
            log.close()
        self._logs.clear()
        if self._token_sub is not None:
            self._token_sub.undeclare()
            self._token_sub = None
        if self._session is not None:
            self._session.close()
            self._session = None
        return codes

    def log_tail(self, name: str, chars: int = STDERR_TAIL_CHARS) -> str:
        try:
            log = self._logs.get(name)
            if log is not None:
                log.flush()
            data = self.log_path(name).read_bytes()
        except OSError:
            return "(no log)"
        return data[-chars:].decode("utf-8", errors="replace").rstrip() or "(empty log)"

    def __enter__(self) -> "EmulatorSet":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


# --- command line ------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("emulators", nargs="+", choices=[*EMULATOR_NAMES, *ALIASES, "all"], metavar="EMULATOR",
                        help=f"which to start: {', '.join(EMULATOR_NAMES)} or all ("
                             + ", ".join(f"{a} = {n}" for a, n in ALIASES.items()) + ")")
    parser.add_argument("--bench", default=DEFAULT_BENCH, help="bench name (Zenoh key prefix)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, help="backplane base port")
    parser.add_argument("--router", default=None, help="zenohd endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--timeout-s", type=float, default=15.0, help="how long to wait for each to come up")
    parser.add_argument("--log-dir", type=Path, default=None,
                        help="where each emulator's log goes (default: a new temporary directory)")
    parser.add_argument("--profile", choices=("stock", "fast"), default=None,
                        help="iiwa: robot application profile (stock: state every 36 ms, the default; fast: 4 ms)")
    parser.add_argument("--channel", default=None, help="crane: python-can channel spec")
    for name in EMULATOR_NAMES:
        parser.add_argument(f"--{name}-args", default="", metavar="ARGS",
                            help=f"extra arguments for the {name} emulator, one shell-quoted string "
                                 f"(a single flag needs the = form: --{name}-args=--flag)")
    add_fault_arguments(parser)


def _fault_flag_args(args: argparse.Namespace) -> list[str]:
    """The fault flags that were given, as command-line arguments for the children."""
    faults_from_args(args)   # validate here: one clear error instead of one per child
    probe = argparse.ArgumentParser(add_help=False)
    add_fault_arguments(probe)
    out: list[str] = []
    for action in probe._actions:
        value = getattr(args, action.dest, None)
        if not action.dest.startswith("fault_") or value is None:
            continue
        if action.nargs == 0:           # store_const switches (--estop, --freeze)
            out.append(action.option_strings[0])
        else:
            out += [action.option_strings[0], repr(value)]
    return out


def extra_args_from_cli(args: argparse.Namespace, names: list[str]) -> dict[str, list[str]]:
    faults = _fault_flag_args(args)
    extra: dict[str, list[str]] = {}
    for name in names:
        try:
            own = shlex.split(getattr(args, f"{name}_args", "") or "")
        except ValueError as exc:
            raise ValueError(f"--{name}-args: {exc}") from None
        if name == "iiwa" and args.profile:
            own = ["--profile", args.profile, *own]
        if name == "crane" and args.channel:
            own = ["--channel", args.channel, *own]
        extra[name] = [*faults, *own]
    return extra


def _supervise(emulators: "EmulatorSet", stop_signal: list[int]) -> None:
    """Until every emulator has exited: forward the first stop signal once, kill after the grace period
    (or a second signal), and print each exit as it happens."""
    reported: set[str] = set()
    forwarded_at: float | None = None
    while True:
        if stop_signal and forwarded_at is None:
            emulators.send_signal(stop_signal[0])    # forward once; the children shut down cleanly
            forwarded_at = time.monotonic()
        elif forwarded_at is not None and (len(stop_signal) > 1 or
                                           time.monotonic() - forwarded_at > STOP_GRACE_S):
            print("emulators did not stop in time (or second signal): killing", file=sys.stderr)
            emulators.stop(timeout_s=0.0)
        codes = emulators.exit_codes()
        for name, code in codes.items():
            if code is not None and name not in reported:
                reported.add(name)
                print(f"{name}: exited with code {code}", flush=True)
        if all(code is not None for code in codes.values()):
            break
        time.sleep(0.1)


def run(args: argparse.Namespace,
        observe: Callable[[BackplaneConfig], contextlib.AbstractContextManager] | None = None) -> int:
    """Start the emulators, supervise them until they exit.  ``observe(backplane)``: a context entered
    once every emulator is alive and left when they have exited (the harness's recorder for
    ``rcbench emulate --live``: the emulators never import the harness)."""
    if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise ValueError(f"--timeout-s: a finite number > 0 s, got {args.timeout_s}")
    if args.channel is not None:
        parse_channel_spec(args.channel)      # one clear error here rather than the crane's, after its start
    names = list(EMULATOR_NAMES) if "all" in args.emulators else \
        list(dict.fromkeys(ALIASES.get(n, n) for n in args.emulators))
    backplane = BackplaneConfig(bench=args.bench, base_port=args.base_port, router=args.router)
    emulators = EmulatorSet(backplane, names, extra_args_from_cli(args, names), log_dir=args.log_dir)

    stop_signal: list[int] = []

    def on_signal(signum, _frame):
        stop_signal.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            emulators.start(args.timeout_s)
        except EmulatorStartError as exc:
            print(f"rcbench emulate: error: {exc}", file=sys.stderr)
            return 1
        for name in names:
            print(f"{name}: alive (pid {emulators.pid(name)}, bench {backplane.bench}, "
                  f"log {emulators.log_path(name)})", flush=True)
        with observe(backplane) if observe is not None else contextlib.nullcontext():
            _supervise(emulators, stop_signal)
        codes = emulators.stop()
        return max((abs(c) for c in codes.values() if c is not None), default=0)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        emulators.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rcbench emulate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return process_main(argv, parser, run, "rcbench emulate", errors=(ValueError,), logs=False)


if __name__ == "__main__":
    raise SystemExit(main())
