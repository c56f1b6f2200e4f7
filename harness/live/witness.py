"""The bench-health witness: evidence, recorded beside the trials, of how much the platform interfered.

An attempt's controllers' criteria mean something only if the bench gave the controllers the machine it
promises.  The witness is a separate process (``python -m rcbench.harness.live.witness``, started by
:class:`Witness`) that samples at ``SAMPLE_HZ`` (>= 100 Hz):

* per-CPU **steal** time, from ``/proc/stat`` (the host running something else on our vCPU; the kernel
  counts it in ticks of ``1/CLK_TCK`` = 10 ms);
* the **run-queue wait** of each thread of the bench processes: field 2 of
  ``/proc/<pid>/task/*/schedstat`` (ns the thread was runnable but not running), per thread
  (``runq_thread_ns``) and summed per process (``runq_ns``), for the control thread, the harness's
  other threads, the emulators and the recorder's writer (the observers' -- :data:`OBSERVERS` -- are
  recorded and named, not judged);
* one **canary** process per CPU (``harness/live/canary.py``), pinned to it at SCHED_FIFO 99 (top priority:
  nothing in user space can delay it), sleeping 1 ms at a time on an absolute grid and reporting every
  wake-up later than 0.2 ms: its lateness is the platform's (kernel, idle-exit latency, host).  Without
  the permission for SCHED_FIFO (not root) the canaries run as ordinary processes and their figure is
  not judged (the record says so).

Each sample is one JSON message on ``/bench/witness`` with the cumulative counters (``steal_ticks``,
``runq_ns``, ``runq_thread_ns``) and the canary late intervals reported since the previous sample (``late``: ``[cpu,
deadline_ns, wake_ns]``), the CPUs the control thread may run on (``control_cpus``), written straight into
the recorder's pipe (``Recorder.shared_pipe_fd``), so neither the control process nor its GIL is involved.

:func:`witness_criteria` turns the messages of one attempt into the three bench-condition figures the
suite judges: the worst steal on one CPU, the worst run-queue wait of one thread of a bench process in
the loop (``runq_thread_ns``; the processes' sums are named beside it), and the worst time all canaries
were late at once, each within any window of ``witness_window_s`` (100 ms) -- or, where the control thread
is pinned to one CPU (``control_cpus`` in each message), the longest time that CPU did not take its canary's
timer interrupt (a late wake-up less the canary's own run-queue wait, ``runq_ns``): the vCPU not running
or interrupts off, which stalls the control thread too (it cannot move to another CPU) and which no
thread of ours causes from user space; a controller that hogs its CPU keeps the canary on its run
queue, which is subtracted.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
import numpy as np

from rcbench.harness.live.canary import CANARY_PRIORITY

WITNESS_TOPIC = "/bench/witness"
SAMPLE_HZ = 100                      # >= 100 Hz (issue 8)
#: Sampled and recorded but not judged: the recorder only observes the loop (every message carries its
#: source's stamp), so its waiting cannot change what the controllers see; a recorder that falls behind
#: loses messages, which the recording's own drop counters report.
#: Likewise the harness's threads other than the control thread (its Zenoh I/O: liveliness, telemetry).
OBSERVERS = ("recorder", "harness-io")
_LATE = np.dtype([("deadline_ns", "<i8"), ("wake_ns", "<i8"), ("runq_ns", "<i8")])    # canary.RECORD


# --- the figures of one attempt -----------------------------------------------------------------

def _worst_window(t_ns: np.ndarray, cumulative: np.ndarray, window_ns: int) -> tuple[float, int]:
    """The largest increase of ``cumulative`` (samples at ``t_ns``) between two samples at most
    ``window_ns`` apart, and the index of the window's first sample."""
    if len(t_ns) < 2:
        return 0.0, 0
    j = np.searchsorted(t_ns, t_ns + window_ns, "right") - 1
    rise = cumulative[j] - cumulative
    i = int(np.argmax(rise))
    return float(rise[i]), i


def _intersect(a: list[tuple[int, int]], b: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Intersection of two sorted lists of disjoint intervals."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if lo < hi:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def _worst_interval_window(intervals: list[tuple[int, int]], window_ns: int) -> tuple[float, int]:
    """The most time covered by ``intervals`` within any window of ``window_ns`` (windows starting at an
    interval's start are enough), and that window's start."""
    best, at = 0.0, 0
    for s, _ in intervals:
        covered = sum(max(0, min(e2, s + window_ns) - max(s2, s)) for s2, e2 in intervals)
        if covered > best:
            best, at = float(covered), s
    return best, at


def _forward_filled(values: list) -> np.ndarray:
    """A thread's cumulative series with its missing samples (not yet started, or ended) held: before its
    first value at that value, after its last at the last."""
    known = [v for v in values if v is not None]
    out, last = [], (known[0] if known else 0)
    for v in values:
        last = v if v is not None else last
        out.append(last)
    return np.array(out, np.int64)


def late_intervals(records: list[dict], a_ns: int, b_ns: int) -> dict[int, list[tuple[int, int]]]:
    """Per CPU: the canary's late intervals [deadline, wake] clipped to [a_ns, b_ns], sorted."""
    out: dict[int, list[tuple[int, int]]] = {}
    for r in records:
        for item in r.get("late", []):
            # {cpu, deadline_ns, wake_ns}; recordings before 2026-12-22 hold [cpu, deadline_ns, wake_ns]
            cpu, s, e = (item["cpu"], item["deadline_ns"], item["wake_ns"]) if isinstance(item, dict) else item
            s, e = max(int(s), a_ns), min(int(e), b_ns)
            if s < e:
                out.setdefault(int(cpu), []).append((s, e))
    return {cpu: sorted(v) for cpu, v in out.items()}


def witness_criteria(records: list[dict], a_ns: int, b_ns: int, window_ns: int) -> dict[str, tuple[float | None, str]]:
    """``witness_steal_ms``, ``witness_runqueue_ms`` and ``witness_canary_ms`` of the attempt [a_ns, b_ns]:
    (figure in ms or None, note).  No witness messages: None, "not measured"."""
    records = sorted(records, key=lambda r: r["t_ns"])
    t_all = np.array([r["t_ns"] for r in records], np.int64)
    i0 = max(int(np.searchsorted(t_all, a_ns, "left")) - 1, 0)
    i1 = int(np.searchsorted(t_all, b_ns, "right"))
    sel = records[i0:i1]
    if len(sel) < 2:
        none = (None, "n/a: no bench witness in the recording for this attempt")
        return {"witness_steal_ms": none, "witness_runqueue_ms": none, "witness_canary_ms": none}
    t = t_all[i0:i1]
    span_s = (t[-1] - t[0]) / 1e9
    rate = f"{len(sel)} witness samples over {span_s:.1f} s"
    out: dict[str, tuple[float | None, str]] = {}
    # steal: per CPU, counted in ticks
    tick_ns = int(sel[-1].get("tick_ns", 10_000_000))
    steal = np.array([r["steal_ticks"] for r in sel], np.int64)
    worst = [(_worst_window(t, steal[:, c], window_ns), c) for c in range(steal.shape[1])]
    (ticks, at), cpu = max(worst, key=lambda w: w[0][0])
    out["witness_steal_ms"] = (ticks * tick_ns / 1e6, f"cpu{cpu} at +{(t[at] - a_ns) / 1e9:.2f} s "
                                                      f"(counted in {tick_ns / 1e6:g} ms ticks); {rate}")
    # run-queue wait: the worst thread of a bench process in the loop (a thread's work is serial: its wait
    # is the delay of what it does; waits of parallel threads do not add up to anyone's delay).  The
    # processes' sums over their threads, and the observers', are named beside it, not judged.
    names = sorted({n for r in sel for n in r.get("runq_ns", {})})
    per_thread = any("runq_thread_ns" in r for r in sel)
    best: tuple[float, str, int] = (0.0, "", 0)
    sums = []
    for n in names:
        cum = np.array([r.get("runq_ns", {}).get(n, 0) for r in sel], np.int64)
        rise, at = _worst_window(t, cum, window_ns)
        sums.append(f"{n} {rise / 1e6:.1f} ms")
        if n in OBSERVERS:
            continue
        if not per_thread:                    # a recording from before the per-thread figures: the sum
            best = max(best, (rise, n, at))
            continue
        for label in sorted({k for r in sel for k in r.get("runq_thread_ns", {}).get(n, {})}):
            series = _forward_filled([r.get("runq_thread_ns", {}).get(n, {}).get(label) for r in sel])
            rise, at = _worst_window(t, series, window_ns)
            best = max(best, (rise, f"{n} thread {label}", at))
    judged = [n for n in names if n not in OBSERVERS]
    what = "thread" if per_thread else "process"
    out["witness_runqueue_ms"] = (best[0] / 1e6, f"{best[1] or 'no ' + what} at +{(t[best[2]] - a_ns) / 1e9:.2f} s "
                                                 f"(worst {what} of {', '.join(judged)}); summed over threads in "
                                                 f"100 ms: {', '.join(sums)} ({', '.join(OBSERVERS)} not judged)")
    # canaries: all of them late at once, or the control thread's own CPU not taking interrupts
    canaries = sel[-1].get("canaries", {})
    cpus = [int(c) for c in canaries.get("cpus", [])]
    if not canaries.get("rt"):
        out["witness_canary_ms"] = (None, "n/a: the canaries could not run at SCHED_FIFO (not permitted), so "
                                          "their lateness is not the platform's alone")
        return out
    reported = records[i0:min(i1 + SAMPLE_HZ, len(records))]      # late wake-ups come a sample after
    late = late_intervals(reported, a_ns, b_ns)
    together = late.get(cpus[0], []) if cpus else []
    for c in cpus[1:]:
        together = _intersect(together, late.get(c, []))
    covered, at = _worst_interval_window(together, window_ns)
    per_cpu = {c: _worst_interval_window(late.get(c, []), window_ns)[0] / 1e6 for c in cpus}
    note = (f"at +{(at - a_ns) / 1e9:.2f} s; " if covered else "") + "worst per CPU " + ", ".join(
        f"cpu{c} {v:.2f} ms" for c, v in per_cpu.items())
    control = [int(c) for c in sel[-1].get("control_cpus", [])]
    if len(control) == 1:
        stall_ns, stall_at, late_ns = _timer_stall(reported, control[0], a_ns, b_ns)
        if stall_ns:
            note += (f"; the control thread's cpu{control[0]}: its canary's timer {stall_ns / 1e6:.2f} ms late at "
                     f"+{(stall_at - a_ns) / 1e9:.2f} s (woken {late_ns / 1e6:.2f} ms late, the rest on its run queue)")
        if stall_ns > covered:
            covered = stall_ns
    out["witness_canary_ms"] = (covered / 1e6, note)
    return out


def _timer_stall(records: list[dict], cpu: int, a_ns: int, b_ns: int) -> tuple[int, int, int]:
    """The longest time one CPU did not take its canary's timer interrupt, within [a_ns, b_ns]: of each late
    wake-up, the lateness minus what the canary spent on its run queue (woken on time, kept off the CPU by
    the kernel).  What is left is the vCPU not running or interrupts off -- nothing a thread of ours does
    in user space, the control thread included, however it misbehaves.  (ns, deadline, lateness); zeros
    if none, and for canaries that did not report their run-queue wait (-1: no schedstats; recordings
    before 2026-12-22)."""
    best = (0, 0, 0)
    for r in records:
        for item in r.get("late", []):
            if not isinstance(item, dict) or item.get("cpu") != cpu or int(item.get("runq_ns", -1)) < 0:
                continue
            s, e = int(item["deadline_ns"]), int(item["wake_ns"])
            if s < a_ns or s > b_ns:
                continue
            stall = (e - s) - int(item["runq_ns"])
            if stall > best[0]:
                best = (stall, s, e - s)
    return best


# --- the witness process ------------------------------------------------------------------------

def _die_with_parent(signum: int) -> None:
    """Linux: ``signum`` to this process when its parent dies (PR_SET_PDEATHSIG)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signum)
    except OSError:
        pass


class _Steal:
    """Per-CPU cumulative steal ticks from ``/proc/stat`` (one pread of a file kept open)."""

    def __init__(self) -> None:
        self.fd = os.open("/proc/stat", os.O_RDONLY)

    def read(self) -> list[int]:
        text = os.pread(self.fd, 1 << 16, 0).decode()
        return [int(line.split()[8]) for line in text.splitlines() if line.startswith("cpu") and line[3].isdigit()]


class _RunQueue:
    """Cumulative run-queue wait (ns) of one process, summed over its threads (or only ``only_tid``, or all
    but ``except_tid``); a thread that ends keeps its last value in the sum, so the figure never goes down."""

    def __init__(self, pid: int, only_tid: int | None = None, except_tid: int | None = None) -> None:
        self.pid = pid
        self.only_tid, self.except_tid = only_tid, except_tid
        self.fds: dict[int, int] = {}
        self.last: dict[int, int] = {}
        self.labels: dict[int, str] = {}         # tid -> "tid name" (the thread's comm, e.g. "4711 app-0")
        self.ended_ns = 0
        self.refresh()

    def refresh(self) -> None:
        try:
            tids = {int(t) for t in os.listdir(f"/proc/{self.pid}/task")}
        except OSError:
            tids = set()
        if self.only_tid is not None:
            tids &= {self.only_tid}
        tids.discard(self.except_tid)
        for tid in tids - set(self.fds):
            try:
                self.fds[tid] = os.open(f"/proc/{self.pid}/task/{tid}/schedstat", os.O_RDONLY)
                with open(f"/proc/{self.pid}/task/{tid}/comm") as f:
                    self.labels[tid] = f"{tid} {f.read().strip()}"
            except OSError:
                self.labels.setdefault(tid, str(tid))

    def read(self) -> int:
        for tid, fd in list(self.fds.items()):
            try:
                self.last[tid] = int(os.pread(fd, 128, 0).split()[1])
            except (OSError, IndexError, ValueError):      # the thread ended
                os.close(fd)
                del self.fds[tid]
                self.ended_ns += self.last.pop(tid, 0)
        return self.ended_ns + sum(self.last.values())

    def per_thread(self) -> dict[str, int]:
        """The live threads' cumulative waits (ns) of the last :meth:`read`, by label."""
        return {self.labels.get(tid, str(tid)): ns for tid, ns in self.last.items()}


class _Canaries:
    """One canary process per CPU of this process's affinity."""

    def __init__(self, enabled: bool) -> None:
        self.cpus = sorted(os.sched_getaffinity(0)) if enabled else []
        self.procs: list[subprocess.Popen] = []
        self.fds: dict[int, int] = {}
        self.rt: dict[int, bool] = {}
        self._buf: dict[int, bytes] = {}
        for cpu in self.cpus:
            r, w = os.pipe()
            self.procs.append(subprocess.Popen([sys.executable, "-m", "rcbench.harness.live.canary", str(cpu), str(w)],
                                               pass_fds=(w,), stdin=subprocess.DEVNULL))
            os.close(w)
            os.set_blocking(r, False)
            self.fds[cpu] = r
            self._buf[cpu] = b""

    def wait_ready(self, timeout_s: float) -> None:
        """Until every canary has said whether it got SCHED_FIFO (its start-up is over)."""
        deadline = time.monotonic() + timeout_s
        pending: list[list[int]] = []
        while len(self.rt) < len(self.cpus) and time.monotonic() < deadline:
            pending += self.late()
            time.sleep(0.01)

    @property
    def all_rt(self) -> bool:
        return bool(self.cpus) and all(self.rt.get(c, False) for c in self.cpus)

    def late(self) -> list[list[int]]:
        """The late intervals reported since the last call: [cpu, deadline_ns, wake_ns, runq_ns]."""
        out: list[list[int]] = []
        for cpu, fd in self.fds.items():
            try:
                data = self._buf[cpu] + os.read(fd, 1 << 16)
            except BlockingIOError:
                continue
            whole = len(data) // _LATE.itemsize * _LATE.itemsize
            self._buf[cpu] = data[whole:]
            for deadline, wake, runq in np.frombuffer(data[:whole], _LATE).tolist():
                if deadline == -1:
                    self.rt[cpu] = bool(wake)
                else:
                    out.append([cpu, deadline, wake, runq])
        return out

    def stop(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        for fd in self.fds.values():
            os.close(fd)


MAX_LATE_PER_MESSAGE = 60     # late intervals per message at most (fewer if it would not fit PIPE_BUF); the rest next


def _parse_who(who: "int | str") -> tuple[int, int | None, int | None]:
    """``PID`` (every thread), ``PID/TID`` (that thread only) or ``PID/-TID`` (every thread but that one)."""
    pid, _, tid = str(who).partition("/")
    if not tid:
        return int(pid), None, None
    return (int(pid), None, int(tid[1:])) if tid.startswith("-") else (int(pid), int(tid), None)


def _affinity(tid: int | None) -> list[int]:
    """The CPUs thread ``tid`` may run on (empty if unknown or gone)."""
    try:
        return sorted(os.sched_getaffinity(tid)) if tid is not None else []
    except OSError:
        return []


def _sampler_main(fd: int, pids: dict[str, "int | str"], sample_hz: float, canaries_on: bool) -> int:
    from rcbench.harness.recording.recorder import _HEADER, PIPE_BUF
    from rcbench.harness.recording.schema import TOPIC_ID

    _die_with_parent(signal.SIGTERM)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C: the harness stops us in order
    tick_ns = 1_000_000_000 // os.sysconf("SC_CLK_TCK")
    steal = _Steal()
    queues = {name: _RunQueue(*_parse_who(who)) for name, who in pids.items()}
    canaries = _Canaries(canaries_on)
    canaries.wait_ready(timeout_s=10.0)
    tid = TOPIC_ID[WITNESS_TOPIC]
    period_ns = int(1e9 / sample_hz)
    control_tid = queues["control"].only_tid if "control" in queues else None
    control_cpus = _affinity(control_tid)           # the harness pins the control thread after we start
    pending: list[list[int]] = []
    dropped = 0
    n = 0
    print(json.dumps({"ready": True, "cpus": canaries.cpus}), flush=True)
    nxt = time.monotonic_ns()
    try:
        while not stop["now"]:
            nxt += period_ns
            rem = nxt - time.monotonic_ns()
            if rem > 0:
                time.sleep(rem / 1e9)
            else:
                nxt = time.monotonic_ns()
            n += 1
            if n % 10 == 0:
                for q in queues.values():
                    q.refresh()
                control_cpus = _affinity(control_tid)
            pending += canaries.late()
            t_ns = time.monotonic_ns()
            msg = {"t_ns": t_ns, "tick_ns": tick_ns, "steal_ticks": steal.read(),
                   "runq_ns": {name: q.read() for name, q in queues.items()},
                   "runq_thread_ns": {name: q.per_thread() for name, q in queues.items() if name not in OBSERVERS},
                   "late": [], "control_cpus": control_cpus,
                   "canaries": {"cpus": canaries.cpus, "rt": canaries.all_rt, "dropped": dropped}}
            n_late = min(len(pending), MAX_LATE_PER_MESSAGE)
            while True:                          # an atomic pipe write: fewer late intervals until it fits
                msg["late"] = [{"cpu": c, "deadline_ns": s, "wake_ns": e, "runq_ns": q}
                               for c, s, e, q in pending[:n_late]]
                payload = json.dumps(msg, separators=(",", ":")).encode()
                frame = _HEADER.pack(len(payload) + 10, tid, t_ns) + payload
                if len(frame) <= PIPE_BUF or n_late == 0:
                    break
                n_late //= 2
            if len(frame) > PIPE_BUF:
                dropped += 1
                continue
            try:
                os.write(fd, frame)
                del pending[:n_late]
            except BlockingIOError:
                dropped += 1
            except OSError:                      # the recorder is gone
                break
            if n % SAMPLE_HZ == 0 and os.getppid() == 1:
                break
    finally:
        canaries.stop()
        os.close(fd)
    return 0


class Witness:
    """The witness process of one suite run: ``start()`` once the recorder, the emulators and the harness
    run; ``stop()`` before the recorder is closed (the witness holds a write end of its pipe)."""

    def __init__(self, recorder, pids: dict[str, "int | str"], sample_hz: float = SAMPLE_HZ, canaries: bool = True) -> None:
        self.recorder = recorder
        self.pids = dict(pids)
        self.sample_hz = sample_hz
        self.canaries = canaries
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 10.0) -> str:
        """Start the witness; returns what it obtained (for the record)."""
        fd = self.recorder.shared_pipe_fd()
        try:
            args = [sys.executable, "-m", "rcbench.harness.live.witness", "--fd", str(fd), "--sample-hz", str(self.sample_hz)]
            args += [a for name, pid in self.pids.items() for a in ("--pid", f"{name}={pid}")]
            if not self.canaries:
                args.append("--no-canaries")
            self.proc = subprocess.Popen(args, pass_fds=(fd,), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         text=True)
        finally:
            os.close(fd)
        import select

        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("{"):
            self.stop()
            raise RuntimeError(f"bench witness did not start (got {line!r})")
        cpus = json.loads(line)["cpus"]
        who = ", ".join(f"{n} {p}" for n, p in self.pids.items())
        return (f"{self.sample_hz:g} Hz: steal of every CPU, run-queue wait of {who}; "
                + (f"SCHED_FIFO {CANARY_PRIORITY} canaries on cpus {cpus} (if permitted; see /bench/witness)"
                   if cpus else "no canaries"))

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        self.proc = None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rcbench.harness.live.witness", description=__doc__.splitlines()[0])
    p.add_argument("--fd", type=int, help="the recorder pipe's write end (Recorder.shared_pipe_fd)")
    p.add_argument("--pid", action="append", default=[], metavar="NAME=PID[/[-]TID]",
                   help="a bench process (repeatable): every thread, only thread TID, or every thread but -TID")
    p.add_argument("--sample-hz", type=float, default=SAMPLE_HZ)
    p.add_argument("--no-canaries", action="store_true")
    a = p.parse_args(argv)
    if a.fd is None:
        p.error("--fd is required")
    pids = {}
    for item in a.pid:
        name, _, who = item.partition("=")
        _parse_who(who)                       # validates
        pids[name] = who
    return _sampler_main(a.fd, pids, a.sample_hz, not a.no_canaries)


if __name__ == "__main__":
    raise SystemExit(main())
