"""``rcbench export``: every export read back with its own library (pandas or csv, pyarrow, python-can's
LogReader) and compared, count and values, with the MCAP read by the plain ``mcap`` reader; recordings of
an older layout, bad and truncated files, ``rcbench simulate``'s file, the options' errors."""

import argparse
import csv
import json
import struct
import time

import can
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.reader import RecordingError
from rcbench.harness.commands.export import add_arguments, read_tables, run, table_file_stem
from rcbench.harness.recording.recorder import Recorder
from rcbench.protocols import crane
from rcbench.protocols.backplane import SampleLayout

N = 300


def _cycle(k, t):
    return dict(zip(rs.CONTROL_CYCLE.names, (t, k, k * 0.004, 0.1, 0.01, 0.09, 0.4 + k * 1e-4, 0.4 + k * 1e-4, 0.09,
                                              12.5 + k / 7, 12.0, 0.02, 0.02, 0.35, 0.019, 0.002, 2, 0, 0)))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("exp") / "run.mcap"
    with Recorder(path, None, {}, {}, lossless=True) as rec:
        rec.trial_start("A", {"v_peak_mps": 0.15})
        t0 = time.monotonic_ns()
        for k in range(N):
            t = t0 + k * 4_000_000
            rec.timing(cycle=k, scheduled_ns=t - 10_000, wake_ns=t, compute_ns=150_000, cpu_ns=140_000, overrun=0)
            rec.cycle(**_cycle(k, t))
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
    assert [float(r["force_N"]) for r in cycles] == [_cycle(k, 0)["force_N"] for k in range(N)]   # exact round trip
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
    assert cyc["force_N"].tolist() == [_cycle(k, 0)["force_N"] for k in range(N)]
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


# --- recordings of another layout, bad files, options --------------------------------------------------

#: /crane/can/CraneStatus as DBC 1.0 recorded it: fewer signals, so another record size than today's
OLD_STATUS = SampleLayout("can_CraneStatus", (("t_ns", "q"), ("State", "d"), ("AliveCounter", "d"), ("Crc", "d"),
                                              ("crc_ok", "B")), finite=False)


def _write_mcap(path, status_schema: bytes, n=20):
    """An MCAP by the plain mcap writer: /control/cycle (today's layout), /events and an old-size
    /crane/can/CraneStatus whose schema text is ``status_schema``."""
    cyc = rs.TOPIC_BY_NAME["/control/cycle"]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        s_cyc = w.register_schema(cyc.schema_name, "ros1msg", cyc.schema_bytes)
        s_st = w.register_schema("rcbench/can/CraneStatus", "ros1msg", status_schema)
        s_ev = w.register_schema("foxglove.Log", "jsonschema", json.dumps(rs.FOXGLOVE_LOG_SCHEMA).encode())
        c_cyc = w.register_channel("/control/cycle", "ros1", s_cyc)
        c_st = w.register_channel("/crane/can/CraneStatus", "ros1", s_st)
        c_ev = w.register_channel("/events", "json", s_ev)
        for k in range(n):
            t = 1_000_000_000 + k * 4_000_000
            w.add_message(c_cyc, log_time=t, publish_time=t, data=rs.CONTROL_CYCLE.pack(*_cycle(k, t).values()))
            w.add_message(c_st, log_time=t + 1, publish_time=t + 1, data=OLD_STATUS.pack(t, 2.0, k % 16, 7.0, 1))
        w.add_message(c_ev, log_time=t, publish_time=t, data=rs.foxglove_log(t, "info", "hello", "test"))
        w.finish()
    return path


def test_an_older_can_layout_is_decoded_with_the_files_schema(tmp_path, capsys):
    assert OLD_STATUS.size != rs.TOPIC_BY_NAME["/crane/can/CraneStatus"].layout.size
    src = _write_mcap(tmp_path / "old.mcap", OLD_STATUS.ros1msg_schema().encode())
    assert _export(src, "--csv", tmp_path / "csv") == 0
    assert "warning" not in capsys.readouterr().err
    rows = _read_csv(tmp_path / "csv" / "crane.can.CraneStatus.csv")
    assert list(rows[0]) == ["log_time_ns", "t_ns", "State", "AliveCounter", "Crc", "crc_ok"]
    assert [float(r["AliveCounter"]) for r in rows] == [k % 16 for k in range(20)]
    assert len(_read_csv(tmp_path / "csv" / "control.cycle.csv")) == 20


def test_a_can_topic_of_another_record_size_is_skipped_with_one_warning(tmp_path, capsys):
    # the schema says today's layout but the messages are DBC 1.0's: neither describes them
    today = rs.TOPIC_BY_NAME["/crane/can/CraneStatus"].schema_bytes
    src = _write_mcap(tmp_path / "bad.mcap", today)
    assert _export(src, "--csv", tmp_path / "csv") == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "layout of this file's /crane/can/CraneStatus differs from this rcbench's" in err[0]
    assert err[0].endswith("not exported")
    index = {r["topic"]: r for r in _read_csv(tmp_path / "csv" / "topics.csv")}
    assert set(index) == {"/control/cycle", "/events"}
    assert int(index["/control/cycle"]["rows"]) == 20 and index["/control/cycle"]["schema"] == "rcbench/ControlCycle"
    assert set(read_tables(src)) == {"/control/cycle", "/events"}


def test_not_mcap_empty_folder_and_truncated_files(recording, tmp_path, capsys):
    not_mcap = tmp_path / "design.json"
    not_mcap.write_text('{"robot": {}}')
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for bad in (not_mcap, empty):
        with pytest.raises(RecordingError, match="not an MCAP file"):
            _export(bad, "--csv", tmp_path / "x")
        with pytest.raises(ValueError, match="not an MCAP file"):
            read_tables(bad)
    with pytest.raises(FileNotFoundError, match="recording is not a file"):
        _export(tmp_path, "--csv", tmp_path / "x")
    with pytest.raises(FileNotFoundError, match="recording not found"):
        _export(tmp_path / "nope.mcap", "--csv", tmp_path / "x")
    # through the CLI: one line, exit 2
    from rcbench.harness.commands.cli import main

    capsys.readouterr()
    assert main(["export", str(not_mcap), "--csv", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcbench export: error: ") and "Traceback" not in err and len(err.splitlines()) == 1
    # truncated: what it holds, with a warning
    data = recording.read_bytes()
    full = _mcap(recording)
    for fraction in (0.3, 0.6, 0.9):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        assert _export(cut, "--csv", tmp_path / cut.stem) == 0
        warned = "truncated" in capsys.readouterr().err
        tables = read_tables(cut)
        # no warning only if the cut is in the summary section, after every message
        counts = {t: len(v["log_time_ns"]) for t, v in tables.items()}
        assert warned or fraction > 0.8 and counts == {t: len(v) for t, v in full.items()}
        assert set(tables) <= set(full) and (tables or fraction < 0.5)
        for topic, table in tables.items():           # every topic: a prefix of the full recording's
            n = len(table["log_time_ns"])
            assert table["log_time_ns"].tolist() == [t for t, _ in full[topic][:n]]
            assert len(_read_csv(tmp_path / cut.stem / f"{table_file_stem(topic)}.csv")) == n
        assert sum(len(t["log_time_ns"]) for t in tables.values()) <= sum(map(len, full.values()))


def test_simulate_recording_exports_as_tables(tmp_path):
    from rcbench.harness.commands import simulate
    runs = simulate.run_all(groups=("paper",))
    src = simulate.write_mcap(runs, tmp_path / "simulate.mcap", {})
    assert _export(src, "--csv", tmp_path / "csv") == 0
    rows = _read_csv(tmp_path / "csv" / "simulate.paper_simulation.csv")
    assert list(rows[0]) == ["log_time_ns", *simulate.SIM_SAMPLE.names]
    force = runs["paper_simulation"].signals()["force_N"]
    assert len(rows) == len(force) and [float(r["force_N"]) for r in rows] == [float(v) for v in force]
    index = _read_csv(tmp_path / "csv" / "topics.csv")
    assert [r["schema"] for r in index] == ["rcbench/SimSample"]


def test_topic_without_slash_and_unknown_topic(recording, tmp_path):
    assert _export(recording, "--csv", tmp_path / "a", "--topic", "control/cycle") == 0
    assert [r["topic"] for r in _read_csv(tmp_path / "a" / "topics.csv")] == ["/control/cycle"]
    assert len(_read_csv(tmp_path / "a" / "control.cycle.csv")) == N
    with pytest.raises(ValueError, match=r"--topic control/cylce: no such topic .*/control/cycle"):
        _export(recording, "--csv", tmp_path / "b", "--topic", "control/cylce")
    assert not (tmp_path / "b").exists()


def test_can_alone_and_can_with_topic(recording, tmp_path):
    assert _export(recording, "--can", tmp_path / "a.log") == 0
    assert _export(recording, "--csv", tmp_path / "c", "--topic", "/trial", "--can", tmp_path / "b.log") == 0
    assert len(list(can.LogReader(str(tmp_path / "b.log")))) == N + N // 3
    assert [r["topic"] for r in _read_csv(tmp_path / "c" / "topics.csv")] == ["/trial"]


def test_output_path_that_is_a_file_is_refused_first(recording, tmp_path):
    f = tmp_path / "afile"
    f.write_text("")
    for flag in ("--csv", "--parquet"):
        with pytest.raises(ValueError, match=f"{flag}: .*afile is a file; give a folder"):
            _export(tmp_path / "missing.mcap", flag, f)          # before the recording is even looked at
        with pytest.raises(ValueError, match="afile is a file; give a folder"):
            _export(recording, flag, f / "sub")
    folder = tmp_path / "frames.log"
    folder.mkdir()
    with pytest.raises(ValueError, match="--can: .*frames.log is a folder"):
        _export(recording, "--can", folder)


def test_parquet_has_the_topics_index(recording, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    assert _export(recording, "--parquet", tmp_path) == 0
    index = pq.read_table(tmp_path / "topics.parquet").to_pylist()
    assert [r["topic"] for r in index] == sorted(_mcap(recording))
    cyc = next(r for r in index if r["topic"] == "/control/cycle")
    assert cyc == {"topic": "/control/cycle", "file": "control.cycle.parquet", "rows": N,
                   "schema": "rcbench/ControlCycle"}
