"""bench/_force_to_crane.py: the force -> crane latency from the world's sample, on a hand-built chain
whose answer is computed here independently, link by link."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rcbench.harness.recording import schema as rs
from rcbench.protocols.iiwa import IIWA_TRUTH

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import _force_to_crane as f2c  # noqa: E402

MS = 1_000_000
TRIAL_END = 400 * MS
STATE_TICKS = [36 * MS * j + MS // 2 for j in range(1, 10)]        # stock-like: every 36 ms
DROPPED = 36 * MS * 5 + MS // 2                                     # injected loss: never sent
LOST_CAN_CYCLE = 20                                                 # that cycle's frame never arrives
CYCLES = range(100)                                                 # 4 ms grid


def _array(topic: str, rows: list[tuple]) -> np.ndarray:
    t = rs.TOPIC_BY_NAME[topic]
    return np.array(rows, dtype=(t.layout or t.prefix).numpy_dtype())


def _sample_fx(k: int) -> float:
    return 10.0 + 0.01 * k           # world sample k at k ms: distinct, non-zero


def build():
    force = _array("/plant/contact_force", [(k * MS, _sample_fx(k), 0.0, 0.0) for k in range(400)])
    # each state carries the sample one ms older than its tick (delivery lag); its truth says which
    carried = {t: t // MS - 1 for t in STATE_TICKS}
    truth = np.array([(t, *(0.0,) * 9, _sample_fx(carried[t]), 0.0, 1) for t in STATE_TICKS],
                     dtype=IIWA_TRUTH.numpy_dtype())
    wire_tx = _array("/emulator/iiwa/wire_tx", [(t, 30008, 216, t, 1 if t == DROPPED else 0) for t in STATE_TICKS])
    arrivals = {t: t + 300_000 for t in STATE_TICKS if t != DROPPED}
    udp_rx = _array("/wire/udp/rx", [(a, 30008, t) for t, a in arrivals.items()])
    wakes = [4 * MS * k + 100_000 for k in CYCLES]
    cycles, timing, can_tx, crane_rx = [], [], [], []
    for k, w in enumerate(wakes):
        seen = [a for a in arrivals.values() if a <= w]
        age = (w - max(seen)) / 1e9 if seen else math.nan
        cycles.append((w, k, *(0.0,) * 13, age, 0, 0, 0))
        timing.append((k, w - 100_000, w, 200_000, 150_000, 0))
        if k % 2 == 0:
            can_tx.append((w + 100_000, 0x200, 1000 + k))
            if k != LOST_CAN_CYCLE:
                crane_rx.append((w + 150_000, 0x200, 8, 1000 + k, 0))
    arrays = {
        "/plant/contact_force": force, "/emulator/iiwa/wire_tx": wire_tx, "/wire/udp/rx": udp_rx,
        "/control/cycle": _array("/control/cycle", cycles), "/control/timing": _array("/control/timing", timing),
        "/wire/can/tx": _array("/wire/can/tx", can_tx), "/emulator/crane/wire_rx": _array("/emulator/crane/wire_rx", crane_rx),
    }
    rec = SimpleNamespace(array=lambda topic: arrays[topic],
                          trial_records=lambda: [{"kind": "start", "t_ns": 0, "trial": "A"},
                                                 {"kind": "end", "t_ns": TRIAL_END, "trial": "A"}])
    return rec, truth, carried, arrivals, wakes


def expected_from_sample(carried, arrivals, wakes) -> list[int]:
    """Link by link: sample -> arrival -> first cycle at or after it -> first received CAN frame."""
    out = []
    for t, a in arrivals.items():
        k = next(k for k, w in enumerate(wakes) if w >= a)
        k_can = next(j for j in range(k, len(wakes)) if j % 2 == 0 and j != LOST_CAN_CYCLE)
        out.append(wakes[k_can] + 150_000 - carried[t] * MS)
    return out


def test_latency_from_the_world_sample_follows_every_link():
    rec, truth, carried, arrivals, wakes = build()
    result = f2c.force_to_crane(rec, truth, 100 * MS)
    expected = np.array(expected_from_sample(carried, arrivals, wakes)) / 1e6
    got = result["from_sample"]
    assert got["n"] == len(arrivals) == len(STATE_TICKS) - 1            # the dropped state is not counted
    assert got["sample_unknown"] == 0 and got["unanswered_in_the_trial"] == 0
    assert got["p50"] == pytest.approx(np.percentile(expected, 50))
    assert got["max"] == pytest.approx(expected.max()) and got["min"] == pytest.approx(expected.min())
    # the state after the lost CAN frame is answered by the next frame that arrives: 8 ms later
    assert expected.max() > 8.0


def test_every_sample_waits_for_the_next_state_and_the_cycle_wake_row_is_separate():
    rec, truth, carried, arrivals, wakes = build()
    result = f2c.force_to_crane(rec, truth, 100 * MS)
    answers = dict(zip(arrivals, expected_from_sample(carried, arrivals, wakes)))
    states = sorted((carried[t] * MS, answers[t] + carried[t] * MS) for t in arrivals)   # (sample stamp, answer rx)
    expected = []
    for k in range(400):
        later = [rx for s, rx in states if s >= k * MS]
        if later:
            expected.append(min(later) - k * MS)
    got = result["any_sample"]
    assert got["n"] == len(expected)
    assert got["max"] == pytest.approx(max(expected) / 1e6) and got["p50"] == pytest.approx(np.percentile(expected, 50) / 1e6)
    wake_row = result["cycle_wake_to_plc"]
    assert wake_row["p50"] == pytest.approx(0.15) and wake_row["lost"] == 1


def test_a_state_whose_sample_the_recording_cannot_name_is_counted_not_guessed():
    rec, truth, carried, arrivals, wakes = build()
    truth = truth.copy()
    truth["force_true_x_N"][0] = 123.456                                 # no world sample has this value
    result = f2c.force_to_crane(rec, truth, 100 * MS)
    assert result["from_sample"]["sample_unknown"] == 1 and result["from_sample"]["n"] == len(arrivals) - 1
    assert result["any_sample"]["left_out_near_an_unnamed_state"] > 0
    assert result["any_sample"]["n"] + result["any_sample"]["left_out_near_an_unnamed_state"] + \
        result["any_sample"]["unanswered_in_the_trial"] == result["any_sample"]["samples"]
