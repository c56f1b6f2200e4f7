"""The safety supervisor (design.md §5): every cycle, before anything is sent, it checks the measured force,
the commanded velocities and travel, the freshness of the robot state and of the crane status, the
crane's faults, that the crane PLC is running in Remote (REMOTE_ACTIVE: the harness starts every phase
with the PLC's start-up handshake) and the emulators' liveliness.  The first violation stops the trial: its stop code and a
sentence naming the measured value and the limit go into the verdict and the recording, followed by every
other violation of the same cycle ("; also ..."), so that e.g. a controller hang that both starved the
state stream and tripped the PLC watchdog names both.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from enum import IntEnum

from rcbench.harness.verdict.suite import SupervisorLimits
from rcbench.protocols.crane import CraneState, crane_state_name


class StopCode(IntEnum):
    """Recorded in ``/control/cycle.supervisor`` (0 = running)."""

    RUNNING = 0
    FORCE_LIMIT = 1
    ROBOT_SPEED_LIMIT = 2
    CRANE_SPEED_LIMIT = 3
    TRAVEL_LIMIT = 4
    STATE_LOST = 5
    CRANE_STATUS_LOST = 6
    CRANE_FAULT = 7
    EMULATOR_DEAD = 8
    NONFINITE = 9
    OPERATOR = 10


@dataclass(frozen=True)
class Stop:
    code: StopCode
    reason: str


@dataclass
class CycleInputs:
    """What the supervisor looks at in one cycle (SI units, monotonic ns)."""

    now_ns: int
    force_N: float
    v_cmd_mps: float
    x_cmd_m: float
    v_crane_cmd_mps: float
    last_state_ns: int | None
    last_crane_status_ns: int | None
    crane_faults: int
    crane_fault_names: str = ""
    dead_emulators: tuple[str, ...] = ()
    crane_state: int | None = None      # CraneState of the latest status (None: not judged)
    crane_remote: bool = True
    crane_interlock: bool = False       # the PLC's InterlockZeroRef


class Supervisor:
    def __init__(self, limits: SupervisorLimits, period_s: float) -> None:
        self.limits = limits
        self.state_timeout_ns = int(limits.state_timeout_periods * period_s * 1e9)
        self.crane_timeout_ns = int(limits.crane_status_timeout_s * 1e9)
        self.stop: Stop | None = None

    def check(self, c: CycleInputs) -> Stop | None:
        """The stop of this cycle (latched): its first violation, naming the others; or None."""
        if self.stop is not None:
            return self.stop
        violations = list(self._violations(c))
        if not violations:
            return None
        first, *others = violations
        self.stop = Stop(first.code, "; also ".join([first.reason, *(v.reason for v in others)]))
        return self.stop

    def _violations(self, c: CycleInputs) -> Iterator[Stop]:
        """Every violation of this cycle, the most fundamental first (a dead emulator explains the rest)."""
        L = self.limits
        if c.dead_emulators:
            yield Stop(StopCode.EMULATOR_DEAD, f"emulator(s) {', '.join(c.dead_emulators)} lost liveliness")
        for name, value in (("force", c.force_N), ("robot velocity command", c.v_cmd_mps),
                            ("robot position command", c.x_cmd_m), ("crane velocity command", c.v_crane_cmd_mps)):
            if not math.isfinite(value):
                yield Stop(StopCode.NONFINITE, f"{name} is not finite ({value})")
                return                # the limits below cannot judge a NaN
        if abs(c.force_N) > L.max_force_N:
            yield Stop(StopCode.FORCE_LIMIT, f"|F| = {abs(c.force_N):.1f} N > limit {L.max_force_N:g} N")
        if abs(c.v_cmd_mps) > L.max_robot_speed_mps:
            yield Stop(StopCode.ROBOT_SPEED_LIMIT,
                       f"robot |v_cmd| = {abs(c.v_cmd_mps):.3f} m/s > limit {L.max_robot_speed_mps:g} m/s")
        if abs(c.v_crane_cmd_mps) > L.max_crane_speed_mps:
            yield Stop(StopCode.CRANE_SPEED_LIMIT,
                       f"crane |v_ac| = {abs(c.v_crane_cmd_mps):.3f} m/s > limit {L.max_crane_speed_mps:g} m/s")
        if not (L.x_min_m <= c.x_cmd_m <= L.x_max_m):
            yield Stop(StopCode.TRAVEL_LIMIT,
                       f"robot x command {c.x_cmd_m:.4f} m outside travel [{L.x_min_m:g}, {L.x_max_m:g}] m")
        if c.last_state_ns is None or c.now_ns - c.last_state_ns > self.state_timeout_ns:
            age = "never" if c.last_state_ns is None else f"{(c.now_ns - c.last_state_ns) / 1e6:.1f} ms ago"
            yield Stop(StopCode.STATE_LOST, f"no robot state for {L.state_timeout_periods} periods "
                                             f"(limit {self.state_timeout_ns / 1e6:g} ms; last {age})")
        if c.last_crane_status_ns is None or c.now_ns - c.last_crane_status_ns > self.crane_timeout_ns:
            age = "never" if c.last_crane_status_ns is None else f"{(c.now_ns - c.last_crane_status_ns) / 1e6:.1f} ms ago"
            yield Stop(StopCode.CRANE_STATUS_LOST, f"no crane status within {L.crane_status_timeout_s * 1e3:g} ms "
                                                   f"(last {age})")
        if c.crane_faults:
            yield Stop(StopCode.CRANE_FAULT, f"crane PLC reports fault(s) {c.crane_fault_names or hex(c.crane_faults)}")
        # (a PLC with a fault is not running either: the fault is the reason, named once)
        if c.crane_state is not None and not c.crane_faults and (c.crane_state != CraneState.REMOTE_ACTIVE
                                                               or not c.crane_remote):
            state = crane_state_name(c.crane_state)
            yield Stop(StopCode.CRANE_FAULT, f"crane PLC not running: state {state}"
                       + ("" if c.crane_remote else ", in Local mode (switch it to Remote)")
                       + (", its zero-reference interlock refused a start" if c.crane_interlock else ""))
