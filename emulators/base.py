"""What every emulator process shares: backplane session, liveliness, live faults, events, lifecycle.

An emulator is a :class:`Emulator` subclass that owns its explicit state and implements
:meth:`Emulator.setup`, :meth:`Emulator.tick` and :meth:`Emulator.status`.  :meth:`Emulator.run` is the
process's main loop, **event-driven**: it sleeps in ``select`` on the emulator's input file descriptors
(:meth:`Emulator.wait_fds`: the UDP socket, the CAN bus) until one is readable or the emulator's next
deadline (:meth:`Emulator.next_deadline_ns`: a cyclic frame, a timeout, a fault-delayed frame, the
world's next integration) or the status deadline is due, then calls ``tick(now_ns)``, which drains its
input *before* it judges its own timeouts.  No fixed-rate poll.  Live fault updates from Zenoh are read
on every wake (at least every :data:`STATUS_PERIOD_S`), a status JSON a few times a second, and a clean
shutdown on SIGINT/SIGTERM.  ``freeze`` keeps the process and its liveliness token alive but stops
ticking, like a hung device.
"""

from __future__ import annotations

import json
import logging
import os
import random
import select
import signal
import sys
import time
from abc import ABC, abstractmethod
from typing import Any, Callable

from rcbench.protocols.backplane import TELEMETRY_BATCH_S, BackplaneConfig, SampleBatch, open_session
from rcbench.emulators.faults import FaultSettings

STATUS_PERIOD_S = 0.2
#: Truth telemetry (the emulator's internal state, for the recording) at 250 Hz at most: a 1 kHz truth
#: stream per emulator would cost the recorder and the backplane more CPU than the 2-core bench can spare.
TRUTH_PERIOD_S = 0.004


#: Rejection messages quote the offending value; a hostile payload must not make a megabyte log line.
MAX_MESSAGE_CHARS = 300


def clip(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} chars)"


def decode_json_object(payload: bytes, what: str) -> dict[str, Any]:
    """The JSON object in ``payload`` (a fault update, an operator command); ``ValueError`` for
    anything else: not UTF-8, not JSON, nested too deeply for the parser, not an object."""
    try:
        value = json.loads(payload)
    except RecursionError:
        raise ValueError(f"{what}: JSON nested too deeply") from None
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a JSON object, got {type(value).__name__}")
    return value


def process_main(argv: list[str] | None, parser, run: Callable[[Any], int], name: str,
                 errors: tuple[type[BaseException], ...] = (ValueError, OSError), logs: bool = True) -> int:
    """The ``main`` of an emulator process or an emulator command: parse ``argv``, log to stderr (``logs``;
    ``-v``: debug), run; an expected error -- a bad configuration, a port or a CAN channel that cannot be
    opened -- is one line naming ``name`` and exit 2, never a traceback."""
    if logs:
        parser.add_argument("-v", "--verbose", action="store_true", help="log debug output")
    args = parser.parse_args(argv)
    if logs:
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                            format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    try:
        return run(args)
    except errors as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        return 2


class Emulator(ABC):
    #: the emulator's name: its backplane role, key prefix and liveliness token name
    name: str = "emulator"

    def __init__(self, backplane: BackplaneConfig, faults: FaultSettings | None = None,
                 tick_s: float = 0.001, seed: int | None = None) -> None:
        if not (0.0 < tick_s <= 0.1):
            raise ValueError(f"{self.name}: tick_s must be in (0, 0.1] s, got {tick_s}")
        self.backplane = backplane
        self.keys = backplane.keys
        self.faults = faults or FaultSettings()
        self.tick_s = tick_s
        # A fixed seed replays one loss/noise pattern in every run (Random(0) drops 7 % of its first 1000
        # draws at a 5 % loss): by default each run draws its own, published in the status to replay it.
        self.seed = seed if seed is not None else random.SystemRandom().randrange(2 ** 32)
        self.rng = random.Random(self.seed)
        self.log = logging.getLogger(f"rcbench.emulators.{self.name}")
        self.session = None
        self._token = None
        self._fault_sub = None
        self._events_pub = None
        self._status_pub = None
        self._stop_requested = False
        self._exit_code = 0
        self.ticks = 0
        self.late_ticks = 0
        self.rejected_fault_updates = 0     # fault-key payloads that were not a valid update
        self._next_truth_ns = 0
        self._batches: list[SampleBatch] = []
        #: the deadline the loop last slept for (None before the first sleep): a tick this far past it
        #: was delayed by a pause of the process (SIGSTOP, the host), not by its own schedule
        self.wake_deadline_ns: int | None = None

    # --- to implement ---------------------------------------------------------------------------
    @abstractmethod
    def setup(self) -> None:
        """Open sockets/buses and declare publishers and subscribers (``self.session`` is open)."""

    @abstractmethod
    def tick(self, now_ns: int) -> None:
        """Advance the emulator to ``now_ns`` (monotonic); called every ``tick_s`` unless frozen."""

    @abstractmethod
    def status(self) -> dict[str, Any]:
        """Counters and state for the status JSON."""

    def teardown(self) -> None:
        """Close what :meth:`setup` opened."""

    def on_faults_changed(self, old: FaultSettings, new: FaultSettings) -> None:
        """Hook for emulators that react to a fault edge (e.g. e-stop)."""

    # --- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        self.session = open_session(self.backplane, self.name)
        import zenoh

        self._fault_sub = self.session.declare_subscriber(self.keys.fault(self.name), zenoh.handlers.FifoChannel(64))
        self._events_pub = self.session.declare_publisher(self.keys.events(self.name))
        self._status_pub = self.session.declare_publisher(self.keys.status(self.name))
        self.setup()
        # The token last: a harness that sees it may rely on every socket and publisher being ready.
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        self.event("info", f"{self.name} emulator up", faults=self.faults.active, seed=self.seed)

    def close(self) -> None:
        try:
            for batch in self._batches:
                batch.flush()
            self.teardown()
        finally:
            if self._token is not None:
                self._token.undeclare()
                self._token = None
            if self.session is not None:
                self.session.close()
                self.session = None

    def request_stop(self, exit_code: int = 0, reason: str = "") -> None:
        if reason:
            self.event("warning" if exit_code else "info", reason)
        self._exit_code = exit_code
        self._stop_requested = True

    def install_signal_handlers(self) -> None:
        def handler(signum, _frame):
            self.request_stop(0, f"{self.name}: {signal.Signals(signum).name} received, shutting down")

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def wait_fds(self) -> list[int]:
        """File descriptors whose readability wakes the loop (default none: deadlines only)."""
        return []

    def next_deadline_ns(self, now_ns: int) -> int:
        """When the loop must call :meth:`tick` next even if no input arrives (monotonic ns).
        Default: one ``tick_s`` after ``now_ns`` (a fixed tick, for emulators without deadlines)."""
        return now_ns + int(self.tick_s * 1e9)

    def run(self, duration_s: float | None = None) -> int:
        """Open, loop until stopped (or ``duration_s``), close.  Returns the process exit code.

        With ``RCBENCH_PROFILE_DIR`` set, the loop runs under cProfile and leaves ``<name>.prof`` there
        (where the loop thread's CPU time goes; ``python -m pstats``)."""
        profile_dir = os.environ.get("RCBENCH_PROFILE_DIR")
        if not profile_dir:
            return self._run(duration_s)
        import cProfile

        profiler = cProfile.Profile(time.thread_time_ns, 1e-9)    # CPU time: waiting in select() costs none
        try:
            return profiler.runcall(self._run, duration_s)
        finally:
            profiler.dump_stats(os.path.join(profile_dir, f"{self.name}.prof"))

    def _run(self, duration_s: float | None) -> int:
        self.open()
        try:
            start_ns = time.monotonic_ns()
            next_status = start_ns
            end_ns = None if duration_s is None else start_ns + int(duration_s * 1e9)
            while not self._stop_requested:
                now = time.monotonic_ns()
                if end_ns is not None and now >= end_ns:
                    break
                self._poll_faults()
                if not self.faults.freeze:
                    self.tick(now)
                    self.ticks += 1
                for batch in self._batches:
                    batch.flush_due(now)
                if now >= next_status:
                    next_status = now + int(STATUS_PERIOD_S * 1e9)
                    self._publish_status(now)
                self._wait(now, next_status, end_ns)
        finally:
            self.event("info", f"{self.name} emulator stopping", **self.status())
            self.close()
        return self._exit_code

    def _wait(self, now_ns: int, next_status_ns: int, end_ns: int | None) -> None:
        """Sleep until an input fd is readable or the next deadline (a frozen emulator: status only)."""
        frozen = self.faults.freeze
        deadline = next_status_ns if frozen else min(next_status_ns, self.next_deadline_ns(now_ns))
        for batch in self._batches:
            due = batch.next_due_ns()
            if due is not None and due < deadline:
                deadline = due
        if end_ns is not None:
            deadline = min(deadline, end_ns)
        # how late the next wake is (a pause of this process); a tick that ran past its deadline is not one
        self.wake_deadline_ns = max(deadline, time.monotonic_ns())
        fds = [] if frozen else self.wait_fds()
        timeout_s = max(0.0, (deadline - time.monotonic_ns()) / 1e9)
        if fds:
            select.select(fds, [], [], timeout_s)
        elif timeout_s > 0.0:
            time.sleep(timeout_s)

    # --- services for subclasses ----------------------------------------------------------------
    def batch(self, publisher, period_s: float = TELEMETRY_BATCH_S) -> SampleBatch:
        """A :class:`SampleBatch` on ``publisher``, flushed by the loop when due and at close."""
        batch = SampleBatch(publisher, period_s)
        self._batches.append(batch)
        return batch

    def truth_due(self, now_ns: int) -> bool:
        """True once every :data:`TRUTH_PERIOD_S`: when to publish the truth telemetry."""
        if now_ns < self._next_truth_ns:
            return False
        self._next_truth_ns = max(self._next_truth_ns + int(TRUTH_PERIOD_S * 1e9), now_ns)
        return True

    def event(self, level: str, message: str, **fields: Any) -> None:
        """A log line to stderr and to the backplane (the recorder stores these as foxglove.Log)."""
        getattr(self.log, "warning" if level == "warning" else "error" if level == "error" else "info")(
            "%s %s", message, json.dumps(fields) if fields else "")
        if self._events_pub is not None:
            payload = {"t_ns": time.monotonic_ns(), "level": level, "emulator": self.name, "message": message}
            payload.update(fields)
            self._events_pub.put(json.dumps(payload, default=str))

    def _poll_faults(self) -> None:
        while True:
            sample = self._fault_sub.try_recv()
            if sample is None:
                return
            try:
                new = self.faults.updated(decode_json_object(bytes(sample.payload.to_bytes()), "fault update"))
            except (ValueError, TypeError) as exc:
                self.rejected_fault_updates += 1
                self.event("warning", f"rejected fault update: {clip(str(exc))}")
                continue
            old, self.faults = self.faults, new
            self.event("info", "faults changed", faults=new.active)
            self.on_faults_changed(old, new)

    def _publish_status(self, now_ns: int) -> None:
        body = {"t_ns": now_ns, "emulator": self.name, "ticks": self.ticks, "late_ticks": self.late_ticks,
                "cpu_s": round(time.process_time(), 3), "seed": self.seed,
                "faults": self.faults.active, "rejected_fault_updates": self.rejected_fault_updates}
        body.update(self.status())
        self._status_pub.put(json.dumps(body, default=str))
