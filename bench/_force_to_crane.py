"""Force -> crane-command latency from a suite recording, from the physical event (design.md §9).

The event is the emulated world's contact-force sample; the answer is the PLC's receipt of the first CAN
command computed from it.  Every link of the chain is a stamp the recording holds:

1. the world samples the contact force: ``/plant/contact_force`` (``t_ns``: the world's own stamp);
2. the iiwa emulator builds a state datagram from the newest sample it has: ``/emulator/iiwa/wire_tx``
   (``t_ns``: the tick that built it, ``digest``: the payload's); the iiwa's truth of that same tick
   (``/emulator/iiwa/truth``, ``force_true_x_N``) is that sample's value, bit for bit, which names it
   among the world's samples: the newest with that value stamped before the datagram reached the harness
   (a tick reads the force after its own stamp: up to tens of ms later when the host stalls it);
3. the harness's kernel receives the datagram: ``/wire/udp/rx`` (matched by digest);
4. the control cycles that use it: ``/control/cycle`` (``t_ns - state_age_s`` is the kernel arrival of
   the state the cycle used);
5. the first of them, or of the cycles after, that sends a CAN command: ``/wire/can/tx`` (a frame sent
   between a cycle's wake and the end of its compute, ``/control/timing``);
6. the PLC's kernel receipt of it: ``/emulator/crane/wire_rx`` (matched by digest; a lost frame is
   answered by the next one that arrives).

Per state datagram carrying an identified sample in contact (F != 0) during a trial:
latency = (6) - (1).  The hops between are reported too.  Beside it: the same for *every* world sample
in contact (not only those a state carried), answered by the first state built from it or a newer one:
this adds the wait for the next state (up to one state period: 36 ms with the stock iiwa profile).
And the figure ``rcbench analyze`` judges, named for what it is: cycle wake -> PLC receipt.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

FORCE_TOPIC = "/plant/contact_force"
IIWA_TRUTH_TOPIC = "/emulator/iiwa/truth"
STATE_TX_TOPIC = "/emulator/iiwa/wire_tx"
SAMPLE_SEARCH_NS = 200_000_000     # how far back a state's sample is looked for


def iiwa_truth(path: Path) -> np.ndarray:
    """The iiwa emulator's truth records (stored as raw Zenoh samples: key, then payload)."""
    from mcap.reader import make_reader

    from rcbench.protocols.iiwa import IIWA_TRUTH

    rows = []
    with open(path, "rb") as f:
        for _schema, _channel, msg in make_reader(f).iter_messages(topics=[IIWA_TRUTH_TOPIC]):
            d = msg.data
            (key_len,) = struct.unpack_from("<I", d, 0)
            (data_len,) = struct.unpack_from("<I", d, 4 + key_len)
            if data_len == IIWA_TRUTH.size:
                rows.append(bytes(d[8 + key_len:8 + key_len + data_len]))
    return np.frombuffer(b"".join(rows), IIWA_TRUTH.numpy_dtype())


def trial_windows(rec) -> list[tuple[int, int]]:
    """(start, end) stamps of every recorded trial attempt."""
    windows, open_at = [], {}
    for r in sorted(rec.trial_records(), key=lambda r: r.get("t_ns", 0)):
        if r.get("kind") == "start":
            open_at[r.get("trial")] = int(r["t_ns"])
        elif r.get("kind") == "end" and r.get("trial") in open_at:
            windows.append((open_at.pop(r.get("trial")), int(r["t_ns"])))
    return windows


def _in_windows(t: np.ndarray, windows: list[tuple[int, int]]) -> np.ndarray:
    return _window_index(t, windows) >= 0


def _window_index(t: np.ndarray, windows: list[tuple[int, int]]) -> np.ndarray:
    """Index of the trial window holding each stamp; -1 outside every window."""
    out = np.full(len(t), -1, np.int64)
    for k, (a, b) in enumerate(windows):
        out[(t >= a) & (t <= b)] = k
    return out


def state_samples(force: np.ndarray, truth: np.ndarray, state_t: np.ndarray, arrival: np.ndarray) -> np.ndarray:
    """Per state (its tick stamp, its arrival at the harness), the stamp of the world sample it carries;
    -1 where the recording cannot tell (no truth record of that tick, no sample of that value before the
    arrival) and -2 out of contact (F = 0: every sample has that value)."""
    out = np.full(len(state_t), -1, np.int64)
    truth_at = dict(zip(truth["t_ns"].tolist(), truth["force_true_x_N"].tolist()))
    order = np.lexsort((force["t_ns"], force["fx_N"]))          # by value, then time
    fx_sorted, t_sorted = force["fx_N"][order], force["t_ns"][order].astype(np.int64)
    for i, (t, a) in enumerate(zip(state_t.tolist(), arrival.tolist())):
        fx = truth_at.get(t)
        if fx is None:
            continue
        if fx == 0.0:
            out[i] = -2
            continue
        lo, hi = np.searchsorted(fx_sorted, fx, "left"), np.searchsorted(fx_sorted, fx, "right")
        if lo == hi or a < 0:
            continue
        k = lo + np.searchsorted(t_sorted[lo:hi], a, "right") - 1
        if k >= lo and t_sorted[k] >= t - SAMPLE_SEARCH_NS:
            out[i] = t_sorted[k]
    return out


def _stats_ms(x_ns: np.ndarray) -> dict:
    x = np.asarray(x_ns, np.float64) / 1e6
    if len(x) == 0:
        return {"n": 0}
    return {"n": int(len(x)), "p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max()), "min": float(x.min())}


def state_used_by_cycle(cyc: np.ndarray) -> np.ndarray:
    """Per control cycle, the kernel arrival stamp of the state it used (wake - state_age); -1 before the
    first state."""
    age = cyc["state_age_s"]
    wake = cyc["t_ns"].astype(np.int64)
    return np.where(np.isfinite(age), wake - np.round(np.nan_to_num(age) * 1e9).astype(np.int64), -1)


def cycle_can_commands(rec, window_ns: int) -> dict:
    """The CAN commands sent by a control cycle: their cycle's wake, the arrival stamp of the state that
    cycle used, and the PLC's receipt (-1: never received)."""
    from rcbench.harness.verdict.analysis import match_latency_ns

    tim = rec.array("/control/timing")
    cyc = rec.array("/control/cycle")
    wake = tim["wake_ns"].astype(np.int64)
    can_tx, crane_rx = rec.array("/wire/can/tx"), rec.array("/emulator/crane/wire_rx")
    tx_t = can_tx["t_ns"].astype(np.int64)
    lat = match_latency_ns(tx_t, can_tx["digest"], crane_rx["t_ns"], crane_rx["digest"], window_ns)
    idx = np.searchsorted(wake, tx_t, "right") - 1
    i = np.maximum(idx, 0)
    in_cycle = (idx >= 0) & (tx_t <= wake[i] + tim["compute_ns"][i].astype(np.int64))
    used_by_wake = dict(zip(cyc["t_ns"].astype(np.int64).tolist(), state_used_by_cycle(cyc).tolist()))
    state_used = np.array([used_by_wake.get(w, -1) for w in wake[i].tolist()], np.int64)
    keep = in_cycle
    return {"tx_t": tx_t[keep], "wake": wake[i][keep], "state_arrival": state_used[keep],
            "rx_t": np.where(lat[keep] >= 0, tx_t[keep] + lat[keep], -1),
            "outside_cycles": int(np.count_nonzero(~in_cycle)), "lost": int(np.count_nonzero(keep & (lat < 0)))}


def force_to_crane(rec, truth: np.ndarray, window_ns: int) -> dict:
    """Every figure of the module docstring, as plain data (ms); ``truth``: :func:`iiwa_truth` of the file."""
    from rcbench.harness.verdict.analysis import match_latency_ns

    out: dict = {}
    can = cycle_can_commands(rec, window_ns)
    answered = can["rx_t"] >= 0
    out["cycle_wake_to_plc"] = _stats_ms((can["rx_t"] - can["wake"])[answered]) | {
        "outside_cycles": can["outside_cycles"], "lost": can["lost"]}
    force = rec.array(FORCE_TOPIC)
    states = rec.array(STATE_TX_TOPIC)
    if len(force) == 0 or len(states) == 0:
        out["from_sample"] = {"n": 0, "why": f"the recording has no {FORCE_TOPIC} or {STATE_TX_TOPIC}"}
        return out
    states = states[states["verdict"] == 0]                       # sent (not dropped by injected loss)
    st_t = states["t_ns"].astype(np.int64)
    rx = rec.array("/wire/udp/rx")
    arrival = st_t + match_latency_ns(st_t, states["digest"], rx["t_ns"], rx["digest"], window_ns)
    arrival[arrival < st_t] = -1
    sample_t = state_samples(force, truth, st_t, arrival)
    windows = trial_windows(rec)
    # the answering command: the first received in-cycle CAN command whose cycle used this state or a newer one
    c_arr, c_rx, c_wake, c_tx = (can[k][answered] for k in ("state_arrival", "rx_t", "wake", "tx_t"))
    order = np.argsort(c_arr, kind="stable")
    # commands are sent in time order and a cycle's state arrival never decreases, so the first command
    # (in time) with state_arrival >= A is the first in arrival order too
    c_arr_s = c_arr[order]
    j = np.searchsorted(c_arr_s, arrival, "left")
    has_answer = (arrival >= 0) & (j < len(c_arr_s))
    jj = order[np.minimum(j, len(order) - 1)]
    # the state and its answer in the same trial (after a supervisor stop the next command is another phase's)
    window = _window_index(st_t, windows)
    ok = has_answer & (sample_t >= 0) & (window >= 0) & (_window_index(c_tx[jj], windows) == window)
    # first cycle that used this state (its wake): the first in-cycle command's cycle is later or equal
    cyc = rec.array("/control/cycle")
    cyc_wake = cyc["t_ns"].astype(np.int64)
    cyc_used = state_used_by_cycle(cyc)
    first_use = np.searchsorted(np.maximum.accumulate(cyc_used), arrival, "left")
    first_wake = cyc_wake[np.minimum(first_use, len(cyc_wake) - 1)]
    lat = (c_rx[jj] - sample_t)[ok]
    in_trials = _in_windows(st_t, windows)
    out["from_sample"] = _stats_ms(lat) | {
        "states": int(len(st_t)), "states_in_trials": int(np.count_nonzero(in_trials)),
        "not_in_contact": int(np.count_nonzero(in_trials & (sample_t == -2))),
        "sample_unknown": int(np.count_nonzero(in_trials & (sample_t == -1))),
        "unanswered_in_the_trial": int(np.count_nonzero(in_trials & (sample_t >= 0) & ~ok)),
        "hops_p50_ms": {
            "sample_to_harness_kernel": _p50_ms((arrival - sample_t)[ok]),
            "harness_kernel_to_first_cycle_wake": _p50_ms((first_wake - arrival)[ok]),
            "first_wake_to_can_send": _p50_ms((c_tx[jj] - first_wake)[ok]),
            "can_send_to_plc_kernel": _p50_ms((c_rx[jj] - c_tx[jj])[ok]),
        },
        "hops_p99_ms": {
            "sample_to_harness_kernel": _p99_ms((arrival - sample_t)[ok]),
            "harness_kernel_to_first_cycle_wake": _p99_ms((first_wake - arrival)[ok]),
            "first_wake_to_can_send": _p99_ms((c_tx[jj] - first_wake)[ok]),
        },
    }
    # states whose sample is not named: unknown, or out of contact (F = 0: which zero, the value cannot say)
    unknown_ticks = st_t[in_trials & (sample_t < 0)]
    out["any_sample"] = _any_sample(force, windows, sample_t[ok], c_rx[jj][ok], window[ok], unknown_ticks)
    return out


def _any_sample(force: np.ndarray, windows, carried_t: np.ndarray, answer_rx: np.ndarray,
                carried_window: np.ndarray, unknown_ticks: np.ndarray) -> dict:
    """Every world sample in contact during a trial, answered by the first state of the same trial that
    carries it or a newer sample: includes the wait for the next state.  A sample is left out (counted)
    where a state whose sample is not named (unknown, or F = 0) may have answered it first: between the
    two named states around that state's tick."""
    ft = force["t_ns"].astype(np.int64)
    f_window = _window_index(ft, windows)
    keep = (f_window >= 0) & (force["fx_N"] != 0.0)
    ft, f_window = ft[keep], f_window[keep]
    lat, unanswered, unsure = [], 0, 0
    for k in range(len(windows)):
        mine = carried_window == k
        ct, crx = carried_t[mine], answer_rx[mine]
        order = np.argsort(ct, kind="stable")
        ct, crx = ct[order], crx[order]
        # a state carrying a newer sample may be answered first: the earliest answer among them counts
        crx_min = np.minimum.accumulate(crx[::-1])[::-1]
        samples = ft[f_window == k]
        idx = np.searchsorted(ct, samples, "left")
        ok = idx < len(ct)
        # samples in an interval (named state before, named state after] that holds an unnamed state's tick
        bad_intervals = np.unique(np.searchsorted(ct, unknown_ticks, "left"))
        sure = ok & ~np.isin(idx, bad_intervals)
        lat.append(crx_min[idx[sure]] - samples[sure])
        unanswered += int(np.count_nonzero(~ok))
        unsure += int(np.count_nonzero(ok & ~sure))
    lat_all = np.concatenate(lat) if lat else np.zeros(0, np.int64)
    return _stats_ms(lat_all) | {"samples": int(len(ft)), "unanswered_in_the_trial": unanswered,
                                 "left_out_near_an_unnamed_state": unsure}


def _p50_ms(x: np.ndarray) -> float | None:
    return float(np.percentile(x, 50) / 1e6) if len(x) else None


def _p99_ms(x: np.ndarray) -> float | None:
    return float(np.percentile(x, 99) / 1e6) if len(x) else None
