"""CpuPlacement on real threads: the control thread pinned, the rest of the bench shared or kept off its CPU."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from rcbench.harness.live.placement import CpuPlacement, threads_of

CPUS = sorted(os.sched_getaffinity(0))
pytestmark = pytest.mark.skipif(len(CPUS) < 2, reason="CPU placement needs >= 2 CPUs")


@pytest.fixture
def bench_process():
    """A stand-in bench process with a second thread (placement must move every thread)."""
    code = "import threading,time; threading.Thread(target=time.sleep, args=(30,)).start(); time.sleep(30)"
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        while len(threads_of(proc.pid)) < 2:
            pass
        yield proc
    finally:
        proc.kill()
        proc.wait()


def _control_thread():
    """A thread of ours standing for the control thread; returns (tid, stop event)."""
    ready, stop, box = threading.Event(), threading.Event(), {}

    def run():
        box["tid"] = threading.get_native_id()
        ready.set()
        stop.wait(10)

    threading.Thread(target=run, daemon=True).start()
    ready.wait(5)
    return box["tid"], stop


@pytest.mark.parametrize("isolate, expected_others", [(False, set(CPUS)), (True, set(CPUS[:-1]))])
def test_control_thread_pinned_and_every_other_thread_placed(bench_process, isolate, expected_others):
    tid, stop = _control_thread()
    placement = CpuPlacement(isolate=isolate)       # (its CPU list: taken before anything is placed)
    try:
        said = placement.place(tid, [bench_process.pid, os.getpid()])
        assert os.sched_getaffinity(tid) == {CPUS[-1]}
        for other in threads_of(bench_process.pid) + [t for t in threads_of(os.getpid()) if t != tid]:
            assert os.sched_getaffinity(other) == expected_others, other
        assert f"control thread on cpu {CPUS[-1]}" in said and ("alone" in said) == isolate
    finally:
        placement.release([os.getpid()])
        stop.set()
    assert os.sched_getaffinity(0) == set(CPUS)


def test_one_cpu_is_not_applied_and_says_why():
    assert CpuPlacement(cpus=[0]).place(threading.get_native_id(), []).startswith("not applied: 1 CPU")
