"""Recorder cost on the control thread per cycle (design.md §9: <= 10 µs median), against a baseline that
writes the MCAP in the control thread itself (mcap.Writer.add_message, zstd chunks).

Per cycle, as the trial runtime does at the fast state profile: one UDP command sent, one state
datagram received, a CAN frame every 10 ms, the timing record and the cycle record.

    .venv/bin/python bench/bench_recorder.py [--cycles 5000] [--period-ms 1] [--json]

The figure is the sleep-then-spin loop's (how the control loop runs); the plain-sleep numbers are
given for context (a core left idle between cycles pays cold caches on every call).  For the cost
measured inside a real suite run, see bench/bench_suite.py.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.recorder import Recorder
from rcbench.protocols.backplane import payload_digest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _benchfig import BenchResult, Figure, emit, log  # noqa: E402

POSE = struct.pack("<6d", 575.87, 0.05, 397.56, 3.14159, 0.0, 3.14159)
STATE = bytes(216)
CAN = bytes(8)


def _cycle_values(k, t):
    """A control-cycle sample in the layout's field order (the baseline packs it as it is)."""
    return (t, k, k * 0.001, 0.1, 0.01, 0.09, 0.4, 0.4, 0.09, 12.5, 12.0, 0.02, 0.02, 0.35, 0.019, 0.002, 2, 0, 0)


def _wait(deadline_ns: int, spin: bool) -> None:
    """Sleep until the deadline; ``spin``: as the control loop does (design.md §9), sleep until 300 µs before
    and spin the rest, which keeps the core awake (a plain sleep lets it idle and cool its caches)."""
    if spin:
        left = deadline_ns - time.monotonic_ns() - 300_000
        if left > 0:
            time.sleep(left / 1e9)
        while time.monotonic_ns() < deadline_ns:
            pass
    else:
        left = deadline_ns - time.monotonic_ns()
        if left > 0:
            time.sleep(left / 1e9)


class _LoopWork:
    """What the control loop itself does after waking, before it records anything: a non-blocking read
    of its UDP socket and the decode of a state datagram.  Done outside the measured span, so the
    recorder is not charged for the cold caches every wake-up pays once."""

    def __init__(self) -> None:
        import socket

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.state = struct.Struct("<27d")

    def __call__(self) -> None:
        try:
            self.sock.recv(512)
        except BlockingIOError:
            pass
        self.state.unpack(STATE)


def _timed_loop(cycles: int, period_s: float, spin: bool, record: Callable[[int, int], None]) -> np.ndarray:
    """The control loop's shape: wait for the deadline, do the loop's own work, then ``record(k, t_ns)``;
    returns what each ``record`` cost (ns).  Both writers below run in exactly this loop."""
    cost = np.empty(cycles)
    period_ns = int(period_s * 1e9)
    deadline = time.monotonic_ns()
    work = _LoopWork()
    for k in range(cycles):
        deadline += period_ns
        _wait(deadline, spin)
        work()
        t = time.monotonic_ns()
        t0 = time.perf_counter_ns()
        record(k, t)
        cost[k] = time.perf_counter_ns() - t0
    return cost


def run_recorder(path: Path, cycles: int, period_s: float, spin: bool = True) -> np.ndarray:
    rec = Recorder(path, None, {}, {})
    rec.start()

    def record(k: int, t: int) -> None:
        rec.udp_rx(t, 30008, STATE)
        rec.udp_tx(t, 30002, POSE)
        if k % 10 == 0:
            rec.can_tx(t, 0x101, CAN)
        rec.timing(cycle=k, scheduled_ns=t, wake_ns=t, compute_ns=100_000, cpu_ns=90_000, overrun=0)
        rec.cycle(t_ns=t, cycle=k, trial_time_s=k * 0.001, v_xd_mps=0.1, v_ar_mps=0.01, v_cmd_mps=0.09, x_cmd_m=0.4,
                  x_r_m=0.4, v_xr_mps=0.09, force_N=12.5, force_filtered_N=12.0, v_ac_mps=0.02, v_ac_sent_mps=0.02,
                  x_c_m=0.35, v_c_mps=0.019, state_age_s=0.002, crane_state=2, crane_faults=0, supervisor=0)   # as the loop

    try:
        cost = _timed_loop(cycles, period_s, spin, record)
    finally:
        stats = rec.close()
    log(f"  recorder: sent {stats.frames_sent}, dropped {stats.frames_dropped}, written {stats.messages_written}")
    return cost


def run_baseline(path: Path, cycles: int, period_s: float, spin: bool = True) -> np.ndarray:
    """The same messages written with mcap.Writer in the control thread."""
    from mcap.writer import CompressionType, Writer

    f = open(path, "wb")
    w = Writer(f, compression=CompressionType.ZSTD)
    w.start()
    ids = {}
    for name in ("/control/cycle", "/control/timing", "/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx"):
        t = rs.TOPIC_BY_NAME[name]
        sid = w.register_schema(t.schema_name, t.schema_encoding, t.schema_bytes)
        ids[name] = w.register_channel(name, t.message_encoding, sid)
    last_flush = [time.monotonic()]

    def record(k: int, t: int) -> None:
        w.add_message(ids["/wire/udp/rx"], t, rs.encode_wire(t, 30008, payload_digest(STATE), STATE), t)
        w.add_message(ids["/wire/udp/tx"], t, rs.encode_wire(t, 30002, payload_digest(POSE), POSE), t)
        if k % 10 == 0:
            w.add_message(ids["/wire/can/tx"], t, rs.encode_wire(t, 0x101, payload_digest(CAN), CAN), t)
        w.add_message(ids["/control/timing"], t, rs.CONTROL_TIMING.pack(k, t, t, 100_000, 90_000, 0), t)
        w.add_message(ids["/control/cycle"], t, rs.CONTROL_CYCLE.pack(*_cycle_values(k, t)), t)
        if time.monotonic() - last_flush[0] >= 0.5:      # the same 0.5 s durability as the recorder
            w.flush()
            last_flush[0] = time.monotonic()

    cost = _timed_loop(cycles, period_s, spin, record)
    w.finish()
    f.close()
    return cost


def _fmt(name: str, cost_ns: np.ndarray) -> str:
    us = cost_ns / 1e3
    return (f"{name:<28} median {np.median(us):7.2f} µs   p99 {np.percentile(us, 99):8.2f} µs   "
            f"max {us.max():9.1f} µs")


def _stats(cost_ns: np.ndarray) -> dict[str, float]:
    us = cost_ns / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON object on stdout")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = args.period_ms / 1e3
        rec = run_recorder(Path(d) / "rec.mcap", args.cycles, p, spin=True)
        base = run_baseline(Path(d) / "base.mcap", args.cycles, p, spin=True)
        rec_sleep = run_recorder(Path(d) / "rec2.mcap", args.cycles, p, spin=False)
        base_sleep = run_baseline(Path(d) / "base2.mcap", args.cycles, p, spin=False)
    log(f"control-thread cost per cycle ({args.cycles} cycles, 4-5 messages each, period {args.period_ms} ms):")
    log("sleep-then-spin loop (as the control loop runs):")
    log(_fmt("  recorder (writer process)", rec))
    log(_fmt("  baseline (mcap in-thread)", base))
    log("plain time.sleep loop (core idles between cycles):")
    log(_fmt("  recorder (writer process)", rec_sleep))
    log(_fmt("  baseline (mcap in-thread)", base_sleep))
    details = {"spin": {"recorder": _stats(rec), "baseline": _stats(base)},
               "sleep": {"recorder": _stats(rec_sleep), "baseline": _stats(base_sleep)},
               "cycles": args.cycles, "period_ms": args.period_ms}
    out = BenchResult("recorder", f".venv/bin/python bench/bench_recorder.py --cycles {args.cycles} "
                                  f"--period-ms {args.period_ms:g}", details=details)
    label = "mcap.Writer in the control thread"
    for loop, r, b in (("spin", rec, base), ("sleep", rec_sleep, base_sleep)):
        what = "sleep-then-spin loop" if loop == "spin" else "plain sleep loop, context"
        out.add(Figure(f"recorder.{loop}.median_us", f"recorder cost per cycle, median ({what})",
                       float(np.median(r) / 1e3), "µs", 10.0 if loop == "spin" else None,
                       target_source="design.md §9" if loop == "spin" else "", baseline=float(np.median(b) / 1e3),
                       baseline_label=label, note=f"{args.cycles} cycles at {args.period_ms:g} ms, 4-5 messages each"),
                Figure(f"recorder.{loop}.p99_us", f"recorder cost per cycle, p99 ({what})",
                       float(np.percentile(r, 99) / 1e3), "µs", baseline=float(np.percentile(b, 99) / 1e3),
                       baseline_label=label))
    emit(out, args.json)


if __name__ == "__main__":
    main()
