"""Recorder round trip, read back independently (plain mcap reader + struct), and kill resilience."""

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.recorder import Recorder, default_metadata
from rcbench.protocols.backplane import BackplaneConfig, WIRE_EVENT, open_session, payload_digest
from rcbench.protocols.iiwa import IIWA_TRUTH
from foxglove_ws import WsClient

CYCLE_FMT = "<qq" + "d" * 14 + "BBB"       # written out here on purpose: not taken from the schema module


def _cycle_values(k, t):
    return dict(zip(rs.CONTROL_CYCLE.names, (t, k, k * 0.004, 0.1, 0.01, 0.09, 0.4 + k * 1e-4, 0.4 + k * 1e-4, 0.09, 12.5,
                                              12.0, 0.02, 0.02, 0.35, 0.019, 0.002, 2, 0, 0)))


def test_round_trip_independent_reader(tmp_path):
    path = tmp_path / "r.mcap"
    meta = default_metadata({"parameters": {"K_e": 200.0}})
    rec = Recorder(path, None, meta, {"suite.toml": b"name = 'x'\n", "crane.dbc": b"VERSION \"\"\n"})
    rec.start()
    rec.trial_start("A", {"v_peak_mps": 0.15})
    t0 = time.monotonic_ns()
    pose = struct.pack("<6d", 575.87, 0.05, 397.56, 3.14159, 0.0, 3.14159)
    for k in range(200):
        t = t0 + k * 4_000_000
        rec.udp_tx(t + 1000, 30002, pose)
        rec.can_tx(t + 2000, 0x101, bytes([k & 0xFF] * 8))
        rec.timing(cycle=k, scheduled_ns=t - 10_000, wake_ns=t, compute_ns=150_000, cpu_ns=140_000, overrun=1 if k == 7 else 0)
        rec.cycle(**_cycle_values(k, t))
    rec.event("warning", "force high", force_N=80.5)
    rec.trial_end("A", {"stop_reason": None})
    stats = rec.close()
    assert stats.frames_dropped == 0 and stats.frames_sent == 200 * 4 + 3 + 1   # + the final stats frame

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == stats.messages_written
        by_topic = {c.topic: c for c in summary.channels.values()}
        schema = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert by_topic["/control/cycle"].message_encoding == "ros1"
        assert schema["/control/cycle"].encoding == "ros1msg"
        assert schema["/control/cycle"].data.decode().splitlines()[:2] == ["int64 t_ns", "int64 cycle"]
        assert schema["/wire/udp/tx"].data.decode().splitlines()[-1] == "uint8[] data"
        assert schema["/events"].name == "foxglove.Log" and schema["/events"].encoding == "jsonschema"
        assert by_topic["/events"].message_encoding == "json"
        assert summary.chunk_indexes and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        cycles, udp, can, timing, trial, events = [], [], [], [], [], []
        for sch, ch, msg in reader.iter_messages():
            if ch.topic == "/control/cycle":
                cycles.append((msg.log_time, struct.unpack(CYCLE_FMT, msg.data)))
            elif ch.topic == "/wire/udp/tx":
                t_ns, port, digest, n = struct.unpack_from("<qIQI", msg.data)
                udp.append((t_ns, port, digest, msg.data[24:24 + n]))
                assert len(msg.data) == 24 + n
            elif ch.topic == "/wire/can/tx":
                can.append(struct.unpack_from("<qIQI", msg.data))
            elif ch.topic == "/control/timing":
                timing.append(struct.unpack("<qqqqqB", msg.data))
            elif ch.topic == "/trial":
                trial.append(json.loads(msg.data))
            elif ch.topic == "/events":
                events.append(json.loads(msg.data))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    assert len(cycles) == 200
    assert cycles[5][1] == tuple(_cycle_values(5, t0 + 5 * 4_000_000).values())
    offset = int(metadata["recording"]["monotonic_to_utc_offset_ns"])
    assert cycles[5][0] == t0 + 5 * 4_000_000 + offset               # log time = the cycle's t_ns, in UTC
    assert abs(offset - (time.time_ns() - time.monotonic_ns())) < 50_000_000
    assert metadata["clock"]["monotonic_to_utc_offset_ns"] == str(offset)
    assert int(metadata["clock"]["drift_checks"]) >= 1 and abs(int(metadata["clock"]["max_drift_ns"])) < 1_000_000
    assert udp[0][1:] == (30002, payload_digest(pose), pose)
    assert can[3][1] == 0x101 and can[3][2] == payload_digest(bytes([3] * 8))
    assert [t[5] for t in timing].count(1) == 1 and timing[7][5] == 1 and timing[7][4] == 140_000
    assert [r["kind"] for r in trial] == ["start", "end"] and trial[0]["spec"] == {"v_peak_mps": 0.15}
    assert events[0]["level"] == 3 and events[0]["name"] == "harness" and "force high" in events[0]["message"]
    assert set(events[0]["timestamp"]) == {"sec", "nsec"}
    assert attachments == {"suite.toml": b"name = 'x'\n", "crane.dbc": b"VERSION \"\"\n"}
    assert metadata["parameters"] == {"K_e": "200.0"}
    assert {"host", "python", "versions", "git", "recording", "recorder_stats"} <= set(metadata)
    assert metadata["recorder_stats"]["frames_dropped"] == "0"


@pytest.mark.slow
def test_sigkill_of_writer_keeps_all_but_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    rec = Recorder(path, None, {}, {}, flush_period_s=0.5)
    rec.start()
    deadline = time.monotonic() + 2.5
    k = 0
    while time.monotonic() < deadline:
        rec.cycle(**_cycle_values(k, time.monotonic_ns()))
        k += 1
        time.sleep(0.001)
    kill_ns = time.monotonic_ns()
    os.kill(rec.writer_pid, signal.SIGKILL)
    time.sleep(0.2)
    # the control side keeps going: no exception, drops counted
    for j in range(50):
        rec.cycle(**_cycle_values(k + j, time.monotonic_ns()))
    stats = rec.close()
    assert stats.frames_dropped >= 50
    # everything older than ~1 s before the kill is on disk, read by an independent streaming reader
    times = []
    cycle_channels = set()
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if type(r).__name__ == "Channel" and r.topic == "/control/cycle":
                    cycle_channels.add(r.id)
                elif type(r).__name__ == "Message" and r.channel_id in cycle_channels:
                    times.append(struct.unpack_from("<qq", r.data))
        except Exception:
            pass      # the file ends mid-record or without a footer: what came before counts
    assert times, "nothing readable"
    ts = [t for t, _ in times]
    cycles = sorted(c for _, c in times)
    assert max(ts) >= kill_ns - 1_000_000_000
    assert cycles == list(range(len(cycles)))          # no gap: every cycle up to the last flushed one


@pytest.mark.slow
def test_sigkill_of_harness_leaves_a_complete_file(tmp_path):
    path = tmp_path / "harness_killed.mcap"
    script = textwrap.dedent(f"""
        import time, sys
        from rcbench.harness.recording import schema as rs
        from rcbench.harness.recording.recorder import Recorder
        rec = Recorder({str(path)!r}, None, {{}}, {{}})
        rec.start()
        print(rec.writer_pid, flush=True)
        k = 0
        while True:
            t = time.monotonic_ns()
            rec.cycle(**dict(zip(rs.CONTROL_CYCLE.names, (t, k, 0.0, *([0.0] * 13), 0, 0, 0))))
            k += 1
            time.sleep(0.002)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        writer_pid = int(proc.stdout.readline())
        time.sleep(1.5)
        proc.kill()
        proc.wait(timeout=10)
        for _ in range(100):      # the writer sees EOF, finishes the file and exits
            try:
                os.kill(writer_pid, 0)
                time.sleep(0.1)
            except ProcessLookupError:
                break
        else:
            os.kill(writer_pid, signal.SIGKILL)
            pytest.fail("writer did not exit after the harness died")
    finally:
        if proc.poll() is None:
            proc.kill()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()          # complete: footer and summary present
    cid = next(c.id for c in summary.channels.values() if c.topic == "/control/cycle")
    assert summary.statistics.channel_message_counts[cid] > 300


@pytest.mark.slow
def test_full_pipe_drops_and_counts_without_blocking(tmp_path):
    rec = Recorder(tmp_path / "stall.mcap", None, {}, {}, pipe_size=65536)
    rec.start()
    os.kill(rec.writer_pid, signal.SIGSTOP)       # a stalled writer
    try:
        worst = 0.0
        for k in range(5000):
            t0 = time.perf_counter()
            rec.cycle(**_cycle_values(k, time.monotonic_ns()))
            worst = max(worst, time.perf_counter() - t0)
        assert rec.dropped > 0
        assert worst < 0.05          # never blocked (a generous bound: no write ever waits for the writer)
    finally:
        os.kill(rec.writer_pid, signal.SIGCONT)
    stats = rec.close()
    assert stats.frames_dropped == rec.dropped > 0
    with open(tmp_path / "stall.mcap", "rb") as f:
        reader = make_reader(f)
        logs = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/events"])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert any("dropped" in e["message"] for e in logs)
    assert int(meta["recorder_stats"]["frames_dropped"]) == stats.frames_dropped


@pytest.mark.slow
def test_zenoh_telemetry_recorded_one_message_per_sample_at_its_own_stamp(tmp_path):
    bp = BackplaneConfig(bench="rec-test-zenoh", base_port=17300)
    rec = Recorder(tmp_path / "z.mcap", bp, {}, {})
    rec.start()
    session = open_session(bp, "iiwa")
    try:
        keys = bp.keys
        pub_rx = session.declare_publisher(keys.wire_rx("iiwa"))
        pub_ev = session.declare_publisher(keys.events("iiwa"))
        time.sleep(1.0)     # discovery
        sent = []
        for k in range(20):
            t = time.monotonic_ns()
            payload = WIRE_EVENT.pack(t, 30002, 48, 1234 + k, 0)
            pub_rx.put(payload)
            sent.append(payload)
            time.sleep(0.01)
        pub_ev.put(json.dumps({"t_ns": time.monotonic_ns(), "level": "warning", "emulator": "iiwa",
                               "message": "datagram ignored", "length": 47}))
        session.put(keys.truth("iiwa"), b"\x01\x02\x03")
        # a raw topic with a layout (the iiwa's truth, batched by the emulator): each sample a raw message
        # at its own time, and decoded to /iiwa/truth
        t_truth = time.monotonic_ns()
        truths = [IIWA_TRUTH.pack(t_truth - (2 - k) * 4_000_000, *([0.1 * k] * 11), 1) for k in range(2)]
        session.put(keys.truth("iiwa"), b"".join(truths))
        # a batch (SampleBatch: several samples in one put): each sample at its own time on the timeline
        t_batch = time.monotonic_ns()
        batch = [WIRE_EVENT.pack(t_batch - (5 - k) * 10_000_000, 30002, 48, 9000 + k, 0) for k in range(5)]
        pub_rx.put(b"".join(batch))
        time.sleep(0.5)
    finally:
        session.close()
    stats = rec.close()
    assert stats.zenoh_samples >= 23
    got, logs, raw, batched, decoded = [], [], [], [], []
    with open(tmp_path / "z.mcap", "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        offset = int(metadata["recording"]["monotonic_to_utc_offset_ns"])
        for sch, ch, msg in reader.iter_messages():
            if ch.topic == "/emulator/iiwa/wire_rx" and msg.data in batch:
                assert msg.log_time - offset == struct.unpack_from("<q", msg.data)[0]   # its own stamp
                batched.append(msg.data)
            elif ch.topic == "/emulator/iiwa/wire_rx":
                got.append(msg.data)
                assert msg.log_time - offset == struct.unpack_from("<q", msg.data)[0]   # its own stamp too
            elif ch.topic == "/emulator/iiwa/events":
                assert sch.name == "foxglove.Log"
                logs.append(json.loads(msg.data))
            elif ch.topic == "/emulator/iiwa/truth":
                raw.append(msg.data)
                if len(msg.data) > 4 + len(keys.truth("iiwa")) + 4 + 3:
                    assert msg.log_time - offset == struct.unpack_from("<q", msg.data, 4 + len(keys.truth("iiwa")) + 4)[0]
            elif ch.topic == "/iiwa/truth":
                decoded.append(msg.data)
    assert got == sent                                           # stored verbatim
    assert batched == batch                                      # one message per sample
    assert logs[0]["level"] == 3 and logs[0]["name"] == "iiwa" and '"length": 47' in logs[0]["message"]
    # the 3-byte blob is kept as it came (counted, not decoded); the batch is one message per sample
    assert sorted(raw) == sorted([rs.encode_raw(bp.keys.truth("iiwa"), b"\x01\x02\x03")] + [
        rs.encode_raw(bp.keys.truth("iiwa"), t) for t in truths])
    assert decoded == truths
    assert metadata["recorder_stats"]["zenoh_size_mismatches"] == "1"


def test_wall_clock_offset_and_drift_report():
    from rcbench.harness.recording.recorder import WallClock

    clock = WallClock(warn_ns=1_000_000)
    assert abs(clock.offset_ns - (time.time_ns() - time.monotonic_ns())) < 50_000_000
    assert clock.check() is None                      # no drift on a quiet host
    clock.offset_ns -= 2_500_000                      # as if the wall clock had been stepped by +2.5 ms
    drift = clock.check()
    assert drift is not None and 2_000_000 < drift < 3_000_000
    assert clock.check() is None                      # reported once per further millisecond
    assert clock.metadata()["max_drift_ns"] == str(clock.max_drift_ns) and clock.checks == 3


def test_decoded_channels_beside_the_raw_records(tmp_path):
    """iiwa datagrams and CAN frames decoded in the writer process (the raw records stay byte-exact),
    events copied to /log with UTC timestamps, the 3D scene at ~30 Hz."""
    from rcbench.protocols import crane

    path = tmp_path / "d.mcap"
    state = [0.1 * j for j in range(7)] + [1.0 + j for j in range(7)] + [-0.5 * j for j in range(7)] + \
        [-12.5, 1.0, 2.0, 0.1, 0.2, 0.3]
    status = crane.CraneStatus(crane.CraneState.REMOTE_ACTIVE, crane.FaultBits(0), crane.LimitBits(0), 0, 0, True, 5)
    command = crane.encode_command(0, 2500, -100, True, 3)
    rec = Recorder(path, None, {}, {})
    rec.start()
    t0 = time.monotonic_ns()
    n = 100
    for k in range(n):
        t = t0 + k * 4_000_000
        rec.udp_rx(t, 30008, struct.pack("<27d", *state))
        rec.udp_tx(t + 1000, 30002, struct.pack("<6d", 575.0, 0.5, 397.5, 3.1, 0.0, 3.1))
        rec.can_tx(t + 2000, 0x120, command)
        rec.can_rx(t + 3000, 0x121, crane.encode_status(status))
        rec.cycle(**_cycle_values(k, t))
    rec.can_rx(t0, 0x121, command[:7] + bytes([command[7] ^ 0xFF]))   # bad CRC: decoded, crc_ok = 0
    rec.event("info", "hello")
    stats = rec.close()
    assert stats.frames_dropped == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        offset = int(next(m for m in reader.iter_metadata() if m.name == "recording").metadata[
            "monotonic_to_utc_offset_ns"])
        msgs = {}
        for sch, ch, msg in reader.iter_messages(log_time_order=False):
            msgs.setdefault(ch.topic, []).append((sch, msg))
    schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    st = struct.unpack(rs.IIWA_STATE._struct.format, msgs["/iiwa/state"][0][1].data)
    assert len(msgs["/iiwa/state"]) == n and st[0] == t0 and list(st[1:28]) == state
    assert list(st[28:34]) == [-w for w in state[21:27]]                   # the scheme's sign
    assert "# monotonic ns" in schemas["/iiwa/state"].data.decode()       # units/descriptions as comments
    cmd = rs.IIWA_COMMAND.unpack(msgs["/iiwa/command"][0][1].data)
    assert cmd[1:4] == pytest.approx((0.575, 0.0005, 0.3975))
    names = rs.TOPIC_BY_NAME["/crane/can/CraneCommand"].layout.names
    c = dict(zip(names, struct.unpack(rs.TOPIC_BY_NAME["/crane/can/CraneCommand"].layout._struct.format,
                                      msgs["/crane/can/CraneCommand"][0][1].data)))
    assert c["TrolleySpeedRef_pct"] == pytest.approx(25.0) and c["HoistSpeedRef_pct"] == pytest.approx(-1.0)
    assert c["Enable"] == 1 and c["crc_ok"] == 1
    status_layout = rs.TOPIC_BY_NAME["/crane/can/CraneStatus"].layout
    decoded = [dict(zip(status_layout.names, status_layout.unpack(m.data))) for _, m in msgs["/crane/can/CraneStatus"]]
    assert decoded[0]["State"] == int(crane.CraneState.REMOTE_ACTIVE) and decoded[0]["AliveCounter"] == 5
    assert [d["crc_ok"] for d in decoded].count(0) == 1 and len(decoded) == n + 1
    assert len(msgs["/wire/can/rx"]) == n + 1                              # raw records all kept
    (_, raw_log), = msgs["/events"]
    (_, utc_log), = msgs["/log"]
    a, b = json.loads(raw_log.data), json.loads(utc_log.data)
    to_ns = lambda d: d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"]   # noqa: E731
    assert to_ns(b) == to_ns(a) + offset and b["message"] == a["message"] == "hello"
    scene = msgs.get("/scene/transforms", [])
    if scene:                                                              # foxglove-sdk installed
        assert schemas["/scene/transforms"].name == "foxglove.FrameTransforms"
        assert schemas["/scene/transforms"].encoding == "protobuf"
        assert abs(len(scene) - (n * 4 / 33 + 1)) <= 2                      # ~30 Hz over the cycles
        assert len(msgs["/scene/entities"]) == len(scene)


def _listening_addresses(port):
    out = set()
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if int(p, 16) == port and state == "0A":
            out.add(".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return out


def test_live_server_serves_the_recorded_channels_on_loopback(tmp_path):
    rec = Recorder(tmp_path / "live.mcap", None, {}, {}, live_port=0)
    rec.start()
    try:
        port = int(rec.live_url.rsplit(":", 1)[1])
        assert rec.live_url.startswith("ws://127.0.0.1:") and _listening_addresses(port) == {"127.0.0.1"}
        t0 = time.monotonic_ns()
        rec.cycle(**_cycle_values(0, t0))
        rec.flush()
        ws = WsClient(port)
        assert ws.status.startswith("HTTP/1.1 101")
        channels = {}
        deadline = time.monotonic() + 10
        while "/control/cycle" not in channels and time.monotonic() < deadline:
            op, data = ws.frame()
            if op == 1:
                body = json.loads(data)
                if body.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in body["channels"]})
        cycle = channels["/control/cycle"]
        assert cycle["schemaName"] == "rcbench/ControlCycle" and cycle["encoding"] == "ros1"
        ws.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": cycle["id"]}]})
        time.sleep(0.3)
        sent = [_cycle_values(k, t0 + k * 4_000_000) for k in range(1, 30)]
        for values in sent:
            rec.cycle(**values)
        rec.flush()
        got = None
        while got is None and time.monotonic() < deadline:
            op, data = ws.frame()
            if op == 2 and data[0] == 1:
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                got = (sub, log_time, struct.unpack(CYCLE_FMT, data[13:]))
        assert got is not None and got[0] == 7 and got[2] in [tuple(v.values()) for v in sent]
        assert abs(got[1] - time.time_ns()) < 60e9                    # UTC log time
    finally:
        rec.close()
