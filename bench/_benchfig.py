"""What every bench script reports: named figures beside their target and a same-run baseline.

Each ``bench/bench_*.py`` builds a list of :class:`Figure` and calls :func:`emit`: with ``--json`` it
prints one JSON object on stdout (what ``bench/run_all.py`` reads; nothing else goes to stdout then),
otherwise one human line per figure.  Progress and details go to stderr.
"""

from __future__ import annotations

import json
import os
import platform
import sys
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class Figure:
    key: str                          # stable identifier, e.g. "loop.scheduler_4ms.p99"
    name: str                         # what is measured, for the table
    value: float | None               # None: not measured in this run (the note says why)
    unit: str
    target: float | None = None       # design.md §9 (or suite) target, if there is one
    comparator: str = "<="            # "<=", ">=", "=="
    target_source: str = ""           # where the target comes from
    baseline: float | None = None     # the same quantity for the baseline, measured in the same run
    baseline_label: str = ""          # what the baseline is
    note: str = ""
    command: str = ""                 # how to reproduce this figure

    @property
    def met(self) -> bool | None:
        if self.value is None or self.target is None:
            return None
        if self.comparator == "<=":
            return self.value <= self.target
        if self.comparator == ">=":
            return self.value >= self.target
        return self.value == self.target

    def target_text(self) -> str:
        if self.target is None:
            return "—"
        sign = {"<=": "≤", ">=": "≥", "==": "="}[self.comparator]
        return f"{sign} {_num(self.target)} {self.unit}".rstrip()

    def value_text(self) -> str:
        return "n/a" if self.value is None else f"{_num(self.value)} {self.unit}".rstrip()

    def baseline_text(self) -> str:
        if self.baseline is None:
            return "—"
        return f"{_num(self.baseline)} {self.unit} ({self.baseline_label})".rstrip()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"met": self.met}


def _num(x: float) -> str:
    if x == 0 or (abs(x) >= 0.01 and abs(x) < 1e6):
        return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"
    return f"{x:.3g}"


@dataclass
class BenchResult:
    bench: str
    command: str
    figures: list[Figure] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)

    def add(self, *figures: Figure) -> None:
        for f in figures:
            if not f.command:
                f.command = self.command
            self.figures.append(f)

    def to_dict(self) -> dict[str, Any]:
        return {"bench": self.bench, "command": self.command, "machine": machine(),
                "figures": [f.to_dict() for f in self.figures], "details": self.details}


def emit(result: BenchResult, as_json: bool) -> None:
    """JSON on stdout (``--json``), else one line per figure."""
    if as_json:
        print(json.dumps(result.to_dict(), indent=1, default=_jsonable))
        return
    width = max((len(f.name) for f in result.figures), default=10)
    for f in result.figures:
        met = {True: "met", False: "NOT met", None: ""}[f.met]
        target = f"target {f.target_text()} {met}".rstrip() if f.target is not None else ""
        base = f"baseline {f.baseline_text()}" if f.baseline is not None else ""
        note = f"[{f.note}]" if f.note else ""
        print("  ".join(s for s in (f"{f.name:<{width}}", f"{f.value_text():>12}", target, base, note) if s))


def _jsonable(x):
    try:
        import numpy as np

        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:
        pass
    return str(x)


def log(*parts: Any) -> None:
    """Progress to stderr (stdout is reserved for the result)."""
    print(*parts, file=sys.stderr, flush=True)


def machine() -> dict[str, Any]:
    """CPU model, cores, kernel, Python: where the figures were measured."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "unknown"
    return {"cpu": model, "cores": os.cpu_count(), "kernel": platform.release(),
            "os": platform.platform(), "python": sys.version.split()[0], "load_average": load}


def percentiles_us(x_ns) -> dict[str, float | int]:
    """n, p50, p99, max of a sample in ns, as µs."""
    import numpy as np

    x = np.asarray(x_ns, dtype=np.float64)
    if len(x) == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    us = x / 1e3
    return {"n": len(us), "p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max())}


class MachineLoad:
    """What the whole machine did while a bench ran, from ``/proc/stat`` and this process tree's own CPU
    time: cores busy on average, how much of that was this bench, how much other processes (the
    benchmarks share the machine: a figure measured beside other work says so), and the host's steal."""

    def __enter__(self) -> "MachineLoad":
        self._t0, self._proc0, self._own0 = _now(), _proc_stat(), _own_cpu_s()
        return self

    def __exit__(self, *exc) -> None:
        self.result = self.measure()

    def measure(self) -> dict[str, float]:
        wall = max(_now() - self._t0, 1e-9)
        proc = [b - a for a, b in zip(self._proc0, _proc_stat())]
        hz = os.sysconf("SC_CLK_TCK")
        busy = (sum(proc) - proc[3] - proc[4]) / hz          # everything but idle and iowait
        steal = proc[7] / hz if len(proc) > 7 else 0.0
        own = _own_cpu_s() - self._own0
        return {"wall_s": wall, "busy_cores": busy / wall, "own_cores": own / wall,
                "other_cores": max(0.0, (busy - own - steal) / wall), "steal_pct": 100.0 * steal / max(sum(proc) / hz, 1e-9)}

    def text(self) -> str:
        r = getattr(self, "result", None) or self.measure()
        return (f"machine during the run: {r['busy_cores']:.2f} of {os.cpu_count()} cores busy, "
                f"{r['other_cores']:.2f} by other processes, steal {r['steal_pct']:.1f} %")


def _now() -> float:
    import time

    return time.monotonic()


def _proc_stat() -> list[int]:
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return [0] * 8


def _own_cpu_s() -> float:
    import resource

    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
