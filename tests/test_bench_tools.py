"""The benchmark tooling (bench/): figure verdicts, the run_all table, the 1 ms suite copy and the
loopback tap that gives bench_latency the sender-side kernel stamps.  No timed assertions here: the
benchmarks themselves measure (bench/README.md).  UDP ports of these tests: 36900-36909.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

import pytest

BENCH_DIR = Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH_DIR))

import _benchfig  # noqa: E402
import bench_latency  # noqa: E402
import bench_suite  # noqa: E402
import run_all  # noqa: E402


def test_figure_verdict_follows_comparator_and_missing_values():
    F = _benchfig.Figure
    assert F("k", "n", 12.0, "µs", 50.0).met is True
    assert F("k", "n", 51.0, "µs", 50.0).met is False
    assert F("k", "n", 3.0, "", 0.0, "==").met is False
    assert F("k", "n", 0.0, "", 0.0, "==").met is True
    assert F("k", "n", 2.0, "x", 3.0, ">=").met is False
    assert F("k", "n", None, "µs", 50.0).met is None          # not measured: no verdict
    assert F("k", "n", 12.0, "µs").met is None                # no target: no verdict
    assert F("k", "n", 12.0, "µs", 50.0).target_text() == "≤ 50 µs"


def test_run_all_table_marks_verdicts_escapes_pipes_and_lists_skipped():
    fig = _benchfig.Figure("a.b", "wake | p99", 12.0, "µs", 50.0, baseline=300.0, baseline_label="naive",
                           command="python x.py")
    bad = _benchfig.Figure("a.c", "overhead", 11.5, "s", 10.0, command="python y.py")
    results = {"loop": {"command": "python x.py", "figures": [fig.to_dict(), bad.to_dict()]},
               "latency": {"command": "python z.py", "figures": [], "error": "exit 1, no JSON result"}}
    m = _benchfig.machine()
    text = run_all.markdown(results, ["suite"], m, m)
    lines = text.splitlines()
    assert lines[0] == "| figure | measured | target | baseline (same run) | command to reproduce |"
    assert "| wake \\| p99 | 12 µs ✓ | ≤ 50 µs | 300 µs (naive) | `python x.py` |" in lines
    assert "| overhead | 11.5 s ✗ | ≤ 10 s | — | `python y.py` |" in lines
    assert any(line.startswith("| latency: FAILED (exit 1, no JSON result)") for line in lines)
    assert any(line.startswith("| suite: skipped (--quick)") for line in lines)
    assert f"{m['cores']} cores" in text


def test_suite_copy_at_1ms_keeps_the_state_timeout_in_seconds():
    from rcbench.harness.verdict.suite import load_suite, parse_suite

    shipped = load_suite()
    text = bench_suite.suite_text_for(bench_suite.RUNS["stock-1ms"], shipped.source_text)
    copy = parse_suite(text)
    assert copy.period_s == 0.001
    assert copy.supervisor.state_timeout_periods * copy.period_s == pytest.approx(
        shipped.supervisor.state_timeout_periods * shipped.period_s)
    assert [t.name for t in copy.trials] == [t.name for t in shipped.trials]
    assert bench_suite.suite_text_for(bench_suite.RUNS["stock-4ms"], shipped.source_text) == shipped.source_text


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="AF_PACKET needs CAP_NET_RAW")
def test_loopback_tap_sees_only_its_two_ports_with_a_kernel_stamp_as_they_leave():
    # four ports of our own (bound, so no concurrent test can send to them): two watched, two not
    holders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    for s in holders:
        s.bind(("127.0.0.1", 0))
    port_a, port_b, other_1, other_2 = (s.getsockname()[1] for s in holders)
    tap = bench_latency.open_lo_tap(port_a, port_b)
    tap.settimeout(0.5)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent = []
        for port, payload in ((other_1, b"other port"), (port_a, b"to a"), (port_b, b"to b"), (other_2, b"other")):
            sent.append((port, time.monotonic_ns(), payload))
            sender.sendto(payload, ("127.0.0.1", port))
        got = []
        try:
            while True:
                item = bench_latency.read_tap(tap)
                if item is not None:
                    got.append(item)
        except TimeoutError:
            pass
        outgoing = [(port, t, p) for kind, port, t, p in got if kind == bench_latency.PACKET_OUTGOING]
        assert [(port, p) for port, _, p in outgoing] == [(port_a, b"to a"), (port_b, b"to b")]
        send_ns = {p: t for _port, t, p in sent}
        for _port, t, p in outgoing:
            assert 0 <= t - send_ns[p] < 1_000_000_000      # stamped after the send call began
    finally:
        for s in (tap, sender, *holders):
            s.close()


def test_latency_bench_reads_batched_wire_events():
    """The emulators send their wire telemetry in batches (several events per Zenoh sample): every event of
    every batch is read, a malformed sample is left out."""
    from rcbench.protocols.backplane import WIRE_EVENT

    single = WIRE_EVENT.pack(1, 30002, 48, 11, 0)
    batch = b"".join(WIRE_EVENT.pack(t, 30002, 48, 20 + t, 0) for t in (2, 3, 4))
    events = bench_latency._wire_events([single, batch, b"\x00" * 5])
    assert list(events["t_ns"]) == [1, 2, 3, 4] and list(events["digest"]) == [11, 22, 23, 24]
