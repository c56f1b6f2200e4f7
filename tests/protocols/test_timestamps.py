"""Kernel receive stamps mapped onto CLOCK_MONOTONIC (protocols/timestamps.py): a scripted clock, then a
real loopback socket."""

from __future__ import annotations

import socket

from rcbench.protocols import timestamps as ts


class _ScriptedClock:
    """monotonic_ns / time_ns reads in order; the first realtime read is preempted for 1 ms."""

    def __init__(self) -> None:
        self.mono = 1_000_000_000
        self.offset = 5_000_000_000_000          # CLOCK_REALTIME - CLOCK_MONOTONIC, the truth
        self.reads = 0

    def monotonic_ns(self) -> int:
        self.mono += 50
        return self.mono

    def time_ns(self) -> int:
        self.reads += 1
        if self.reads == 1:
            self.mono += 1_000_000                # preempted between the reads
        self.mono += 50
        return self.mono + self.offset


def test_the_offset_is_the_tightest_sample_so_a_preemption_between_reads_does_not_shift_it(monkeypatch):
    clock = _ScriptedClock()
    monkeypatch.setattr(ts.time, "monotonic_ns", clock.monotonic_ns)
    monkeypatch.setattr(ts.time, "time_ns", clock.time_ns)
    assert ts.realtime_offset_ns() == clock.offset
    clock.reads = 0
    # one sample alone takes the preempted read: off by half the preemption
    assert abs(ts.realtime_offset_ns(samples=1) - clock.offset) >= 400_000


def test_two_datagrams_keep_their_order_and_their_stamps_lie_before_the_read():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        assert ts.enable_kernel_timestamps(rx)
        for _ in range(200):
            tx.sendto(b"a", rx.getsockname())
            tx.sendto(b"b", rx.getsockname())
            before_read = ts.time.monotonic_ns()
            _, _, t_a = ts.recvfrom_stamped(rx)
            _, _, t_b = ts.recvfrom_stamped(rx)
            assert t_a <= t_b <= before_read + 1_000_000      # (the mapping's own error is far below 1 ms)
    finally:
        rx.close()
        tx.close()
