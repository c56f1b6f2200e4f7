"""The end-to-end suite over SocketCAN (issue 9.4): ``socketcan:vcan0`` where it exists
(``scripts/setup_vcan.sh``), skipped cleanly where the kernel has no vcan (as on this VM).
Ports: Zenoh 17580, UDP 34300/34308."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rcbench.protocols.canbus import open_bus

pytestmark = pytest.mark.slow

SHORT_SUITE = Path(__file__).parents[1] / "data" / "short_suite.toml"


def test_short_suite_over_socketcan_vcan0(tmp_path):
    try:
        open_bus("socketcan:vcan0").shutdown()
    except OSError as exc:
        pytest.skip(f"no socketcan:vcan0 here ({exc})")
    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "rcbench", "trials", "--suite", str(SHORT_SUITE), "--out", str(out),
                          "--bench", "e2e-vcan", "--base-port", "17580", "--command-port", "34302",
                          "--state-port", "34308", "--can-channel", "socketcan:vcan0"],
                         capture_output=True, text=True, timeout=180)
    assert (out / "trials.mcap").exists(), run.stderr[-3000:]
    analyze = subprocess.run([sys.executable, "-m", "rcbench", "analyze", str(out / "trials.mcap"), "--json",
                              "--no-report"], capture_output=True, text=True, timeout=120)
    assert '"passed": true' in analyze.stdout, run.stderr[-3000:]
