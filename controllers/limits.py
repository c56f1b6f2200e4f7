"""Velocity and force limits and force filtering: the last line between a controller and a wire.

The controllers never emit a non-finite or out-of-limit command (design.md §5): :class:`VelocityLimiter`
saturates speed and acceleration and maps a non-finite request to zero (counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rcbench.validate import check_positive


@dataclass
class VelocityLimiter:
    """Saturates |v| <= max_speed_mps and |dv/dt| <= max_accel_mps2; explicit state: the last output."""

    max_speed_mps: float
    max_accel_mps2: float = math.inf
    last_mps: float = 0.0
    saturated: int = field(default=0)
    rejected_nonfinite: int = field(default=0)

    def __post_init__(self) -> None:
        check_positive("max_speed_mps", self.max_speed_mps)
        if not (self.max_accel_mps2 > 0):
            raise ValueError(f"max_accel_mps2 must be > 0, got {self.max_accel_mps2}")

    def step(self, dt_s: float, v_mps: float) -> float:
        check_positive("dt_s", dt_s)
        if not math.isfinite(v_mps):
            self.rejected_nonfinite += 1
            v_mps = 0.0
        v = min(max(v_mps, -self.max_speed_mps), self.max_speed_mps)
        dv_max = self.max_accel_mps2 * dt_s
        v = min(max(v, self.last_mps - dv_max), self.last_mps + dv_max)
        if v != v_mps:
            self.saturated += 1
        self.last_mps = v
        return v

    def reset(self, v_mps: float = 0.0) -> None:
        self.last_mps = v_mps


class ForceFilter:
    """First-order low-pass on the measured force, cutoff ``cutoff_hz`` (0 = pass-through).

    Discretised exactly (zero-order hold): alpha = 1 - exp(-2 pi f_c dt).  A non-finite sample is
    ignored (the previous output held) and counted.
    """

    def __init__(self, cutoff_hz: float = 0.0) -> None:
        if not (cutoff_hz >= 0 and math.isfinite(cutoff_hz)):
            raise ValueError(f"cutoff_hz must be a finite number >= 0, got {cutoff_hz!r}")
        self.cutoff_hz = cutoff_hz
        self.value_N = 0.0
        self.rejected_nonfinite = 0
        self._primed = False

    def step(self, dt_s: float, force_N: float) -> float:
        check_positive("dt_s", dt_s)
        if not math.isfinite(force_N):
            self.rejected_nonfinite += 1
            return self.value_N
        if self.cutoff_hz == 0 or not self._primed:
            self.value_N = force_N
            self._primed = True
            return self.value_N
        alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
        self.value_N += alpha * (force_N - self.value_N)
        return self.value_N

    def reset(self) -> None:
        self.value_N = 0.0
        self._primed = False
