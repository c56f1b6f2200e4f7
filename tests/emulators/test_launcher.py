"""The emulator launcher (`rcbench emulate`, EmulatorSet) and `rcbench fault`."""

from __future__ import annotations

import argparse
import os
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest

from rcbench.emulators import fault_cmd, launcher
from rcbench.emulators.launcher import EmulatorSet, EmulatorStartError
from rcbench.protocols.backplane import BackplaneConfig

PYTHON = sys.executable


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0); look at its state
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


class _LineReader:
    """Lines of a child's stdout, read by a thread (a selector misses lines already buffered)."""

    def __init__(self, stream) -> None:
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(stream,), daemon=True).start()

    def _pump(self, stream) -> None:
        for line in stream:
            self.lines.put(line)

    def wait_for(self, text: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                break
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} in {self.seen!r}")

    def rest(self, timeout_s: float = 1.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                self.seen.append(self.lines.get(timeout=0.1))
            except queue.Empty:
                pass
        return "".join(self.seen)


# --- pure parts --------------------------------------------------------------------------------------

def _cli_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    return parser.parse_args(argv)


def test_cli_pass_through_is_generic():
    args = _cli_args(["all", "--loss-pct", "5", "--freeze", "--profile", "fast", "--channel", "vcan0",
                      "--plant-args", "--mass-kg 12 --contact grip", "--crane-args", "--foo 'a b'"])
    extra = launcher.extra_args_from_cli(args, ["plant", "iiwa", "crane"])
    faults = ["--loss-pct", "5.0", "--freeze"]
    assert extra["plant"] == [*faults, "--mass-kg", "12", "--contact", "grip"]
    assert extra["iiwa"] == [*faults, "--profile", "fast"]
    assert extra["crane"] == [*faults, "--channel", "vcan0", "--foo", "a b"]
    emulators = EmulatorSet(BackplaneConfig("plant-test-cmd", 17290), ["plant"], {"plant": ["--x"]})
    assert emulators.command("plant") == [PYTHON, "-m", "rcbench.emulators.plant", "--bench", "plant-test-cmd",
                                          "--base-port", "17290", "--x"]


def test_cli_rejects_bad_fault_flags_before_starting_anything():
    with pytest.raises(ValueError, match="loss_pct"):
        launcher.extra_args_from_cli(_cli_args(["plant", "--loss-pct", "120"]), ["plant"])


def test_emulator_set_argument_errors():
    with pytest.raises(ValueError, match="no emulator"):
        EmulatorSet(BackplaneConfig("plant-test-x", 17290), [])
    with pytest.raises(ValueError, match=r"not started: \['crane'\]"):
        EmulatorSet(BackplaneConfig("plant-test-x", 17290), ["plant"], {"crane": []})


def test_missing_emulator_module_is_a_clear_error(tmp_path):
    emulators = EmulatorSet(BackplaneConfig("plant-test-missing", 17290), ["nosuch"], log_dir=tmp_path)
    with pytest.raises(EmulatorStartError, match=r"emulator 'nosuch': no module rcbench\.emulators\.nosuch"):
        emulators.start(timeout_s=2.0)
    assert emulators.processes == {}


@pytest.mark.parametrize("assignments, expected", [
    (["loss_pct=5", "delay_s=0.01"], {"loss_pct": 5.0, "delay_s": 0.01}),
    (["estop=true"], {"estop": True}),
    (["freeze=off", "force_bias_N=-2"], {"freeze": False, "force_bias_N": -2.0}),
])
def test_fault_assignments_parse(assignments, expected):
    assert fault_cmd.parse_assignments(assignments) == expected


@pytest.mark.parametrize("assignments, match", [
    (["loss"], "expected key=value"),
    (["loss_pct="], "expected key=value"),
    (["lossy=5"], "unknown fault setting 'lossy'"),
    (["loss_pct=lots"], "loss_pct: expected a number"),
    (["loss_pct=120"], "loss_pct: a percentage <= 100"),
    (["delay_s=-1"], "delay_s: must be >= 0"),
    (["estop=maybe"], "estop: expected true/false"),
])
def test_fault_assignments_rejected(assignments, match):
    with pytest.raises(ValueError, match=match):
        fault_cmd.parse_assignments(assignments)


# --- real processes ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_rcbench_emulate_plant_comes_alive_and_stops_on_sigint(tmp_path):
    proc = subprocess.Popen(
        [PYTHON, "-m", "rcbench", "emulate", "plant", "--bench", "plant-test-emulate", "--base-port", "17250",
         "--log-dir", str(tmp_path), "--plant-args", "--mass-kg 12"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reader = _LineReader(proc.stdout)
    try:
        line = reader.wait_for("plant: alive", 20.0)
        child_pid = int(line.split("pid ")[1].split(",")[0])
        assert _pid_running(child_pid)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
        out, err = reader.rest(), proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "plant: exited with code 0" in out
    assert not _pid_running(child_pid)
    log = (tmp_path / "plant.log").read_text()
    assert "SIGINT received" in log and '"mass_kg": 12.0' in log


@pytest.mark.slow
def test_emulator_set_alive_kill_and_stop(tmp_path):
    emulators = EmulatorSet(BackplaneConfig("plant-test-set", 17260), ["plant"], log_dir=tmp_path)
    with emulators:
        assert emulators.alive() == {"plant": True}
        assert emulators.exit_codes() == {"plant": None}
        assert emulators.kill("plant") == -signal.SIGKILL
        deadline = time.monotonic() + 5
        while emulators.alive()["plant"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert emulators.alive() == {"plant": False}
    assert emulators.exit_codes() == {"plant": -signal.SIGKILL}


@pytest.mark.slow
def test_emulator_that_exits_early_is_named_with_its_log(tmp_path):
    # rcbench.emulators.faults is importable but is no emulator: it exits at once, no token
    emulators = EmulatorSet(BackplaneConfig("plant-test-early", 17290), ["faults"], log_dir=tmp_path)
    with pytest.raises(EmulatorStartError, match=r"emulator 'faults' exited with code 0 before coming up"):
        emulators.start(timeout_s=10.0)


@pytest.mark.slow
def test_emulator_not_alive_in_time_is_named(tmp_path):
    # the plant declares its token on another bench, so this set never sees it
    emulators = EmulatorSet(BackplaneConfig("plant-test-timeout", 17270), ["plant"],
                            {"plant": ["--bench", "plant-test-elsewhere"]}, log_dir=tmp_path)
    started = time.monotonic()
    with pytest.raises(EmulatorStartError) as info:
        emulators.start(timeout_s=3.0)
    assert time.monotonic() - started < 10
    message = str(info.value)
    assert "['plant'] not alive after 3 s" in message and "plant emulator up" in message
    assert emulators.exit_codes()["plant"] is not None        # stopped on the way out


@pytest.mark.slow
def test_rcbench_fault_sets_freeze_live(tmp_path):
    bench, port = "plant-test-fault", "17280"
    with EmulatorSet(BackplaneConfig(bench, int(port)), ["plant"], log_dir=tmp_path) as emulators:
        result = subprocess.run([PYTHON, "-m", "rcbench", "fault", "plant", "freeze=true",
                                 "--bench", bench, "--base-port", port],
                                capture_output=True, text=True, timeout=20)
        assert result.returncode == 0, result.stderr
        assert 'plant: active faults {"freeze": true}' in result.stdout
        assert emulators.alive() == {"plant": True}             # frozen, token kept
        result = subprocess.run([PYTHON, "-m", "rcbench", "fault", "plant", "--clear",
                                 "--bench", bench, "--base-port", port],
                                capture_output=True, text=True, timeout=20)
        assert result.returncode == 0 and "active faults {}" in result.stdout
        # a bad setting never leaves the command
        result = subprocess.run([PYTHON, "-m", "rcbench", "fault", "plant", "lossy=3",
                                 "--bench", bench, "--base-port", port],
                                capture_output=True, text=True, timeout=20)
        assert result.returncode == 2 and "unknown fault setting 'lossy'" in result.stderr
    assert "faults changed" in (tmp_path / "plant.log").read_text()


@pytest.mark.slow
def test_rcbench_fault_on_absent_emulator_says_so():
    result = subprocess.run([PYTHON, "-m", "rcbench", "fault", "crane", "estop=true", "--bench", "plant-test-none",
                             "--base-port", "17290", "--timeout-s", "1"],
                            capture_output=True, text=True, timeout=20)
    assert result.returncode == 1
    assert "emulator 'crane' is not alive on bench 'plant-test-none'" in result.stderr


@pytest.mark.slow
def test_rcbench_emulate_all_wires_the_bench_together(tmp_path):
    """iiwa + crane + world: the world aligns at the devices' start poses and records the force at 100 Hz
    (in batches); the devices read the world's measurements."""
    import zenoh

    from rcbench.protocols.backplane import CONTACT_FORCE, PLANT_TRUTH, open_session

    bench, port = "plant-test-all", 17290
    proc = subprocess.Popen(
        [PYTHON, "-m", "rcbench", "emulate", "all", "--bench", bench, "--base-port", str(port),
         "--log-dir", str(tmp_path), "--iiwa-args", "--command-port 32000 --state-port 32001 --no-command-timeout-s 120",
         "--crane-args", "--channel udp_multicast:239.74.163.2:43300"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    reader = _LineReader(proc.stdout)
    try:
        for name in ("plant", "iiwa", "crane"):
            reader.wait_for(f"{name}: alive", 30.0)
        backplane = BackplaneConfig(bench, port)
        session = open_session(backplane, None)
        forces = session.declare_subscriber(backplane.keys.contact_force, zenoh.handlers.FifoChannel(10_000))
        truths = session.declare_subscriber(backplane.keys.plant_truth, zenoh.handlers.FifoChannel(10_000))
        time.sleep(1.0)
        received = []
        while (sample := forces.try_recv()) is not None:
            received += CONTACT_FORCE.unpack_many(sample.payload.to_bytes())
        truth = None
        while (sample := truths.try_recv()) is not None:
            truth = PLANT_TRUTH.unpack_many(sample.payload.to_bytes())[-1]
        assert len(received) > 50
        assert all(f[1] == 0.0 for f in received)             # aligned, nobody moves: no force
        assert truth is not None and truth[-1] == 1           # in contact
        assert truth[1] == pytest.approx(truth[6])            # payload surface under the ee after align
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        out, err = reader.rest(), proc.stderr.read()
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    for name in ("plant", "iiwa", "crane"):
        assert f"{name}: exited with code 0" in out


def test_rcbench_emulate_live_serves_the_emulators_channels_and_records_them(tmp_path):
    """`rcbench emulate all --live`: the recorder (a harness part the launcher is handed, never imports)
    serves what the emulators publish to the Foxglove app, and keeps it in the MCAP file."""
    from foxglove_ws import WsClient
    from rcbench.harness.recording.reader import load_recording

    mcap = tmp_path / "emulate.mcap"
    proc = subprocess.Popen(
        [PYTHON, "-m", "rcbench", "emulate", "all", "--bench", "emu-live", "--base-port", "17340",
         "--live", "0", "--record", str(mcap), "--log-dir", str(tmp_path),
         "--iiwa-args", "--command-port 32010 --state-port 32011 --no-command-timeout-s 120",
         "--crane-args", "--channel udp_multicast:239.74.163.2:43310"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    reader = _LineReader(proc.stdout)
    try:
        line = reader.wait_for("live: open ws://127.0.0.1:", 40.0)
        port = int(line.split("ws://127.0.0.1:")[1].split()[0])
        ws = WsClient(port)
        assert ws.status.startswith("HTTP/1.1 101")
        channels: dict = {}
        deadline = time.monotonic() + 10
        while "/plant/truth" not in channels and time.monotonic() < deadline:
            op, data = ws.frame()
            if op == 1 and (body := __import__("json").loads(data)).get("op") == "advertise":
                channels.update({c["topic"]: c for c in body["channels"]})
        truth = channels["/plant/truth"]
        ws.send_json({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": truth["id"]}]})
        got = None
        while got is None and time.monotonic() < deadline:
            op, data = ws.frame()
            if op == 2 and data[0] == 1:
                got = int.from_bytes(data[1:5], "little")
        assert got == 3, "a /plant/truth message reached the Foxglove client"
        time.sleep(0.6)         # three of the emulators' 5 Hz statuses into the file, whatever the timing
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        out = reader.rest()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    assert f"recorded {mcap}" in out
    rec = load_recording(mcap, topics=None)
    assert rec.counts.get("/plant/truth", 0) > 10 and rec.counts.get("/emulator/iiwa/status", 0) > 0, rec.counts
