"""A synthetic suite run written through the real :class:`Recorder` (for tests and benchmarks).

The "measurement" is the design model itself (``simulate_scheme`` of the suite), optionally perturbed,
and the emulators' receive stamps are the harness's send stamps plus a known latency — so every metric
of :func:`rcbench.harness.analysis.analyze` has a known value.  No emulator is involved.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from rcbench.harness import recording_schema as rs
from rcbench.harness.recorder import Recorder
from rcbench.harness.suite import Suite
from rcbench.protocols.backplane import PLANT_TRUTH, WIRE_EVENT, payload_digest

_POSE = struct.Struct("<6d")
_CAN = struct.Struct("<hhhBB")       # not the DBC: just 8 distinct bytes per frame for the digests


@dataclass
class SyntheticOptions:
    udp_latency_ns: int = 100_000
    can_latency_ns: int = 150_000
    send_delay_ns: int = 30_000            # cycle wake -> the datagram/frame leaves the harness
    wake_error_ns: int = 10_000            # every cycle wakes this late
    state_every_cycles: int = 1            # a state datagram arrives every N cycles
    overrun_cycles: tuple[int, ...] = ()   # cycle indices (within each trial) flagged as overruns
    force_offset_N: float = 0.0            # added to the measured force
    gap_between_trials_s: float = 1.0
    plant_truth: bool = True
    stop_reason: dict[str, str] = field(default_factory=dict)   # trial name -> supervisor stop reason


def write_synthetic_run(recorder: Recorder, suite: Suite, opts: SyntheticOptions | None = None,
                        repeat: int = 1, t0_ns: int = 1_000_000_000) -> int:
    """Write ``repeat`` x every trial of ``suite``; returns the end time (ns)."""
    from rcbench.controllers.simulation import simulate_scheme

    opts = opts or SyntheticOptions()
    period_ns = int(round(suite.period_s * 1e9))
    can_every = max(1, int(round(suite.crane_command_period_s / suite.period_s)))
    t = t0_ns
    cycle_no = 0
    R = suite.environment.rope_m
    for _ in range(repeat):
        for spec in suite.trials:
            m = simulate_scheme(suite.scheme, spec.trapezoid, dt_s=suite.period_s)
            x_r = suite.start_x_m + m.x_r_m
            x_c = suite.start_x_m + m.x_c_m - 0.05          # trolley 50 mm behind the flange at rest
            force = m.force_N + opts.force_offset_N
            recorder.trial_start(spec.name, spec.to_dict(), t_ns=t)
            t_start = t
            counter = 0
            overruns = set(opts.overrun_cycles)
            for k in range(len(m.t_s)):
                sched = t_start + (k + 1) * period_ns
                wake = sched + opts.wake_error_ns
                if k % opts.state_every_cycles == 0:
                    recorder.udp_rx(wake - 5_000, 30008, struct.pack("<27d", *([float(k)] * 27)))
                pose = _POSE.pack(x_r[k] * 1000.0, 0.0, 397.56, math.pi, 0.0, float(cycle_no))
                tx = wake + opts.send_delay_ns
                dig = payload_digest(pose)
                recorder.udp_tx(tx, 30002, pose)
                rx = tx + opts.udp_latency_ns
                recorder.log("/emulator/iiwa/wire_rx", rx, WIRE_EVENT.pack(rx, 30002, 48, dig, 0))
                if k % can_every == 0:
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
                recorder.timing(cycle_no, sched, wake, 200_000, 190_000, 1 if k in overruns else 0)
                recorder.cycle(wake, cycle_no, float(m.t_s[k]), float(m.v_xd_mps[k]), float(m.v_ar_mps[k]),
                               float(m.v_cmd_mps[k]), float(x_r[k]), float(x_r[k]), float(m.v_xr_mps[k]),
                               float(force[k]), float(force[k]), float(m.v_ac_mps[k]), float(m.v_ac_mps[k]),
                               float(x_c[k]), float(m.v_c_mps[k]), 0.001, 2, 0, 0)
                cycle_no += 1
            t = t_start + len(m.t_s) * period_ns + period_ns
            stop = opts.stop_reason.get(spec.name)
            recorder.trial_end(spec.name, {"stop_reason": stop, "cycles": len(m.t_s)}, t_ns=t)
            t += int(opts.gap_between_trials_s * 1e9)
    return t


def suite_attachments(suite: Suite) -> dict[str, bytes]:
    return {rs.SUITE_ATTACHMENT: suite.source_text.encode()}


def model_peak(suite: Suite, name: str) -> float:
    from rcbench.controllers.simulation import simulate_scheme

    return float(np.max(simulate_scheme(suite.scheme, suite.trial(name).trapezoid, dt_s=suite.period_s).force_N))
