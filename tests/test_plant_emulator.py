"""The plant emulator as a real subprocess, driven over a real Zenoh backplane."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest

from rcbench.controllers.plant import estimate_stiffness
from rcbench.protocols.backplane import (
    CONTACT_FORCE, EE_POSITION, PLANT_TRUTH, TROLLEY_POSITION, BackplaneConfig, open_session,
)

pytestmark = pytest.mark.slow

PYTHON = sys.executable


def _wait_alive(session, key: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.liveliness().get(key, timeout=0.5):
            if reply.ok is not None:
                return True
        time.sleep(0.1)
    return False


class PlantProcess:
    """A plant emulator subprocess plus a test-side session that plays iiwa and crane."""

    def __init__(self, tmp_path, base_port: int, *extra: str) -> None:
        import zenoh

        self.backplane = BackplaneConfig(bench=f"plant-test-{base_port}", base_port=base_port)
        self.keys = self.backplane.keys
        self.stderr_path = tmp_path / "plant.stderr"
        self._stderr = self.stderr_path.open("wb")
        self.proc = subprocess.Popen(
            [PYTHON, "-m", "rcbench.emulators.plant", "--bench", self.backplane.bench,
             "--base-port", str(base_port), *extra],
            stdout=subprocess.DEVNULL, stderr=self._stderr)
        self.session = open_session(self.backplane, None)
        self.force_sub = self.session.declare_subscriber(self.keys.contact_force, zenoh.handlers.FifoChannel(100_000))
        self.truth_sub = self.session.declare_subscriber(self.keys.plant_truth, zenoh.handlers.FifoChannel(100_000))
        self.ee_pub = self.session.declare_publisher(self.keys.ee_position)
        self.trolley_pub = self.session.declare_publisher(self.keys.trolley_position)
        if not _wait_alive(self.session, self.keys.alive("plant"), 15.0):
            self.close()
            raise AssertionError(f"plant did not come up: {self.stderr_path.read_text()[-2000:]}")

    def publish(self, ee_x: float, trolley_x: float) -> None:
        now = time.monotonic_ns()
        self.ee_pub.put(EE_POSITION.pack(now, ee_x, 0.0, 0.4))
        self.trolley_pub.put(TROLLEY_POSITION.pack(now, trolley_x, 0.0, 1.5))

    def hold(self, duration_s: float, ee_x, trolley_x: float = 0.3, period_s: float = 0.01) -> None:
        """Publish at 100 Hz for ``duration_s``; ``ee_x`` may be a function of elapsed time."""
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < duration_s:
            self.publish(ee_x(elapsed) if callable(ee_x) else ee_x, trolley_x)
            time.sleep(period_s)

    def drain(self, sub, layout) -> list[tuple]:
        out = []
        while (sample := sub.try_recv()) is not None:
            out.append(layout.unpack(sample.payload.to_bytes()))
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.session.close()
        self._stderr.close()


@pytest.fixture
def plant_factory(tmp_path):
    started: list[PlantProcess] = []

    def start(base_port: int, *extra: str) -> PlantProcess:
        plant = PlantProcess(tmp_path, base_port, *extra)
        started.append(plant)
        return plant

    yield start
    for plant in started:
        plant.close()


def test_nothing_but_status_until_both_inputs(plant_factory):
    plant = plant_factory(17200)
    time.sleep(0.3)
    assert plant.drain(plant.force_sub, CONTACT_FORCE) == []
    # ee alone is not enough
    for _ in range(20):
        plant.ee_pub.put(EE_POSITION.pack(time.monotonic_ns(), 0.3, 0.0, 0.4))
        time.sleep(0.01)
    assert plant.drain(plant.force_sub, CONTACT_FORCE) == []


def test_push_two_cm_gives_ke_times_displacement(plant_factory):
    plant = plant_factory(17210)
    plant.hold(0.3, 0.3)                       # first pair: aligns, zero force
    forces = plant.drain(plant.force_sub, CONTACT_FORCE)
    assert len(forces) > 100                   # about one per millisecond
    assert max(abs(f[1]) for f in forces) < 1e-6
    # push 2 cm along +x, smoothly over 1 s, hold, then look at the settled force
    ramp = lambda t: 0.3 + 0.02 * min(1.0, t) ** 2 * (3 - 2 * min(1.0, t))
    plant.hold(2.0, ramp)
    plant.drain(plant.force_sub, CONTACT_FORCE)
    plant.drain(plant.truth_sub, PLANT_TRUTH)
    plant.hold(0.3, 0.32)
    forces = plant.drain(plant.force_sub, CONTACT_FORCE)
    truths = plant.drain(plant.truth_sub, PLANT_TRUTH)
    mean_force = sum(f[1] for f in forces) / len(forces)
    K_e = estimate_stiffness(10.0, 0.5)
    assert mean_force == pytest.approx(K_e * 0.02, rel=0.03)      # ≈ 3.9 N
    assert all(f[2] == 0.0 and f[3] == 0.0 for f in forces)
    # truth: payload pushed ≈ 2 cm along +x, sway ≈ asin(0.02/0.5), in contact, heights from the inputs
    t_ns, payload_x, payload_z, sway, _rate, trolley_x, ee_x, contact = truths[-1]
    assert payload_x == pytest.approx(0.32, abs=5e-4)
    assert sway == pytest.approx(math.asin(0.02 / 0.5), rel=0.03)
    assert trolley_x == pytest.approx(0.3) and ee_x == pytest.approx(0.32)
    assert payload_z == pytest.approx(1.5 - 0.5 * math.cos(sway))
    assert contact == 1
    # timestamps are the plant's monotonic clock, strictly increasing
    stamps = [f[0] for f in forces]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)

    # the operator's re-alignment zeroes the force where the robot stands
    plant.session.put(plant.keys.control("plant"), json.dumps({"align": True}))
    plant.hold(0.3, 0.32)
    plant.drain(plant.force_sub, CONTACT_FORCE)
    plant.hold(0.2, 0.32)
    forces = plant.drain(plant.force_sub, CONTACT_FORCE)
    assert max(abs(f[1]) for f in forces) < 1e-6


def test_freeze_stops_publication_but_keeps_token(plant_factory):
    plant = plant_factory(17220)
    plant.hold(0.3, 0.3)
    assert plant.drain(plant.force_sub, CONTACT_FORCE)
    plant.session.put(plant.keys.fault("plant"), json.dumps({"freeze": True}))
    plant.hold(0.3, 0.3)
    plant.drain(plant.force_sub, CONTACT_FORCE)
    plant.hold(0.5, 0.3)
    assert plant.drain(plant.force_sub, CONTACT_FORCE) == []
    assert _wait_alive(plant.session, plant.keys.alive("plant"), 2.0)
    plant.session.put(plant.keys.fault("plant"), json.dumps({"freeze": False}))
    plant.hold(0.3, 0.3)
    assert len(plant.drain(plant.force_sub, CONTACT_FORCE)) > 50


def test_sigterm_exits_cleanly_and_drops_token(plant_factory):
    plant = plant_factory(17230)
    plant.hold(0.2, 0.3)
    import zenoh

    tokens = plant.session.liveliness().declare_subscriber(plant.keys.alive("plant"),
                                                           zenoh.handlers.FifoChannel(16), history=True)
    plant.proc.send_signal(signal.SIGTERM)
    assert plant.proc.wait(timeout=10) == 0
    kinds = []
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and zenoh.SampleKind.DELETE not in kinds:
        sample = tokens.try_recv()
        if sample is None:
            time.sleep(0.05)
        else:
            kinds.append(sample.kind)
    assert zenoh.SampleKind.DELETE in kinds
    stderr = plant.stderr_path.read_text()
    assert "SIGTERM received" in stderr and "Traceback" not in stderr


def test_bad_config_is_one_clear_line(tmp_path):
    bad = tmp_path / "plant.toml"
    bad.write_text("[pendulum]\nmass_kg = -1.0\n")
    proc = subprocess.run([PYTHON, "-m", "rcbench.emulators.plant", "--config", str(bad),
                           "--base-port", "17240", "--bench", "plant-test-badcfg"],
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert "mass_kg must be > 0" in proc.stderr and "[pendulum]" in proc.stderr
    assert "Traceback" not in proc.stderr
