"""``rcbench trials`` end to end: real emulator processes, real sockets and CAN frames, a real MCAP file.

A short suite (tests/data/short_suite.toml: the shipped suite's limits with one 6 s trial) keeps each run
near 15 s per attempt.  The verdicts are the data model's (tests/attempts.py): an INVALID attempt is
accepted only where the bench witness measured interference, and the claim is asserted on the valid
attempt that decided the trial.  Ports of these tests: Zenoh 17500-17590, UDP 34000-34199, CAN multicast
43400-43499.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rcbench.protocols import crane as crane_proto
from attempts import (assert_invalid_only_by_the_witness, attempts, deciding_attempt, skip_if_witnessed,
                      wait_for_trial_start)

SHORT_SUITE = Path(__file__).parent / "data" / "short_suite.toml"
pytestmark = pytest.mark.slow


def _trials_cmd(out: Path, bench: str, base_port: int, udp_base: int, can_port: int, *extra: str,
                suite: Path = SHORT_SUITE) -> list[str]:
    return [sys.executable, "-m", "rcbench", "trials", "--suite", str(suite), "--out", str(out),
            "--bench", bench, "--base-port", str(base_port), "--command-port", str(udp_base + 2),
            "--state-port", str(udp_base + 8), "--can-channel", f"udp_multicast:239.74.163.2:{can_port}", *extra]


def _analyze_json(path: Path) -> tuple[int, dict]:
    out = subprocess.run([sys.executable, "-m", "rcbench", "analyze", str(path), "--json", "--no-report"],
                         capture_output=True, text=True, timeout=120)
    return out.returncode, json.loads(out.stdout)


def _suite_with(tmp_path: Path, **supervisor: float) -> Path:
    text = SHORT_SUITE.read_text()
    for key, value in supervisor.items():
        lines = [f"{key} = {value}" if line.startswith(f"{key} =") else line for line in text.splitlines()]
        text = "\n".join(lines) + "\n"
    path = tmp_path / "suite.toml"
    path.write_text(text)
    return path


def _stop_reason(result: dict) -> str:
    return attempts(result, "short")[0]["stop_reason"] or ""


def test_short_suite_passes_records_everything_and_analyze_agrees(tmp_path):
    out = tmp_path / "run"
    run = subprocess.run(_trials_cmd(out, "e2e-pass", 17500, 34000, 43400, "--attempts", "2"), capture_output=True, text=True,
                         timeout=300)
    code, result = _analyze_json(out / "trials.mcap")
    # the witness sampled at >= 100 Hz through the run (steal, run-queue wait of every bench process)
    from rcbench.harness.recording.reader import load_recording

    witness = load_recording(out / "trials.mcap", topics=("/bench/witness", "/trial")).json["/bench/witness"]
    t = [w["t_ns"] for w in witness]
    assert len(t) >= 100 * (t[-1] - t[0]) / 1e9 * 0.9 and max(b - a for a, b in zip(t, t[1:])) < 100_000_000
    assert {"control", "harness-io", "recorder", "iiwa", "crane"} <= set(witness[-1]["runq_ns"])
    if len(os.sched_getaffinity(0)) >= 2:               # the control thread pinned to its CPU, as recorded
        pinned = sum(w.get("control_cpus") == [max(os.sched_getaffinity(0))] for w in witness)
        assert pinned > len(witness) / 2, (pinned, len(witness))   # (not before the harness places it, nor after)

    decided = deciding_attempt(result, "short")         # INVALID attempts only by the witness's evidence
    assert decided["status"] == "PASS", [c for c in decided["criteria"] if c["passed"] is False]
    assert run.returncode == 0 == code, run.stdout[-3000:] + run.stderr[-3000:]
    for name in ("trials.mcap", "report.md", "junit.xml", "trial_short.png"):
        assert (out / name).stat().st_size > 0, name
    assert "starting emulators" in run.stderr

    # the recording, read with the plain mcap reader (not rcbench's)
    with open(out / "trials.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        for topic in ("/control/cycle", "/control/timing", "/wire/udp/tx", "/wire/udp/rx", "/wire/can/tx",
                      "/wire/can/rx", "/trial", "/events", "/emulator/iiwa/wire_rx", "/emulator/crane/wire_rx",
                      "/plant/contact_force", "/plant/truth", "/bench/witness"):
            assert topic in topics, topic
        schemas = summary.schemas
        assert schemas[topics["/control/cycle"].schema_id].encoding == "ros1msg"
        assert schemas[topics["/events"].schema_id].name == "foxglove.Log"
        assert {a.name for a in reader.iter_attachments()} >= {"suite.toml", "crane.dbc"}
        assert {"host", "versions", "git", "suite"} <= {m.name for m in reader.iter_metadata()}
        udp_tx, can_tx, trial_records = [], [], []
        for _schema, channel, message in reader.iter_messages(topics=["/wire/udp/tx", "/wire/can/tx", "/trial"]):
            if channel.topic == "/wire/udp/tx":
                (n,) = struct.unpack_from("<I", message.data, 20)
                udp_tx.append(message.data[24:24 + n])
            elif channel.topic == "/wire/can/tx":
                (n,) = struct.unpack_from("<I", message.data, 20)
                can_tx.append(message.data[24:24 + n])
            else:
                trial_records.append(json.loads(message.data))
    # raw wire traffic as sent: 48-byte poses (6 float64 LE), CAN commands with a valid CRC
    assert udp_tx and all(len(p) == 48 for p in udp_tx)
    x_mm = [struct.unpack("<6d", p)[0] for p in udp_tx]
    assert max(x_mm) - min(x_mm) > 50.0                      # the robot moved tens of mm
    assert all(crane_proto.crc8(d[:7]) == d[7] for d in can_tx)
    assert [r["kind"] for r in trial_records] == ["start", "end"] * len(attempts(result, "short"))
    assert crane_proto.decode_command(can_tx[-1]).enable is False    # the crane disabled at the end

    # rcbench analyze gave the same verdicts from the file alone (above); the report has every attempt
    assert result["passed"] is True and result["exit_code"] == 0
    junit = (out / "junit.xml").read_text()
    assert 'failures="0"' in junit and 'classname="short"' in junit
    report = (out / "report.md").read_text()
    for criterion in decided["criteria"]:
        assert criterion["name"] in report

    # a file cut off mid-way still yields what it holds, with a warning
    data = (out / "trials.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    code, truncated = _analyze_json(cut)
    assert code == 1 and truncated["truncated"] is True and truncated["warnings"]
    assert truncated["trials"][0]["criteria"], "the first half of the trial is still judged"


def test_controller_stalled_15_ms_once_in_each_attempt_fails_on_its_overruns(tmp_path):
    """A 15 ms hang of the control process (SIGSTOP) in every attempt: no watchdog trip (30 ms), no
    interference the witness could see, so the attempt is valid and FAILs on its skipped deadlines."""
    out = tmp_path / "run"
    proc = subprocess.Popen(_trials_cmd(out, "e2e-hang", 17550, 34050, 43460, "--attempts", "2"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    stalled = 0
    try:
        while proc.poll() is None and stalled < 2:          # one stall in each of the 2 attempts
            if wait_for_trial_start(out / "trials.mcap", timeout_s=90, starts=stalled + 1, proc=proc):
                time.sleep(1.0)
                os.kill(proc.pid, signal.SIGSTOP)
                time.sleep(0.015)
                os.kill(proc.pid, signal.SIGCONT)
                stalled += 1
        proc.communicate(timeout=180)
    finally:
        proc.kill()
    code, result = _analyze_json(out / "trials.mcap")
    decided = deciding_attempt(result, "short")
    overruns = [c for c in decided["criteria"] if c["name"] == "loop_overruns"][0]
    # a 15 ms hang while the loop sleeps for deadline D wakes it 11-15 ms after D: D is served late and
    # the 2 or 3 deadlines after it are skipped, each counted (3 or more if it hung while computing)
    assert decided["status"] == "FAIL" and overruns["passed"] is False and overruns["measured"] >= 2, overruns
    watchdog = [c for c in decided["criteria"] if c["name"] == "watchdog_trips"][0]
    assert watchdog["measured"] == 0
    assert proc.returncode == 1 == code


def test_force_limit_stops_the_trial_safely(tmp_path):
    out = tmp_path / "run"
    run = subprocess.run(_trials_cmd(out, "e2e-force", 17510, 34010, 43410,
                                     suite=_suite_with(tmp_path, max_force_N=8.0)),
                         capture_output=True, text=True, timeout=180)
    code, result = _analyze_json(out / "trials.mcap")
    for attempt in attempts(result, "short"):           # every attempt stops on the force, valid or not
        assert "limit 8 N" in (attempt["stop_reason"] or "") and "|F| =" in attempt["stop_reason"]
    last = attempts(result, "short")[-1]
    if last["status"] == "INVALID":        # the claim (the stop) holds all the same; the attempt is no FAIL ...
        assert_invalid_only_by_the_witness(last)
        # ... but a hold after it stopped on the same 8 N limit (the payload swinging back) is the controllers'
        # FAIL unless witnessed (a stop outside the trials), and FAIL (exit 1) outranks no valid attempt (3)
        held_failed = any(p["status"] == "FAIL" for p in result.get("phase_stops", []))
        assert run.returncode == (1 if held_failed else 3) == code, result.get("phase_stops")
    else:
        assert last["status"] == "FAIL" and run.returncode == 1 == code
    with open(out / "trials.mcap", "rb") as f:
        frames = [m.data for _s, _c, m in make_reader(f).iter_messages(topics=["/wire/can/tx"])]
    last = [crane_proto.decode_command(d[24:32]) for d in frames[-3:]]
    assert all(c.refs == (0, 0, 0) for c in last) and last[-1].enable is False   # crane zeroed, then disabled


def test_emulator_killed_mid_trial_ends_it_safely_with_the_reason(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_trials_cmd(out, "e2e-kill", 17520, 34020, 43420), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_for_trial_start(out / "trials.mcap", timeout_s=60)
        time.sleep(1.0)
        subprocess.run(["pkill", "-KILL", "-f", "rcbench.emulators.plant --bench e2e-kill"], check=True)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    code, result = _analyze_json(out / "trials.mcap")
    assert "plant" in _stop_reason(result) and "liveliness" in _stop_reason(result)
    # a dead emulator ends the suite: one attempt, FAIL (or INVALID, by the witness's evidence only)
    (only,) = attempts(result, "short")
    if only["status"] == "INVALID":
        assert proc.returncode == 3 == code
    else:
        assert proc.returncode == 1 == code, stderr[-2000:]


def test_controller_hang_trips_the_crane_watchdog_and_the_verdict_says_so(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(_trials_cmd(out, "e2e-wd", 17530, 34030, 43430), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_for_trial_start(out / "trials.mcap", timeout_s=60)
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGSTOP)          # the controller hangs for 150 ms (5 watchdog windows)
        time.sleep(0.15)
        os.kill(proc.pid, signal.SIGCONT)
        proc.communicate(timeout=120)
    finally:
        proc.kill()
    code, result = _analyze_json(out / "trials.mcap")
    trial = attempts(result, "short")[0]
    if "WATCHDOG" not in (trial["stop_reason"] or ""):
        skip_if_witnessed(trial, f"stopped by {trial['stop_reason']!r}, not the PLC watchdog")
    assert "WATCHDOG" in (trial["stop_reason"] or "")     # the cycle after the hang names every violation
    watchdog = [c for c in trial["criteria"] if c["name"] == "watchdog_trips"][0]
    assert watchdog["passed"] is False and watchdog["measured"] >= 1
    if trial["status"] != "INVALID":      # the hang is the controller's: a valid attempt fails, exit 1
        assert trial["status"] == "FAIL" and proc.returncode == 1 == code


def test_real_hardware_path_needs_confirmation_and_prints_the_plan(tmp_path):
    run = subprocess.run([sys.executable, "-m", "rcbench", "trials", "--suite", str(SHORT_SUITE),
                          "--robot-ip", "127.0.0.2", "--pc-ip", "127.0.0.3",
                          "--crane-channel", "udp_multicast:239.74.163.2:43440", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "refusing to command real hardware without --confirm-hardware" in run.stderr
    assert "robot 127.0.0.2:30002" in run.stderr and "travel window" in run.stderr
    assert not (tmp_path / "trials.mcap").exists()


def test_hardware_path_against_emulators_on_other_loopback_addresses(tmp_path):
    """The same code path with real addresses: no emulator is started by the harness, state only from
    the robot's address, CAN on the given channel — here the emulators stand on 127.0.0.2/.3."""
    can = "udp_multicast:239.74.163.2:43450"
    emulators = subprocess.Popen(
        [sys.executable, "-m", "rcbench", "emulate", "all", "--bench", "e2e-hw", "--base-port", "17540",
         "--channel", can, "--iiwa-args",
         "--bind 127.0.0.2 --command-port 34102 --pc-address 127.0.0.3 --state-port 34108"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = tmp_path / "run"
    try:
        _wait_for_line(emulators, "iiwa: alive", timeout_s=60)
        bench = tmp_path / "bench.toml"     # hardware needs the robot model, flange, rated speeds, axis mapping
        bench.write_text(f'[robot]\nip = "127.0.0.2"\nport = 34102\nmodel = "iiwa14_r820"\nflange = "none"\n'
                         f'[pc]\nip = "127.0.0.3"\nport = 34108\n[crane]\nchannel = "{can}"\n'
                         f'rated_speed_mps = {{ bridge = 0.5, trolley = 0.5, hoist = 0.2 }}\n'
                         f'robot_x_axis = "trolley"\nrobot_x_sign = 1\n')
        run = subprocess.run([sys.executable, "-m", "rcbench", "trials", "--suite", str(SHORT_SUITE),
                              "--bench-file", str(bench), "--confirm-hardware", "--attempts", "1",
                              "--out", str(out)], capture_output=True, text=True, timeout=180)
    finally:
        emulators.send_signal(signal.SIGINT)
        emulators.communicate(timeout=30)
    assert "starting emulators" not in run.stderr and "Real hardware" in run.stderr
    _code, result = _analyze_json(out / "trials.mcap")
    trial = attempts(result, "short")[-1]        # the path is the claim here, not the verdict
    if trial["stop_reason"]:
        skip_if_witnessed(trial, f"stopped: {trial['stop_reason']}")
    assert trial["complete"] and trial["stop_reason"] is None, run.stderr[-3000:]
    with open(out / "trials.mcap", "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        rx = sum(1 for _ in reader.iter_messages(topics=["/wire/udp/rx"]))
    assert meta["target"]["emulated"] == "False" and meta["target"]["robot"] == "127.0.0.2:34102"
    assert rx > 100                                   # state datagrams from 127.0.0.2 were accepted



def _wait_for_line(proc: subprocess.Popen, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        seen.append(line)
        if text in line:
            return
        if proc.poll() is not None:
            break
    raise TimeoutError(f"{text!r} not seen; output:\n{''.join(seen)[-2000:]}")


def test_ctrl_c_twice_stops_safely_releases_the_bench_and_keeps_a_whole_recording(tmp_path):
    """The operator presses Ctrl-C during a trial, and again at once: the second must not cut the safe stop
    or the release short (the robot holds, the crane gets zero then a disable, the emulators are stopped and
    the recording is finished with its summary)."""
    out = tmp_path / "run"
    proc = subprocess.Popen(_trials_cmd(out, "e2e-int", 17560, 34060, 43470, "--attempts", "1", "--no-figures"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(8.0)                      # start-up (≈ 2 s), the move to start, into the trial
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "stopping safely" in err, err[-3000:]
    assert proc.returncode in (1, 130), err[-3000:]      # 130: a Ctrl-C after the release ends the report
    left = subprocess.run(["pgrep", "-f", "rcbench.emulators.* --bench e2e-int"], capture_output=True, text=True)
    assert left.stdout == "", f"emulators left running: {left.stdout}"
    with (out / "trials.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None          # finished by its writer, summary included
        events = [json.loads(m.data)["message"] for _, _, m in reader.iter_messages(topics=["/events"])]
        frames = [m.data for _, _, m in reader.iter_messages(topics=["/wire/can/tx"])]
    assert "suite interrupted by the operator" in events
    last = [crane_proto.decode_command(d[24:32]) for d in frames[-3:]]
    assert all(c.refs == (0, 0, 0) for c in last) and last[-1].enable is False   # crane zeroed, then disabled
