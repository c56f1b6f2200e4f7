"""A SCHED_FIFO 99 canary pinned to one CPU, for the bench witness (``harness/live/witness.py``).

``python -m rcbench.harness.live.canary CPU FD``: pinned to ``CPU`` at SCHED_FIFO 99 if permitted, it sleeps
1 ms at a time on an absolute grid and writes ``RECORD`` (deadline_ns, wake_ns, runq_ns) to ``FD`` for every
wake-up later than ``LATE_REPORT_NS``.  Nothing in user space can delay a top-priority thread on its own
CPU, so its lateness is the platform's.  ``runq_ns`` is how much of the lateness the canary spent on its
run queue (``/proc/thread-self/schedstat``, field 2): woken on time and kept off the CPU by the kernel (a
deadline-class server, a stop-class thread); the rest is its timer interrupt itself coming late (the vCPU
not running, or interrupts off).  Its first record is (-1, 1 if SCHED_FIFO was obtained else 0, 0).
Standard library only: it starts fast and stays small.
"""

from __future__ import annotations

import ctypes
import gc
import os
import signal
import struct
import sys
import time

CANARY_PERIOD_NS = 1_000_000         # sleeps 1 ms at a time
CANARY_PRIORITY = 99                 # SCHED_FIFO top priority
LATE_REPORT_NS = 200_000             # later wake-ups are reported (an idle vCPU's p99 is ≈ 155 µs here)
RECORD = struct.Struct("<qqq")       # deadline_ns, wake_ns, runq_ns (of that wake-up)


def main(cpu: int, fd: int) -> int:
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGKILL)          # PR_SET_PDEATHSIG: never outlive the witness at top priority
    os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CANARY_PRIORITY))
        rt = 1
    except (PermissionError, OSError):
        rt = 0
    libc.mlockall(3)                       # MCL_CURRENT | MCL_FUTURE: no page fault makes it late
    gc.disable()
    os.set_blocking(fd, False)
    os.write(fd, RECORD.pack(-1, rt, 0))
    try:
        schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    except OSError:                        # no schedstats in this kernel: run-queue wait unknown (-1)
        schedstat = None
    parent = os.getppid()
    period, now_ns, sleep, write, pack = CANARY_PERIOD_NS, time.monotonic_ns, time.sleep, os.write, RECORD.pack

    def runq_ns() -> int:
        return int(os.pread(schedstat, 64, 0).split()[1]) if schedstat is not None else 0

    nxt = now_ns() + period
    n = 0
    while True:
        runq_before = runq_ns()
        rem = nxt - now_ns()
        if rem > 0:
            sleep(rem / 1e9)
        now = now_ns()
        if now - nxt >= LATE_REPORT_NS:
            runq = runq_ns() - runq_before if schedstat is not None else -1
            try:
                write(fd, pack(nxt, now, runq))
            except BlockingIOError:
                pass
        nxt += period
        if now >= nxt:                     # late past the next deadlines too: the next one ahead
            nxt += ((now - nxt) // period + 1) * period
        n += 1
        if n % 1000 == 0 and os.getppid() != parent:
            return 0


if __name__ == "__main__":
    raise SystemExit(main(int(sys.argv[1]), int(sys.argv[2])))
