"""The pure velocity-control baseline of the paper's comparison (section IV-A.1): the same desired
velocity v_xd is sent to the robot and to the crane, with no admittance and no force feedback."""

from __future__ import annotations

from rcbench.validate import check_finite


class VelocityControlBaseline:
    """Stateless by design: ``step(dt_s, v_xd) -> (v_robot_cmd, v_crane_cmd)``."""

    def step(self, dt_s: float, v_xd_mps: float) -> tuple[float, float]:
        check_finite("v_xd_mps", v_xd_mps)
        return v_xd_mps, v_xd_mps

    def reset(self) -> None:
        pass
