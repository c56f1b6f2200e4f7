"""The wire faults' delivery order (emulators/faults.py WireFaults), offline with a seeded RNG."""

import random

from rcbench.emulators.faults import FaultSettings, WireFaults

JITTERY = FaultSettings(delay_s=0.005, jitter_s=0.005)


def _deliveries(queue: WireFaults, sends_ns: list[int]) -> list[tuple[int, int]]:
    """(delivery time, item) of items 0..n-1 submitted at ``sends_ns``, in the order they come out."""
    for i, t_ns in enumerate(sends_ns):
        queue.submit(t_ns, i, JITTERY)
    return list(queue.due_with_time(10**12))


def test_a_network_may_reorder_packets_sent_closer_than_the_jitter():
    got = _deliveries(WireFaults(random.Random(1)), [k * 1_000_000 for k in range(200)])   # 1 ms apart
    items = [i for _, i in got]
    assert sorted(items) == list(range(200)) and items != sorted(items)


def test_a_can_bus_never_delivers_a_frame_before_one_sent_earlier():
    sends = [k * 1_000_000 for k in range(200)]
    got = _deliveries(WireFaults(random.Random(1), in_order=True), sends)
    assert [i for _, i in got] == list(range(200))
    times = [t for t, _ in got]
    assert times == sorted(times)
    # each frame still waits at least the delay, and at most the delay + jitter behind the latest before it
    for (t, i) in got:
        assert t >= sends[i] + 5_000_000
    assert max(t - sends[i] for t, i in got) <= 10_000_000 + 0
