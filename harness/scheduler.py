"""The control loop's clock: absolute deadlines, a short spin before each, and the platform's real-time
knobs where permitted (SPEC 8).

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
import os
import time
from dataclasses import dataclass

DEFAULT_SPIN_S = 0.0003       # spin this long before each deadline (SPEC 8: ≈ 300 µs)
MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass(frozen=True)
class Wake:
    cycle: int
    scheduled_ns: int
    wake_ns: int
    missed: int               # deadlines skipped because the previous cycle overran

    @property
    def error_ns(self) -> int:
        return self.wake_ns - self.scheduled_ns


class PeriodicScheduler:
    """``wait()`` returns at the next deadline of the grid; an overrun skips to the next future deadline."""

    def __init__(self, period_s: float, spin_s: float = DEFAULT_SPIN_S) -> None:
        if not (0.0001 <= period_s <= 1.0):
            raise ValueError(f"period_s must be in [0.0001, 1] s, got {period_s}")
        if not (0.0 <= spin_s < period_s):
            raise ValueError(f"spin_s must be in [0, period_s), got {spin_s}")
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(spin_s * 1e9)
        self.cycle = -1
        self._next_ns: int | None = None
        self.late_wakeups = 0

    def start(self, t0_ns: int | None = None) -> None:
        self._next_ns = (time.monotonic_ns() if t0_ns is None else t0_ns) + self.period_ns
        self.cycle = -1

    def wait(self) -> Wake:
        if self._next_ns is None:
            self.start()
        deadline = self._next_ns
        now = time.monotonic_ns()
        missed = 0
        if now > deadline + self.period_ns // 2:
            # Woken (or finished) past this deadline: count it, skip to the next grid point ahead.
            missed = (now - deadline) // self.period_ns + 1
            deadline += missed * self.period_ns
            self.late_wakeups += 1
        remaining = deadline - now - self.spin_ns
        if remaining > 0:
            time.sleep(remaining / 1e9)
        while True:
            now = time.monotonic_ns()
            if now >= deadline:
                break
        self.cycle += 1 + missed
        self._next_ns = deadline + self.period_ns
        return Wake(self.cycle, deadline, now, missed)

    def time_to_next_deadline_ns(self) -> int:
        return (self._next_ns or 0) - time.monotonic_ns()


def enable_realtime(priority: int = 50, lock_memory: bool = True) -> dict[str, str]:
    """Best effort: SCHED_FIFO at ``priority`` and mlockall.  Returns what was obtained, for the record."""
    result: dict[str, str] = {}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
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
