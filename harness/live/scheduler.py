"""The control loop's clock: absolute deadlines, a short spin before each, and the platform's real-time
knobs where permitted (design.md §4, §9).

A plain ``time.sleep(period)`` loop drifts and wakes late by the OS timer slack (p99 ≈ 0.3 ms here).
:class:`PeriodicScheduler` keeps deadlines on an absolute grid ``t0 + k * period``, sleeps until
``spin_s`` before each one, then spins on the monotonic clock, so a wake-up is late only by what the
scheduler could not prevent.  :func:`enable_realtime` asks for SCHED_FIFO and locked memory (works as
root, falls back cleanly otherwise) and :class:`GcPause` keeps the garbage collector out of a trial.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import time
from dataclasses import dataclass

from rcbench.harness.recording.schema import OVERRUN_COMPUTE, OVERRUN_LATE_WAKE

DEFAULT_SPIN_S = 0.0003       # spin this long before each deadline (design.md §4: ≈ 300 µs)
MCL_CURRENT, MCL_FUTURE = 1, 2


class Clock:
    """The clocks the loop reads (a test replaces them with a scripted clock)."""

    monotonic_ns = staticmethod(time.monotonic_ns)
    thread_time_ns = staticmethod(time.thread_time_ns)
    sleep = staticmethod(time.sleep)


REAL_CLOCK = Clock()


@dataclass(frozen=True)
class Wake:
    """One wake-up: the cycle runs for the deadlines ``cycle .. cycle + missed`` of the original grid, the
    first at ``scheduled_ns`` (the later ones were already past when the loop woke, so they are skipped)."""

    cycle: int
    scheduled_ns: int
    wake_ns: int
    missed: int               # later deadlines already past at the wake-up: skipped

    @property
    def error_ns(self) -> int:
        """Lateness against the first deadline of the cycle (the original grid)."""
        return self.wake_ns - self.scheduled_ns

    @property
    def last_cycle(self) -> int:
        return self.cycle + self.missed


class PeriodicScheduler:
    """``wait()`` returns at the next deadline of the grid ``t0 + k * period``; when the loop is already
    past it (its own overrun, or a late wake-up) it returns at once for that deadline, counting every
    later one already past as skipped.  The grid never moves: lateness is always against it."""

    def __init__(self, period_s: float, spin_s: float = DEFAULT_SPIN_S, clock: Clock = REAL_CLOCK) -> None:
        if not (0.0001 <= period_s <= 1.0):
            raise ValueError(f"period_s must be in [0.0001, 1] s, got {period_s}")
        if not (0.0 <= spin_s < period_s):
            raise ValueError(f"spin_s must be in [0, period_s), got {spin_s}")
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(spin_s * 1e9)
        self.clock = clock
        self.cycle = -1
        self._next_ns: int | None = None
        self.late_wakeups = 0

    def start(self, t0_ns: int | None = None) -> None:
        self._next_ns = (self.clock.monotonic_ns() if t0_ns is None else t0_ns) + self.period_ns
        self.cycle = -1

    def wait(self) -> Wake:
        if self._next_ns is None:
            self.start()
        clock = self.clock
        deadline = self._next_ns
        now = clock.monotonic_ns()
        if now < deadline:
            remaining = deadline - now - self.spin_ns
            if remaining > 0:
                clock.sleep(remaining / 1e9)
            now = clock.monotonic_ns()
            while now < deadline:
                now = clock.monotonic_ns()
        missed = (now - deadline) // self.period_ns
        if missed:
            self.late_wakeups += 1
        first = self.cycle + 1
        self.cycle = first + missed
        self._next_ns = deadline + (missed + 1) * self.period_ns
        return Wake(first, deadline, now, missed)

    def time_to_next_deadline_ns(self) -> int:
        return (self._next_ns or 0) - self.clock.monotonic_ns()


def cycle_overrun_flags(wake: Wake, compute_ns: int, period_ns: int) -> int:
    """``/control/timing.overrun`` of a cycle: OVERRUN_LATE_WAKE if it skipped deadlines, OVERRUN_COMPUTE if
    its work took longer than the period in wall time (whatever the CPU clock says: a cycle that blocks is
    as late as one that computes)."""
    return (OVERRUN_LATE_WAKE if wake.missed else 0) | (OVERRUN_COMPUTE if compute_ns > period_ns else 0)


def enable_realtime(priority: int = 50, lock_memory: bool = True) -> dict[str, str]:
    """Best effort: SCHED_FIFO at ``priority`` and mlockall.  Returns what was obtained, for the record."""
    result: dict[str, str] = {}
    try:
        # reset on fork: a process it starts (the attempt's analysis, say) never inherits the priority
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0), os.sched_param(priority))
        result["scheduler"] = f"SCHED_FIFO priority {priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        result["scheduler"] = f"SCHED_OTHER ({exc.__class__.__name__}: SCHED_FIFO not permitted)"
    if lock_memory:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                result["memory"] = "locked (mlockall)"
            else:
                result["memory"] = f"not locked (errno {ctypes.get_errno()})"
        except OSError as exc:
            result["memory"] = f"not locked ({exc})"
    return result


def disable_realtime() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass


class GcPause:
    """Collect and freeze before a trial, keep the collector off during it, re-enable after."""

    def __enter__(self) -> "GcPause":
        gc.collect()
        gc.freeze()
        self._was_enabled = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc) -> None:
        if self._was_enabled:
            gc.enable()
        gc.unfreeze()


class CommandCadence:
    """Which cycles of the control grid carry a device command due every ``period_s``.

    A command goes out every ``floor(period_s / control period)`` cycles of the original grid, so never
    less often than the device expects (a 10 ms CAN cycle over a 4 ms loop: every 2nd cycle, 8 ms).  A
    wake-up that skipped deadlines never skips a command: the first cycle that runs at or after a due one
    sends (a test of ``cycle % n == 0`` would go silent for as long as the skips keep the count odd).
    """

    def __init__(self, period_s: float, control_period_s: float) -> None:
        self.cycles_per_command = max(1, math.floor(period_s / control_period_s + 1e-9))
        self._next_due = 0

    def due(self, cycle: int) -> bool:
        """True if ``cycle`` (on the original grid) carries a command; then schedules the next one."""
        if cycle < self._next_due:
            return False
        self._next_due = (cycle // self.cycles_per_command + 1) * self.cycles_per_command
        return True
