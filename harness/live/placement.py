"""Where the bench runs (issue 8.1): the control thread pinned to a CPU, above every other bench thread in
priority, and the CPUs' idle states held shallow (PM QoS) while the trials run.

* :class:`CpuPlacement` pins the control thread (SCHED_FIFO 50) to the last CPU of the harness's affinity
  and lets every other thread of the bench's processes (the harness's own Zenoh and recorder threads, the
  emulators -- SCHED_FIFO 40 unless ``--no-emulator-realtime`` --, the world, the recorder's writer, the
  witness, the attempt judge) run on every CPU: whenever the control thread is runnable it preempts them
  on its CPU, and in its idle time (≈ 85 % of a 4 ms cycle) they use it.  ``isolate=True``
  (``--isolate-control-cpu``) keeps them off its CPU instead; measured on 2 vCPUs (2026-12-22, stock
  suite): the bench's threads then share one CPU and the worst one waits 17-21 ms per 100 ms on its run
  queue (every attempt INVALID by the witness), against 3.4-6.2 ms shared, with the same loop wake error
  (p99 0.2-20 µs).  The witness's canaries are processes of their own, pinned one per CPU on purpose, and
  not in the list.  Threads a process starts later inherit the mask of the thread that starts them, so
  the harness places again at every attempt.
* :class:`PmQos` holds ``/dev/cpu_dma_latency`` at 0 µs for as long as it is open (what ``cyclictest``
  does): an idle vCPU then polls instead of entering an idle state whose exit delays the loop's wake-up
  (measured here: p99 ≈ 155 µs late without it, issue 8).

Both are best effort: what was obtained is returned as text for the recording's ``realtime`` metadata.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from pathlib import Path

PM_QOS_PATH = "/dev/cpu_dma_latency"


def threads_of(pid: int) -> list[int]:
    """The thread ids of process ``pid`` (empty if it is gone)."""
    try:
        return [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:
        return []


class CpuPlacement:
    """The control thread pinned to one CPU (where there are >= 2); the rest of the bench either on every
    CPU (``isolate=False``, the default: the control thread's SCHED_FIFO priority, above the emulators',
    keeps its CPU whenever it runs) or on the others only (``isolate=True``: a CPU of its own)."""

    def __init__(self, cpus: Iterable[int] | None = None, isolate: bool = False) -> None:
        self.cpus = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
        self.isolate = isolate

    @property
    def possible(self) -> bool:
        return len(self.cpus) >= 2

    @property
    def control_cpu(self) -> int:
        return self.cpus[-1]

    @property
    def other_cpus(self) -> set[int]:
        """Where the rest of the bench runs."""
        return set(self.cpus[:-1]) if self.isolate else set(self.cpus)

    def place(self, control_tid: int, pids: Iterable[int]) -> str:
        """Pin ``control_tid`` to the control CPU and every other thread of ``pids`` to :attr:`other_cpus`;
        returns what was done."""
        if not self.possible:
            return f"not applied: {len(self.cpus)} CPU (the control thread needs one of its own)"
        moved = refused = 0
        for pid in dict.fromkeys(pids):
            for tid in threads_of(pid):
                if tid == control_tid:
                    continue
                try:
                    os.sched_setaffinity(tid, self.other_cpus)
                    moved += 1
                except ProcessLookupError:
                    continue                       # the thread ended meanwhile
                except OSError:
                    refused += 1
        try:
            os.sched_setaffinity(control_tid, {self.control_cpu})
        except OSError as exc:
            return f"not applied: control thread not pinned ({exc.strerror or exc})"
        others = ",".join(str(c) for c in sorted(self.other_cpus))
        return (f"control thread on cpu {self.control_cpu}{' alone' if self.isolate else ''}; "
                f"{moved} other bench threads on cpu {others}" + (f" ({refused} refused)" if refused else ""))

    def release(self, pids: Iterable[int]) -> None:
        """Every thread of ``pids`` back on all the CPUs (the harness after the suite)."""
        for pid in pids:
            for tid in threads_of(pid):
                try:
                    os.sched_setaffinity(tid, set(self.cpus))
                except OSError:
                    pass


class PmQos:
    """``/dev/cpu_dma_latency`` held at 0 µs while this is open; a context manager."""

    def __init__(self, path: str = PM_QOS_PATH) -> None:
        self.path = path
        self._fd: int | None = None
        self.obtained = "not requested"

    def acquire(self) -> str:
        try:
            fd = os.open(self.path, os.O_WRONLY)
        except OSError as exc:
            self.obtained = f"not held ({self.path}: {exc.strerror or exc})"
            return self.obtained
        try:
            os.write(fd, struct.pack("<i", 0))    # the kernel holds the request until the fd is closed
        except OSError as exc:
            os.close(fd)
            self.obtained = f"not held ({self.path}: {exc.strerror or exc})"
            return self.obtained
        self._fd = fd
        self.obtained = f"{self.path} = 0 us held during the suite"
        return self.obtained

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "PmQos":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
