"""Desired-velocity profiles.  The paper's trapezoid shape is not given; the default (design.md §1): 1 s rest, 2 s ramp
up, 6 s cruise, 2 s ramp down, rest to 20 s.  Every part is configurable."""

from __future__ import annotations

from dataclasses import dataclass

from rcbench.validate import check_finite, check_nonnegative, check_positive


@dataclass(frozen=True)
class Trapezoid:
    """Trapezoidal velocity v_xd(t) (m/s): rest, linear ramp up, cruise at v_peak, ramp down, rest."""

    v_peak_mps: float
    rest_s: float = 1.0
    ramp_up_s: float = 2.0
    cruise_s: float = 6.0
    ramp_down_s: float = 2.0
    duration_s: float = 20.0

    def __post_init__(self) -> None:
        check_finite("v_peak_mps", self.v_peak_mps)
        for name in ("rest_s", "ramp_up_s", "cruise_s", "ramp_down_s"):
            check_nonnegative(name, getattr(self, name))
        check_positive("duration_s", self.duration_s)
        if self.motion_end_s > self.duration_s + 1e-12:
            raise ValueError(f"duration_s ({self.duration_s}) is shorter than the profile's motion "
                             f"({self.motion_end_s} s)")

    @property
    def cruise_start_s(self) -> float:
        return self.rest_s + self.ramp_up_s

    @property
    def cruise_end_s(self) -> float:
        return self.cruise_start_s + self.cruise_s

    @property
    def motion_end_s(self) -> float:
        return self.cruise_end_s + self.ramp_down_s

    def cruise_window(self) -> tuple[float, float]:
        return self.cruise_start_s, self.cruise_end_s

    def motion_window(self) -> tuple[float, float]:
        return self.rest_s, self.motion_end_s

    @property
    def distance_m(self) -> float:
        """The desired travel: integral of v_xd."""
        return self.v_peak_mps * (0.5 * self.ramp_up_s + self.cruise_s + 0.5 * self.ramp_down_s)

    def velocity(self, t_s: float) -> float:
        if t_s < self.rest_s:
            return 0.0
        if t_s < self.cruise_start_s:
            return self.v_peak_mps * (t_s - self.rest_s) / self.ramp_up_s
        if t_s < self.cruise_end_s:
            return self.v_peak_mps
        if t_s < self.motion_end_s:
            return self.v_peak_mps * (self.motion_end_s - t_s) / self.ramp_down_s
        return 0.0


class TrapezoidGenerator:
    """The trapezoid as a discrete block: explicit time state, ``step(dt_s) -> v_xd``."""

    def __init__(self, profile: Trapezoid) -> None:
        self.profile = profile
        self.t_s = 0.0

    def step(self, dt_s: float) -> float:
        check_positive("dt_s", dt_s)
        v = self.profile.velocity(self.t_s)
        self.t_s += dt_s
        return v

    @property
    def done(self) -> bool:
        return self.t_s >= self.profile.duration_s

    def reset(self) -> None:
        self.t_s = 0.0
