"""What one Zenoh ``put`` costs the process that makes it, on the bench's own backplane configuration.

Two processes open sessions exactly as the bench does (:func:`rcbench.protocols.backplane.open_session`:
peer mode, tcp/127.0.0.1, no scouting): a subscriber ("plant" role, a Python callback per sample, as the
devices' measurement subscribers) and a publisher ("iiwa" role).  The publisher puts a 64-byte payload
every 4 ms (the bench's stream rate) for ``--count`` samples, once non-express and once express (the
bench's streams are express), and reports the CPU time per put of the calling thread and of the whole
process (its Zenoh threads included), minus the same loop without the put (the 4 ms sleep's own cost).

    .venv/bin/python bench/_zenoh_put.py [--count 2000]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time

from rcbench.protocols.backplane import BackplaneConfig, open_session

BENCH = "zenoh-put-bench"
BASE_PORT = 47600
PERIOD_S = 0.004
KEY = f"rcbench/{BENCH}/bench/put"


def _process_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _loop(count: int, put) -> tuple[float, float]:
    """(thread CPU µs, process CPU µs) per iteration of a 4 ms loop that calls ``put``."""
    t0, p0 = time.thread_time_ns(), _process_cpu_s()
    for _ in range(count):
        put()
        time.sleep(PERIOD_S)
    return (time.thread_time_ns() - t0) / count / 1e3, (_process_cpu_s() - p0) / count * 1e6


def subscriber(seconds: float) -> int:
    session = open_session(BackplaneConfig(bench=BENCH, base_port=BASE_PORT), "plant")
    got = [0]
    sub = session.declare_subscriber(KEY, lambda sample: got.__setitem__(0, got[0] + 1))
    print("ready", flush=True)
    time.sleep(seconds)
    sub.undeclare()
    session.close()
    print(f"received {got[0]}", flush=True)
    return 0


def publisher(count: int) -> int:
    sub = subprocess.Popen([sys.executable, __file__, "--subscriber", str(3 * count * PERIOD_S + 10)],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == "ready"
        session = open_session(BackplaneConfig(bench=BENCH, base_port=BASE_PORT), "iiwa")
        time.sleep(1.0)                                        # the peers' link up
        payload = b"x" * 64
        base_thread, base_proc = _loop(count, lambda: None)
        print(f"4 ms loop without a put: thread {base_thread:.1f} µs, process {base_proc:.1f} µs per iteration")
        for express in (False, True):
            pub = session.declare_publisher(KEY, express=express)
            thread_us, proc_us = _loop(count, lambda: pub.put(payload))
            pub.undeclare()
            print(f"put (express={express}), {count} x 64 B every 4 ms: calling thread {thread_us - base_thread:.1f} µs, "
                  f"whole process {proc_us - base_proc:.1f} µs of CPU per put")
        session.close()
    finally:
        out, _ = sub.communicate(timeout=3 * count * PERIOD_S + 30)
    print(f"subscriber: {out.strip().splitlines()[-1]}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=2000, help="puts per variant")
    parser.add_argument("--subscriber", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.subscriber is not None:
        return subscriber(args.subscriber)
    return publisher(args.count)


if __name__ == "__main__":
    raise SystemExit(main())
