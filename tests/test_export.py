"""``rcbench export``: every export read back with its own library (pandas or csv, pyarrow, python-can's
LogReader) and compared, count and values, with the MCAP read by the plain ``mcap`` reader."""

import argparse
import csv
import struct
import time

import can
import pytest
from mcap.reader import make_reader

from rcbench.harness.export_cmd import add_arguments, run, table_file_stem
from rcbench.harness.recorder import Recorder
from rcbench.protocols import crane

N = 300


def _cycle(k, t):
    return (t, k, k * 0.004, 0.1, 0.01, 0.09, 0.4 + k * 1e-4, 0.4 + k * 1e-4, 0.09, 12.5 + k / 7, 12.0, 0.02, 0.02,
            0.35, 0.019, 0.002, 2, 0, 0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("exp") / "run.mcap"
    with Recorder(path, None, {}, {}, lossless=True) as rec:
        rec.trial_start("A", {"v_peak_mps": 0.15})
        t0 = time.monotonic_ns()
        for k in range(N):
            t = t0 + k * 4_000_000
            rec.timing(k, t - 10_000, t, 150_000, 140_000, 0)
            rec.cycle(*_cycle(k, t))
            rec.udp_tx(t + 1000, 30002, struct.pack("<6d", 575.0 + k, 0, 397.0, 3.14, 0, 3.14))
            rec.can_tx(t + 2000, 0x120, crane.encode_command(k, -k, 0, True, k % 16))
            if k % 3 == 0:
                rec.can_rx(t + 3000, 0x122, bytes([k % 256, 1, 2, 3, 4, 5, 6, 7]))
        rec.event("warning", "force | high", force_N=80.5)
        rec.trial_end("A", {"stop_reason": "|F| = 130 N > 120 N"})
    return path


def _mcap(path):
    """topic -> [(log_time, data)], by the reference reader; the protobuf scene topics (not tables) left out."""
    out = {}
    with open(path, "rb") as f:
        for sch, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            if sch.encoding != "protobuf":
                out.setdefault(ch.topic, []).append((msg.log_time, msg.data))
    return out


def _export(*argv):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return run(p.parse_args([str(a) for a in argv]))


def _read_csv(path):
    try:
        import pandas as pd
    except ImportError:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    return pd.read_csv(path).to_dict("records")


def test_csv_has_every_topic_with_its_counts_and_values(recording, tmp_path):
    assert _export(recording, "--csv", tmp_path) == 0
    ref = _mcap(recording)
    index = {r["topic"]: r for r in _read_csv(tmp_path / "topics.csv")}
    assert set(index) == set(ref)
    for topic, msgs in ref.items():
        rows = _read_csv(tmp_path / f"{table_file_stem(topic)}.csv")
        assert len(rows) == len(msgs) == int(index[topic]["rows"]), topic
        assert [int(r["log_time_ns"]) for r in rows] == [t for t, _ in msgs]
    cycles = _read_csv(tmp_path / "control.cycle.csv")
    assert [float(r["force_N"]) for r in cycles] == [_cycle(k, 0)[9] for k in range(N)]   # exact round trip
    can_tx = _read_csv(tmp_path / "wire.can.tx.csv")
    assert [r["data_hex"] for r in can_tx] == [m[-8:].hex() for _, m in ref["/wire/can/tx"]]
    events = _read_csv(tmp_path / "events.csv")
    assert events[0]["level_name"] == "WARNING" and events[0]["message"].startswith("force | high")


def test_parquet_round_trip(recording, tmp_path):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    assert _export(recording, "--parquet", tmp_path) == 0
    ref = _mcap(recording)
    for topic, msgs in ref.items():
        df = pd.read_parquet(tmp_path / f"{table_file_stem(topic)}.parquet")
        assert len(df) == len(msgs) and df["log_time_ns"].tolist() == [t for t, _ in msgs]
    cyc = pd.read_parquet(tmp_path / "control.cycle.parquet")
    assert cyc["force_N"].tolist() == [_cycle(k, 0)[9] for k in range(N)]
    assert str(cyc["crane_state"].dtype) == "uint8"


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_can_log_read_back_by_python_can(recording, tmp_path, suffix):
    out = tmp_path / f"can{suffix}"
    assert _export(recording, "--can", out) == 0
    ref = _mcap(recording)
    expected = sorted([(t, 0, d) for t, d in ref["/wire/can/tx"]] + [(t, 1, d) for t, d in ref["/wire/can/rx"]])
    frames = list(can.LogReader(str(out)))
    assert len(frames) == len(expected) == N + N // 3
    for f, (t, rx, data) in zip(frames, expected):
        (ident,) = struct.unpack_from("<I", data, 8)
        assert f.arbitration_id == ident and bytes(f.data) == data[-8:] and not f.is_extended_id
    t0 = expected[0][0] / 1e9
    offsets = [f.timestamp - frames[0].timestamp for f in frames]
    assert offsets == pytest.approx([t / 1e9 - t0 for t, _, _ in expected], abs=2e-5)
    if suffix != ".asc":                # ASC stores times relative to its start line
        assert frames[0].timestamp == pytest.approx(t0, abs=2e-5)
    if suffix in (".asc", ".blf"):
        assert [f.is_rx for f in frames] == [bool(rx) for _, rx, _ in expected]


def test_export_rejects_an_unknown_can_format(recording, tmp_path):
    with pytest.raises(ValueError, match="unsupported suffix"):
        _export(recording, "--can", tmp_path / "x.trc")
    with pytest.raises(ValueError, match="nothing to do"):
        _export(recording)
