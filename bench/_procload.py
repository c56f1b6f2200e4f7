"""CPU share and run-queue wait of every process of a bench run, sampled from /proc while it runs.

A :class:`ProcessSampler` thread walks the process tree under a root pid every ``interval_s`` and
reads, per process and thread, the CPU time (``/proc/<pid>/task/<tid>/stat`` utime + stime) and the
time spent runnable but not running (``/proc/<pid>/task/<tid>/schedstat``, second field).  From
consecutive samples it reports per process: the mean CPU share (100 % = one core busy), the run-queue
wait per second of wall time (mean and worst one-second window), and the CPU of its threads grouped by
name (the Python main thread vs. Zenoh's runtime threads) with each group's wait, so a figure says where
the CPU and the waiting go.

Command line (per process, plus the worst second and the thread groups)::

    .venv/bin/python bench/_procload.py [--start 8] [--window 20] -- .venv/bin/rcbench trials
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

HZ = os.sysconf("SC_CLK_TCK")


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


def _children_map() -> dict[int, int]:
    """pid -> parent pid of every process."""
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            stat = _read(f"/proc/{name}/stat")
            if stat:
                out[int(name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def process_tree(root: int) -> list[int]:
    parents = _children_map()
    keep, grew = {root}, True
    while grew:
        grew = False
        for pid, ppid in parents.items():
            if ppid in keep and pid not in keep:
                keep.add(pid)
                grew = True
    return sorted(p for p in keep if p in parents)


def thread_group(comm: str) -> str:
    """A thread's name reduced to its kind: ``rx-3`` -> ``rx``, digits dropped."""
    return re.sub(r"[-_]?\d+$", "", comm) or comm


def sample_process(pid: int) -> tuple[str, dict[str, tuple[int, int]]] | None:
    """(command line, {thread group: (cpu ticks, run-queue wait ns)}) of one process, None if gone."""
    cmd = _read(f"/proc/{pid}/cmdline")
    if cmd is None:
        return None
    groups: dict[str, list[int]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tids:
        stat = _read(f"/proc/{pid}/task/{tid}/stat")
        sched = _read(f"/proc/{pid}/task/{tid}/schedstat")
        if not stat or not sched:
            continue
        comm = stat[stat.index("(") + 1:stat.rindex(")")]
        f = stat.rsplit(")", 1)[1].split()
        ticks = int(f[11]) + int(f[12])
        wait = int(sched.split()[1])
        g = groups.setdefault("main" if tid == str(pid) else thread_group(comm), [0, 0])
        g[0] += ticks
        g[1] += wait
    return cmd.replace("\0", " ").strip(), {k: (v[0], v[1]) for k, v in groups.items()}


@dataclass
class ProcessLoad:
    pid: int
    command: str
    cpu_pct: float                       # mean over the window, % of one core
    wait_ms_per_s: float                 # mean run-queue wait per second of wall time
    worst_wait_ms_per_s: float           # the worst one-second window (consecutive samples)
    threads_cpu_pct: dict[str, float] = field(default_factory=dict)
    threads_wait_ms_per_s: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """A short name: the emulator or recorder module, else the program."""
        m = re.search(r"rcbench\.(?:emulators|harness)(?:\.\w+)*\.(\w+)", self.command)   # the module's own name
        if m:                                   # (rcbench.harness.recording.recorder -> recorder)
            return m.group(1)
        return "harness" if "rcbench" in self.command else self.command.split(" ")[0].rsplit("/", 1)[-1]


class ProcessSampler:
    """Samples the process tree of ``root`` every ``interval_s`` between :meth:`start` and :meth:`stop`."""

    def __init__(self, root: int, interval_s: float = 0.25) -> None:
        self.root = root
        self.interval_s = interval_s
        self.samples: list[tuple[float, dict[int, tuple[str, dict[str, tuple[int, int]]]]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="procload", daemon=True)

    def start(self) -> "ProcessSampler":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def take(self) -> None:
        t = time.monotonic()
        snap = {}
        for pid in process_tree(self.root):
            s = sample_process(pid)
            if s is not None:
                snap[pid] = s
        self.samples.append((t, snap))

    def _run(self) -> None:
        while not self._stop.is_set():
            self.take()
            self._stop.wait(self.interval_s)

    def loads(self, t_from: float | None = None, t_to: float | None = None) -> list[ProcessLoad]:
        """Per process alive over the window [t_from, t_to] (default: everything sampled)."""
        picked = [s for s in self.samples if (t_from is None or s[0] >= t_from) and (t_to is None or s[0] <= t_to)]
        if len(picked) < 2:
            return []
        (t0, first), (t1, last) = picked[0], picked[-1]
        span = t1 - t0
        out = []
        for pid, (cmd, groups1) in last.items():
            if pid not in first:
                continue
            groups0 = first[pid][1]
            cpu = {g: 100.0 * (v[0] - groups0.get(g, (0, 0))[0]) / HZ / span for g, v in groups1.items()}
            wait = {g: (v[1] - groups0.get(g, (0, 0))[1]) / 1e6 / span for g, v in groups1.items()}
            out.append(ProcessLoad(pid, cmd, sum(cpu.values()), sum(wait.values()), self._worst_wait(picked, pid),
                                   {g: c for g, c in cpu.items() if c >= 0.05},
                                   {g: w for g, w in wait.items() if w >= 0.05}))
        return sorted(out, key=lambda p: -p.cpu_pct)

    @staticmethod
    def _worst_wait(picked, pid: int) -> float:
        """The largest run-queue wait over any window of >= 1 s between samples (ms per second)."""
        series = [(t, sum(v[1] for v in snap[pid][1].values())) for t, snap in picked if pid in snap]
        worst, j = 0.0, 0
        for i in range(len(series)):
            while j < len(series) and series[j][0] - series[i][0] < 1.0:
                j += 1
            if j == len(series):
                break
            dt = series[j][0] - series[i][0]
            worst = max(worst, (series[j][1] - series[i][1]) / 1e6 / dt)
        return worst


def steal_ms() -> list[int]:
    """Per-CPU steal time (ms) from /proc/stat."""
    out = []
    with open("/proc/stat") as f:
        f.readline()
        for line in f:
            if not line.startswith("cpu"):
                break
            out.append(int(line.split()[8]) * 1000 // HZ)
    return out


def format_table(loads: list[ProcessLoad]) -> str:
    lines = [f"{'process':<10} {'CPU %':>6} {'wait ms/s':>9} {'worst s':>8}  threads (CPU % / wait ms/s)"]
    for p in loads:
        threads = ", ".join(f"{g} {c:.1f}/{p.threads_wait_ms_per_s.get(g, 0.0):.0f}"
                            for g, c in sorted(p.threads_cpu_pct.items(), key=lambda x: -x[1]))
        lines.append(f"{p.name:<10} {p.cpu_pct:6.1f} {p.wait_ms_per_s:9.1f} {p.worst_wait_ms_per_s:8.1f}  {threads}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--start", type=float, default=8.0, help="seconds after launch the window starts")
    ap.add_argument("--window", type=float, default=20.0, help="seconds the window lasts")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON (bench/run_all.py)")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    a = ap.parse_args()
    cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
    if not cmd:
        ap.error("give the command after --")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sampler = ProcessSampler(proc.pid).start()
    t_launch = time.monotonic()
    time.sleep(a.start)
    s0 = steal_ms()
    time.sleep(a.window)
    s1 = steal_ms()
    loads = sampler.loads(t_launch + a.start, t_launch + a.start + a.window)
    rc = proc.wait()
    sampler.stop()
    steal = ", ".join(f"cpu{i} {b - x} ms" for i, (x, b) in enumerate(zip(s0, s1)))
    bench = [p for p in loads if p.name in ("plant", "iiwa", "crane", "recorder")]
    device_cpu = sum(p.cpu_pct for p in bench)
    if a.json:
        import json

        conditions = f"{a.window:.0f} s window from {a.start:.0f} s; steal {steal}; the command exited {rc}"
        command = "bench/_procload.py --start %g --window %g -- python %s" % (a.start, a.window, " ".join(cmd[1:]))
        worst = max(bench, key=lambda p: p.wait_ms_per_s, default=None)
        figures = [
            {"name": "bench load: emulators + world + recorder CPU (% of one core) over a suite", "unit": "%",
             "value": round(device_cpu, 1), "target": 35.0, "comparator": "<=", "met": device_cpu <= 35.0,
             "note": "; ".join(f"{p.name} {p.cpu_pct:.1f} %" for p in bench) + f"; {conditions}"},
            {"name": "run-queue wait of the most delayed bench process, mean over the window", "unit": "ms/s",
             "value": None if worst is None else round(worst.wait_ms_per_s, 1), "target": 5.0,
             "comparator": "<=", "met": None if worst is None else worst.wait_ms_per_s <= 5.0,
             "note": "" if worst is None else f"{worst.name}; every process: "
                     + ", ".join(f"{p.name} {p.wait_ms_per_s:.0f}" for p in loads)},
        ]
        print(json.dumps({"bench": "load", "command": command, "figures": figures}))
        return 0
    print(f"window {a.window:.0f} s from {a.start:.0f} s; steal per CPU: {steal}")
    print(format_table(loads))
    print(f"emulators + world + recorder: {device_cpu:.1f} % of one core; command exited {rc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
