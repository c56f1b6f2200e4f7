"""A synthetic suite run written through the real :class:`Recorder` (for tests and benchmarks).

The "measurement" is the design model itself (``simulate_scheme`` of the suite), optionally perturbed,
and the emulators' receive stamps are the harness's send stamps plus a known latency — so every metric
of :func:`rcbench.harness.verdict.analysis.analyze` has a known value.  No emulator is involved.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rcbench.harness.recording import schema as rs
from rcbench.harness.recording.recorder import Recorder
from rcbench.harness.live.scheduler import Clock, CommandCadence, PeriodicScheduler, cycle_overrun_flags
from rcbench.harness.live.witness import WITNESS_TOPIC
from rcbench.harness.verdict.suite import Suite
from rcbench.protocols.backplane import (CONTACT_FORCE, EE_POSITION, PLANT_TRUTH, TROLLEY_POSITION, WIRE_EVENT,
                                        payload_digest)
from rcbench.protocols.crane import CRANE_TRUTH
from rcbench.protocols.iiwa import IIWA_TRUTH

_POSE = struct.Struct("<6d")
_CAN = struct.Struct("<hhhBB")       # not the DBC: just 8 distinct bytes per frame for the digests


@dataclass
class SyntheticOptions:
    udp_latency_ns: int = 100_000
    can_latency_ns: int = 150_000
    send_delay_ns: int = 30_000            # cycle wake -> the datagram/frame leaves the harness
    wake_error_ns: int = 10_000            # every cycle wakes this late
    state_every_cycles: int = 1            # a state datagram arrives every N cycles
    overrun_cycles: tuple[int, ...] = ()   # cycle indices (within each trial) whose work takes 1.25 periods
    force_offset_N: float = 0.0            # added to the measured force
    gap_between_trials_s: float = 1.0
    plant_truth: bool = True
    stop_reason: dict[str, str] = field(default_factory=dict)   # trial name -> supervisor stop reason
    # the loop's work per cycle (model index k -> (wall ns, CPU ns)); default 200 µs, 1.25 periods on
    # ``overrun_cycles``
    work: Callable[[int], tuple[int, int]] | None = None
    stalls_ns: tuple[tuple[int, int], ...] = ()   # (ns after the trial start, length): the loop cannot wake
    # the bench witness's messages of one trial (start ns, end ns) -> records; None: no witness
    witness: Callable[[int, int], list[dict]] | None = None
    trials: tuple[str, ...] | None = None          # the trials to write, in order (repeats allowed)


class ScriptedClock(Clock):
    """A clock that moves only when told: ``sleep`` jumps to its target (later by ``oversleep_ns``, or to
    the end of a stall it spans), ``work`` advances the wall clock and the thread's CPU clock."""

    def __init__(self, t0_ns: int, oversleep_ns: int = 0, stalls: tuple[tuple[int, int], ...] = ()) -> None:
        self.t_ns = t0_ns
        self.cpu_ns = 0
        self.oversleep_ns = oversleep_ns
        self.stalls = sorted(stalls)          # (absolute start ns, length ns)

    def monotonic_ns(self) -> int:
        return self.t_ns

    def thread_time_ns(self) -> int:
        return self.cpu_ns

    def sleep(self, seconds: float) -> None:
        target = self.t_ns + int(seconds * 1e9) + self.oversleep_ns
        for start, length in self.stalls:
            if self.t_ns <= start < target or start <= self.t_ns < start + length:
                target = max(target, start + length)
        self.t_ns = target

    def work(self, wall_ns: int, cpu_ns: int) -> None:
        self.t_ns += wall_ns
        self.cpu_ns += cpu_ns


def write_synthetic_run(recorder: Recorder, suite: Suite, opts: SyntheticOptions | None = None,
                        repeat: int = 1, t0_ns: int = 1_000_000_000) -> int:
    """Write ``repeat`` x every trial of ``suite``; returns the end time (ns)."""
    from rcbench.controllers.simulation import simulate_scheme

    opts = opts or SyntheticOptions()
    period_ns = int(round(suite.period_s * 1e9))
    t = t0_ns
    cycle_no = 0
    R = suite.environment.rope_m
    specs = [suite.trial(n) for n in opts.trials] if opts.trials else list(suite.trials)
    for _ in range(repeat):
        for spec in specs:
            m = simulate_scheme(suite.scheme, spec.trapezoid, dt_s=suite.period_s)
            x_r = suite.start_x_m + m.x_r_m
            x_c = suite.start_x_m + m.x_c_m - 0.05          # trolley 50 mm behind the flange at rest
            force = m.force_N + opts.force_offset_N
            recorder.trial_start(spec.name, spec.to_dict(), t_ns=t)
            t_start = t
            counter = 0
            overruns = set(opts.overrun_cycles)
            work = opts.work or (lambda k: (period_ns * 5 // 4, period_ns * 5 // 4 - 10_000) if k in overruns
                                 else (200_000, 190_000))
            clock = ScriptedClock(t_start, opts.wake_error_ns, tuple((t_start + a, n) for a, n in opts.stalls_ns))
            scheduler = PeriodicScheduler(suite.period_s, 0.0, clock)
            scheduler.start(t_start)
            can_cadence = CommandCadence(suite.crane_command_period_s, suite.period_s)
            while True:
                w = scheduler.wait()
                k = w.last_cycle
                if k >= len(m.t_s):
                    break
                wake = w.wake_ns
                if k % opts.state_every_cycles == 0:
                    recorder.udp_rx(wake - 5_000, 30008, struct.pack("<27d", *([float(k)] * 27)))
                pose = _POSE.pack(x_r[k] * 1000.0, 0.0, 397.56, math.pi, 0.0, float(cycle_no))
                tx = wake + opts.send_delay_ns
                dig = payload_digest(pose)
                recorder.udp_tx(tx, 30002, pose)
                rx = tx + opts.udp_latency_ns
                recorder.log("/emulator/iiwa/wire_rx", rx, WIRE_EVENT.pack(rx, 30002, 48, dig, 0))
                if can_cadence.due(k):
                    counter = (counter + 1) & 0xFF
                    frame = _CAN.pack(0, int(m.v_ac_mps[k] * 1e4), 0, 1, counter) + b"\x00\x00"
                    ctx = wake + opts.send_delay_ns + 5_000
                    cdig = payload_digest(frame)
                    recorder.can_tx(ctx, 0x100, frame)
                    crx = ctx + opts.can_latency_ns
                    recorder.log("/emulator/crane/wire_rx", crx, WIRE_EVENT.pack(crx, 0x100, 8, cdig, 0))
                if opts.plant_truth:
                    sway = math.asin(max(-1.0, min(1.0, (m.x_r_m[k] - m.x_c_m[k]) / R)))
                    recorder.log("/plant/truth", wake, PLANT_TRUTH.pack(wake, x_r[k], -R, sway, 0.0, x_c[k],
                                                                       x_r[k], 1))
                recorder.cycle(t_ns=wake, cycle=cycle_no, trial_time_s=float(m.t_s[k]), v_xd_mps=float(m.v_xd_mps[k]),
                               v_ar_mps=float(m.v_ar_mps[k]), v_cmd_mps=float(m.v_cmd_mps[k]), x_cmd_m=float(x_r[k]),
                               x_r_m=float(x_r[k]), v_xr_mps=float(m.v_xr_mps[k]), force_N=float(force[k]),
                               force_filtered_N=float(force[k]), v_ac_mps=float(m.v_ac_mps[k]),
                               v_ac_sent_mps=float(m.v_ac_mps[k]), x_c_m=float(x_c[k]), v_c_mps=float(m.v_c_mps[k]),
                               state_age_s=0.001, crane_state=2, crane_faults=0, supervisor=0)
                wall_ns, cpu_ns = work(k)
                clock.work(wall_ns, cpu_ns)
                recorder.timing(cycle=cycle_no, scheduled_ns=w.scheduled_ns, wake_ns=wake, compute_ns=wall_ns,
                                cpu_ns=cpu_ns, overrun=cycle_overrun_flags(w, wall_ns, period_ns))
                cycle_no += 1 + w.missed
            t = max(t_start + len(m.t_s) * period_ns + period_ns, clock.t_ns)
            if opts.witness is not None:
                for r in opts.witness(t_start, t):
                    recorder.log(WITNESS_TOPIC, r["t_ns"], json.dumps(r).encode())
            stop = opts.stop_reason.get(spec.name)
            recorder.trial_end(spec.name, {"stop_reason": stop, "cycles": len(m.t_s)}, t_ns=t)
            t += int(opts.gap_between_trials_s * 1e9)
    return t


def suite_attachments(suite: Suite) -> dict[str, bytes]:
    return {rs.SUITE_ATTACHMENT: suite.source_text.encode()}


def model_peak(suite: Suite, name: str) -> float:
    from rcbench.controllers.simulation import simulate_scheme

    return float(np.max(simulate_scheme(suite.scheme, suite.trial(name).trapezoid, dt_s=suite.period_s).force_N))


# --- every stream of a real suite, at its real rate (the 1-hour analyze benchmark) --------------------

@dataclass(frozen=True)
class StreamRates:
    """How often each stream of a real suite is recorded, s (the emulators' and the suite's own periods,
    read from where they are defined; ``bench/bench_analyze.py --compare REAL.mcap`` sets a real
    recording's measured rates beside the synthetic file's)."""

    world_tick_s: float            # plant contact force, iiwa flange, trolley position: every tick
    truth_s: float                 # plant / iiwa / crane truth
    state_s: float                 # iiwa state datagram (stock profile: 36 ms sleep + up to one tick)
    plc_frames_s: float            # PLC status + two position frames
    status_s: float                # each emulator's JSON status

    @classmethod
    def real(cls) -> "StreamRates":
        from rcbench.emulators.base import STATUS_PERIOD_S, TRUTH_PERIOD_S
        from rcbench.protocols.crane import STATUS_PERIOD_S as PLC_STATUS_PERIOD_S
        from rcbench.protocols.iiwa import STOCK_STATE_PERIOD_S

        tick_s = 0.001          # every emulator's tick (emulators/base.py), the plant's 1 kHz
        return cls(tick_s, TRUTH_PERIOD_S, STOCK_STATE_PERIOD_S + tick_s, PLC_STATUS_PERIOD_S, STATUS_PERIOD_S)


def write_real_rate_run(recorder: Recorder, suite: Suite, repeat: int = 1, t0_ns: int = 1_000_000_000,
                        gap_s: float = 2.0, rates: StreamRates | None = None) -> int:
    """``repeat`` x every trial of ``suite`` with every stream a real suite records, at the real rates
    and in the real encodings: the control cycle and timing every period, pose commands every robot
    command period with the iiwa's receive stamps, iiwa state datagrams every state period (the iiwa's
    send and the harness's receive), CAN commands every crane command period with the PLC's receive
    stamps, the PLC's status and position frames (PLC send, harness receive), the world's contact force,
    the flange and trolley positions every tick, the three truths, the emulators' JSON status; between
    trials the streams go on (the robot holding).  Signals follow the design model.  Returns the end
    time (ns)."""
    from rcbench.controllers.simulation import simulate_scheme

    rates = rates or StreamRates.real()
    period_ns = int(round(suite.period_s * 1e9))
    tick_ns = int(round(rates.world_tick_s * 1e9))
    if period_ns % tick_ns:
        raise ValueError("write_real_rate_run: period_s must be a multiple of the world tick")
    w = _RealStreams(recorder, suite, rates)
    models = {spec.name: simulate_scheme(suite.scheme, spec.trapezoid, dt_s=suite.period_s) for spec in suite.trials}
    t = t0_ns
    for _ in range(repeat):
        for spec in suite.trials:
            m = models[spec.name]
            recorder.trial_start(spec.name, spec.to_dict(), t_ns=t)
            for k in range(len(m.t_s)):        # the first wake one period after the start, as the loop's
                w.cycle(t + (k + 1) * period_ns, float(m.t_s[k]), float(m.v_xd_mps[k]), float(m.v_ar_mps[k]),
                        float(m.v_cmd_mps[k]), float(m.x_r_m[k]), float(m.v_xr_mps[k]), float(m.force_N[k]),
                        float(m.v_ac_mps[k]), float(m.x_c_m[k]), float(m.v_c_mps[k]))
            t += (len(m.t_s) + 1) * period_ns
            recorder.trial_end(spec.name, {"stop_reason": None, "cycles": len(m.t_s)}, t_ns=t)
            hold = (0.0, 0.0, 0.0, float(m.x_r_m[-1]), 0.0, 0.0, 0.0, float(m.x_c_m[-1]), 0.0)
            for k in range(int(gap_s * 1e9) // period_ns - 1):
                w.cycle(t + (k + 1) * period_ns, k * suite.period_s, *hold)
            t += int(gap_s * 1e9)
    return t


class _RealStreams:
    """Emits, per control cycle, the messages every stream of a real suite has due in it."""

    def __init__(self, recorder: Recorder, suite: Suite, rates: StreamRates) -> None:
        from rcbench.protocols import crane as crane_proto

        self.rec, self.suite, self.crane = recorder, suite, crane_proto
        self.period_ns = int(round(suite.period_s * 1e9))
        self.tick_ns = int(round(rates.world_tick_s * 1e9))
        self.every = {name: int(round(getattr(rates, name) * 1e9)) for name in
                      ("truth_s", "state_s", "plc_frames_s", "status_s")}
        self.next = dict.fromkeys(self.every, 0)
        self.robot_cadence = CommandCadence(suite.robot_command_period_s, suite.period_s)
        self.crane_cadence = CommandCadence(suite.crane_command_period_s, suite.period_s)
        self.cycle_no = 0
        self.counter = 0
        self.x0 = suite.start_x_m
        self.last_state_ns = 0
        self.bench = "synthetic"

    def cycle(self, wake: int, trial_t: float, v_xd: float, v_ar: float, v_cmd: float, x_r: float, v_xr: float,
              force: float, v_ac: float, x_c: float, v_c: float) -> None:
        rec, k = self.rec, self.cycle_no
        x_r, x_c = self.x0 + x_r, self.x0 + x_c - 0.05
        for tick in range(wake - self.period_ns + self.tick_ns, wake + 1, self.tick_ns):
            self._world_tick(tick, x_r, x_c, force, v_c)
        if self.robot_cadence.due(k):
            self._pose_command(wake + 30_000, x_r)
        if self.crane_cadence.due(k):
            self._crane_command(wake + 40_000, v_ac)
        age = (wake - self.last_state_ns) / 1e9 if self.last_state_ns else math.nan
        rec.timing(cycle=k, scheduled_ns=wake - 8_000, wake_ns=wake, compute_ns=180_000, cpu_ns=170_000, overrun=0)
        rec.cycle(t_ns=wake, cycle=k, trial_time_s=trial_t, v_xd_mps=v_xd, v_ar_mps=v_ar, v_cmd_mps=v_cmd, x_cmd_m=x_r,
                  x_r_m=x_r, v_xr_mps=v_xr, force_N=force, force_filtered_N=force, v_ac_mps=v_ac, v_ac_sent_mps=v_ac,
                  x_c_m=x_c, v_c_mps=v_c, state_age_s=age, crane_state=2, crane_faults=0, supervisor=0)
        self.cycle_no += 1

    def _due(self, name: str, t: int) -> bool:
        if t < self.next[name]:
            return False
        self.next[name] = max(self.next[name] + self.every[name], t)
        return True

    def _world_tick(self, t: int, x_r: float, x_c: float, force: float, v_c: float) -> None:
        rec = self.rec
        R = self.suite.environment.rope_m
        rec.log("/plant/contact_force", t, CONTACT_FORCE.pack(t, force, 0.0, 0.0))
        rec.log("/emulator/iiwa/ee_position", t, EE_POSITION.pack(t, x_r, 0.0, 0.3976))
        rec.log("/emulator/crane/trolley_position", t, TROLLEY_POSITION.pack(t, x_c, 0.0, 0.0))
        truth_tick = self._due("truth_s", t)
        if truth_tick:
            sway = math.asin(max(-1.0, min(1.0, (x_r - x_c - 0.05) / R)))
            rec.log("/plant/truth", t, PLANT_TRUTH.pack(t, x_r, -R, sway, 0.0, x_c, x_r, 1))
            rec.log("/emulator/iiwa/truth", t, self._iiwa_truth(t, x_r, force))
            rec.log("/emulator/crane/truth", t, rs.encode_raw(f"rcbench/{self.bench}/crane/truth", CRANE_TRUTH.pack(
                t, 2, 0, 0.0, v_c, 0.0, 0.0, v_c, 0.0, 0.0, x_c, 0.0)))
        if self._due("state_s", t):
            self._state(t, x_r, force)
            if not truth_tick:          # the iiwa publishes its truth on every state tick too
                rec.log("/emulator/iiwa/truth", t, self._iiwa_truth(t, x_r, force))
        if self._due("plc_frames_s", t):
            self._plc_frames(t, x_c)
        if self._due("status_s", t):
            for name in ("iiwa", "crane", "plant"):
                rec.log(f"/emulator/{name}/status", t, json.dumps({"t_ns": t, "emulator": name, "ok": True}).encode())

    def _iiwa_truth(self, t: int, x_r: float, force: float) -> bytes:
        return rs.encode_raw(f"rcbench/{self.bench}/iiwa/truth", IIWA_TRUTH.pack(
            t, x_r, 0.0, 0.3976, x_r, 0.0, 0.3976, 0.0, 0.0, 0.0, force, force, 1))

    def _state(self, t: int, x_r: float, force: float) -> None:
        from rcbench.protocols.iiwa import IiwaState, encode_state

        q = (0.0, 0.6, 0.0, -1.2, 0.0, 1.3, x_r)
        payload = encode_state(IiwaState(q, (1.0,) * 7, (0.1,) * 7, (-force, 0.0, 0.0, 0.0, 0.0, 0.0)))
        arrival = t + 900_000                          # the iiwa's tick work, then loopback UDP
        self.rec.log("/emulator/iiwa/wire_tx", t, WIRE_EVENT.pack(t, 30008, len(payload), payload_digest(payload), 0))
        self.rec.udp_rx(arrival, 30008, payload)
        self.last_state_ns = arrival

    def _plc_frames(self, t: int, x_c: float) -> None:
        c = self.crane
        status = c.encode_status(c.CraneStatus(c.CraneState.REMOTE_ACTIVE, c.FaultBits(0), c.LimitBits(0), 0, 0,
                                               True, self.counter, run_active=True, remote=True, drive_ready=True,
                                               brake_released=True, interface_version=c.INTERFACE_VERSION))
        frames = ((c.STATUS_ID, status), *c.encode_feedback(c.CranePosition(0.0, x_c * 1e3, 0.0, self.counter)))
        for j, (can_id, data) in enumerate(frames):
            sent = t + 20_000 * j
            self.rec.log("/emulator/crane/wire_tx", sent, WIRE_EVENT.pack(sent, can_id, len(data), payload_digest(data), 0))
            self.rec.can_rx(sent + 60_000, can_id, data)
        self.counter = c.next_counter(self.counter)

    def _pose_command(self, t: int, x_r: float) -> None:
        from rcbench.protocols.iiwa import CartesianPose, encode_command

        payload = encode_command(CartesianPose(x_r * 1e3, 0.0, 397.6, math.pi, 0.0, math.pi))
        self.rec.udp_tx(t, 30002, payload)
        rx = t + 25_000
        self.rec.log("/emulator/iiwa/wire_rx", rx, WIRE_EVENT.pack(rx, 30002, len(payload), payload_digest(payload), 0))

    def _crane_command(self, t: int, v_ac: float) -> None:
        c = self.crane
        frame = c.encode_command(0, int(round(v_ac / 0.5 * 1e4)), 0, True, self.counter, run=True)
        self.rec.can_tx(t, c.COMMAND_ID, frame)
        rx = t + 60_000
        self.rec.log("/emulator/crane/wire_rx", rx, WIRE_EVENT.pack(rx, c.COMMAND_ID, len(frame), payload_digest(frame), 0))
