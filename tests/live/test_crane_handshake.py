"""The harness's side of the PLC state machine (issue 9.3), offline: the real ControlRuntime methods and the
real CraneClient against the real CraneEmulator state machine, linked by an in-process bus that advances
the emulator's synthetic clock by one command period per command (no sockets, no Zenoh)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from crane_bench import Bench

from rcbench.emulators.faults import FaultSettings
from rcbench.harness.live.crane_client import CraneClient
from rcbench.harness.live.runtime import ControlRuntime, CranePlcRefused
from rcbench.harness.verdict.suite import load_suite
from rcbench.harness.live.supervisor import CycleInputs, StopCode, Supervisor
from rcbench.protocols import crane as proto
from rcbench.protocols.crane import CraneState, FaultBits


class LinkBus:
    """The client's bus: a sent command reaches the emulator, which then runs one command period; what
    the emulator sent comes back on recv."""

    def __init__(self, bench: Bench) -> None:
        self.bench = bench
        self.read = 0
        self.commands: list[proto.CraneCommand] = []

    def send(self, msg, timeout=None) -> None:
        self.commands.append(proto.decode_command(bytes(msg.data)))
        msg.timestamp = 0.0
        self.bench.bus.inbox.append(msg)
        self.bench.tick(10)

    def recv(self, timeout=None):
        if self.read < len(self.bench.bus.sent):
            msg = self.bench.bus.sent[self.read]
            self.read += 1
            msg.timestamp = 0.0
            return msg
        return None

    def shutdown(self) -> None:
        pass


class RecorderStub:
    def __init__(self) -> None:
        self.events: list[tuple] = []

    def event(self, *args, **kwargs) -> None:
        self.events.append(args)

    def wire(self, *args) -> None:
        pass


class HeldRobot:
    """Enough of an IiwaClient for connect() up to its crane check."""

    latest = object()

    def poll(self):
        return []

    def check_held_pose(self) -> None:
        pass


def rig(**config):
    bench = Bench(**config)
    bench.tick(201)
    link = LinkBus(bench)
    crane = CraneClient("virtual:unused", bus=link)
    runtime = ControlRuntime(load_suite(), HeldRobot(), crane, RecorderStub())
    runtime._feed_crane(False, lambda: True, 0.03, 0.03)        # a few frames: the status is read
    return bench, link, runtime


def test_start_handshake_enable_at_zero_then_run_at_zero():
    bench, link, runtime = rig()
    assert bench.emu.state == CraneState.READY and runtime.m.crane_state == CraneState.READY
    link.commands.clear()
    assert runtime.start_crane()
    assert bench.emu.state == CraneState.REMOTE_ACTIVE and runtime.m.crane_state == CraneState.REMOTE_ACTIVE
    sent = link.commands
    assert all(c.refs == (0, 0, 0) and not c.fault_reset for c in sent)
    first_enable = next(i for i, c in enumerate(sent) if c.enable)
    first_run = next(i for i, c in enumerate(sent) if c.run)
    assert not any(c.enable for c in sent[:first_enable]) and first_enable >= 2      # Enable low first
    assert first_run > first_enable + 1 and not sent[first_run - 1].run              # Run: its own edge
    assert bench.emu.counters["interlock_rejects"] == 0
    n_sent = len(sent)
    assert runtime.start_crane() and len(link.commands) == n_sent                    # running: nothing to do


def test_fault_reset_pulse_then_start_after_a_watchdog_trip():
    bench, link, runtime = rig()
    assert runtime.start_crane()
    bench.tick(1500)                           # the harness silent: watchdog, ramp, FAULT
    assert bench.emu.state == CraneState.FAULT and bench.emu.latched == FaultBits.WATCHDOG
    runtime._drain(0)
    link.commands.clear()
    runtime.reenable_crane()
    assert bench.emu.state == CraneState.ENABLED and bench.emu.latched == FaultBits.NONE
    assert runtime.m.crane_faults == 0 and runtime.m.crane_state == CraneState.ENABLED
    resets = [c for c in link.commands if c.fault_reset]
    assert resets and all(c.enable and not c.run and c.refs == (0, 0, 0) for c in resets)
    assert not link.commands[-1].fault_reset                                            # a pulse
    assert bench.emu.counters["fault_resets"] == 1
    assert runtime.start_crane() and bench.emu.state == CraneState.REMOTE_ACTIVE


def test_start_from_a_stopping_plc_after_a_safe_stop(monkeypatch):
    bench, link, runtime = rig()
    assert runtime.start_crane()
    monkeypatch.setattr(runtime.iiwa, "hold", lambda: SimpleNamespace(t_ns=0, payload=b""), raising=False)
    monkeypatch.setattr(runtime, "_record_udp_tx", lambda sent: None)
    runtime.safe_stop()
    runtime._drain(0)
    assert bench.emu.state in (CraneState.STOPPING, CraneState.READY)
    assert runtime.start_crane() and bench.emu.state == CraneState.REMOTE_ACTIVE


def test_a_local_plc_is_refused_at_connect_and_never_enabled():
    bench, link, runtime = rig(remote=False)
    link.commands.clear()
    with pytest.raises(CranePlcRefused, match="Local mode .Remote = 0.: switch it to Remote at the panel"):
        runtime.connect(timeout_s=1.0)
    assert not any(c.enable or c.run for c in link.commands)
    assert isinstance(CranePlcRefused("x"), ConnectionError)      # the CLI's one-line error, exit 2


def test_a_plc_switched_to_local_does_not_start_and_the_supervisor_stops_the_phase():
    bench, link, runtime = rig()
    old, bench.emu.faults = bench.emu.faults, FaultSettings(local=True)
    bench.emu.on_faults_changed(old, bench.emu.faults)
    assert not runtime.start_crane(step_timeout_s=0.2)
    assert bench.emu.state == CraneState.READY and not runtime.m.crane_remote
    m = runtime.m
    supervisor = Supervisor(runtime.suite.supervisor, runtime.period_s)
    stop = supervisor.check(CycleInputs(m.last_crane_status_ns, 0.0, 0.0, 0.5, 0.0, m.last_crane_status_ns,
                                        m.last_crane_status_ns, m.crane_faults, "", (), m.crane_state,
                                        m.crane_remote, m.crane_interlock))
    assert stop.code == StopCode.CRANE_FAULT
    assert stop.reason.startswith("crane PLC not running: state READY, in Local mode (switch it to Remote)")
    assert any("crane PLC did not start: state READY, Local" in e[1] for e in runtime.rec.events)


def test_start_is_tried_again_when_the_enable_low_frames_are_lost():
    bench, link, runtime = rig()
    bench.emu._prev_enable = True             # the PLC last saw Enable high (a refused edge, say)
    lossy = {"on": True}
    real_accept = bench.emu._accept

    def accept(command, t_ns):
        real_accept(command, t_ns)
        if lossy["on"] and not command.enable:
            bench.emu._prev_enable = True     # as if this Enable-low frame never arrived

    bench.emu._accept = accept
    assert not runtime.start_crane(step_timeout_s=0.1, attempts=1)
    assert bench.emu.state == CraneState.READY and bench.emu.counters["interlock_rejects"] == 0
    lossy["on"] = False                       # the link recovers: the next try starts the crane
    assert runtime.start_crane(step_timeout_s=0.3)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE


def test_no_start_attempts_against_a_silent_plc():
    bench, link, runtime = rig()
    runtime.m.last_crane_status_ns -= 10**9          # the last status is a second old: link cut, PLC dead
    link.send = lambda msg, timeout=None: link.commands.append(proto.decode_command(bytes(msg.data)))
    link.recv = lambda timeout=None: None
    link.commands.clear()
    assert not runtime.start_crane()
    assert link.commands == []                       # gave up at once: the supervisor names the lost status


def test_start_waits_for_a_booting_plc():
    bench = Bench(boot_s=0.5)
    bench.tick(10)
    link = LinkBus(bench)
    runtime = ControlRuntime(load_suite(), HeldRobot(), CraneClient("virtual:unused", bus=link), RecorderStub())
    runtime._feed_crane(False, lambda: True, 0.03, 0.03)
    assert runtime.m.crane_state == CraneState.OFF
    assert runtime.start_crane(step_timeout_s=0.1, attempts=1)
    assert bench.emu.state == CraneState.REMOTE_ACTIVE
