"""``rcbench trials --dry-run`` and the hardware refusals against the emulators standing on other loopback
addresses (127.0.0.2 robot, 127.0.0.3 PC), as a real bench would: the harness starts no emulator.
Ports: Zenoh 17560, UDP 34202/34208, CAN multicast 43460."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

SHORT_SUITE = Path(__file__).parents[1] / "data" / "short_suite.toml"
CAN = "udp_multicast:239.74.163.2:43460"
BENCH = f'''[robot]
ip = "127.0.0.2"
port = 34202
model = "iiwa14_r820"
flange = "media_flange_electric"
[pc]
ip = "127.0.0.3"
port = 34208
[crane]
channel = "{CAN}"
rated_speed_mps = {{ bridge = 0.5, trolley = 0.5, hoist = 0.2 }}
robot_x_axis = "trolley"
robot_x_sign = 1
'''


def _trials(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rcbench", "trials", "--suite", str(SHORT_SUITE), *argv],
                          capture_output=True, text=True, timeout=120)


def _wait_for_line(proc: subprocess.Popen, text: str) -> None:
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if text in line:
            return
    raise AssertionError(f"emulators ended before {text!r}: {''.join(seen)[-2000:]}")


def test_dry_run_checklist_and_refusals_against_emulators(tmp_path):
    bench = tmp_path / "bench.toml"
    bench.write_text(BENCH)
    emulators = subprocess.Popen(
        [sys.executable, "-m", "rcbench", "emulate", "all", "--bench", "e2e-dry", "--base-port", "17560",
         "--channel", CAN, "--iiwa-args",
         "--bind 127.0.0.2 --command-port 34202 --pc-address 127.0.0.3 --state-port 34208 "
         "--no-command-timeout-s 120 --flange media_flange_electric"],    # the robot has a media flange
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for_line(emulators, "iiwa: alive")
        good = _trials("--bench-file", str(bench), "--dry-run", "--out", str(tmp_path / "good"))
        flange = _trials("--bench-file", str(bench), "--flange", "none", "--dry-run",
                         "--out", str(tmp_path / "flange"))
        flags_only = _trials("--robot-ip", "127.0.0.2", "--pc-ip", "127.0.0.3", "--command-port", "34202",
                             "--state-port", "34208", "--crane-channel", CAN, "--confirm-hardware",
                             "--out", str(tmp_path / "flags"))
        mismatch = _trials("--bench-file", str(bench), "--flange", "media_flange_touch_pneumatic",
                           "--confirm-hardware", "--out", str(tmp_path / "mismatch"))
        # the PLC's Remote/Local switch turned to Local at the panel (live, on the running emulator)
        to_local = subprocess.run([sys.executable, "-m", "rcbench", "fault", "crane", "local=true", "--bench",
                                   "e2e-dry", "--base-port", "17560", "--timeout-s", "10"],
                                  capture_output=True, text=True, timeout=60)
        local = _trials("--bench-file", str(bench), "--dry-run", "--out", str(tmp_path / "local"))
    finally:
        emulators.send_signal(signal.SIGINT)
        emulators.communicate(timeout=30)
    assert good.returncode == 0, good.stderr[-3000:]
    assert "all 11 checks passed" in good.stderr and "FAIL" not in good.stderr
    assert "PASS kinematics: held pose: held pose matches" in good.stderr
    assert "Real hardware: what will be commanded" in good.stderr and "dry run: nothing was sent" in good.stderr
    assert "starting emulators" not in good.stderr and not (tmp_path / "good").exists()

    assert flange.returncode == 1, flange.stderr[-3000:]
    # the robot's media flange, forgotten in the harness: the emulator holds the home in *its* flange frame
    assert "FAIL kinematics: held pose: differs by 35.0 mm along the tool axis" in flange.stderr
    said = " ".join(flange.stderr.split())          # the console wraps long lines
    assert 'is a media flange fitted? set [robot] flange = "media_flange_electric"' in said
    assert "1 of 11 checks failed" in said

    assert flags_only.returncode == 2, flags_only.stderr[-3000:]
    assert "refusing to command real hardware: the bench file lacks" in flags_only.stderr
    assert "crane.rated_speed_mps" in flags_only.stderr and "crane.robot_x_axis" in flags_only.stderr
    assert not (tmp_path / "flags" / "trials.mcap").exists()

    # a real run with the wrong flange: refused at connect, before the first datagram
    assert mismatch.returncode == 2, mismatch.stderr[-3000:]
    assert "refusing to command the robot: its held pose differs by 26.0 mm along the tool axis" in mismatch.stderr

    # a PLC in Local: refused in the checklist, naming the switch
    assert to_local.returncode == 0, to_local.stderr
    said = " ".join(local.stderr.split())
    assert local.returncode == 1, local.stderr[-3000:]
    assert "FAIL PLC in Remote: the PLC is in Local mode" in said and "1 of 11 checks failed" in said
