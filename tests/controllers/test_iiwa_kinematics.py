"""iiwa 14 R820 / iiwa 7 R800 kinematics with media flanges and tools: analytic FK values, IK round trips, Jacobian vs finite differences, reach."""

import math

import numpy as np
import pytest

from rcbench.controllers import kinematics as kin
from rcbench.protocols.iiwa import HOME_POSE

DOWN = kin.euler_zyx_to_matrix(math.pi, 0.0, math.pi)


def test_zero_configuration_stands_straight_up():
    p, r = kin.forward(np.zeros(7))
    assert p == pytest.approx([0.0, 0.0, 1.306], abs=1e-12)
    assert r == pytest.approx(np.eye(3), abs=1e-12)
    base, shoulder, elbow, wrist, flange = kin.joint_points(np.zeros(7))
    assert shoulder[2] == pytest.approx(0.360) and elbow[2] == pytest.approx(0.780)
    assert wrist[2] == pytest.approx(1.180) and flange[2] == pytest.approx(1.306)


def test_shoulder_at_90_deg_lays_the_arm_along_x():
    p, r = kin.forward([0, math.pi / 2, 0, 0, 0, 0, 0])
    assert p == pytest.approx([0.946, 0.0, 0.360], abs=1e-12)
    assert r @ np.array([0, 0, 1.0]) == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
    p, _ = kin.forward([math.pi / 2, math.pi / 2, 0, 0, 0, 0, 0])
    assert p == pytest.approx([0.0, 0.946, 0.360], abs=1e-12)


def test_joint_4_turns_about_minus_y():
    # positive q4 folds the forearm towards -x (KUKA DH alpha_3 = +90 deg)
    p, _ = kin.forward([0, 0, 0, math.pi / 2, 0, 0, 0])
    assert p == pytest.approx([-0.526, 0.0, 0.780], abs=1e-12)


def test_planar_flange_down_configuration():
    # q2 - q4 + q6 = pi points the flange down; q = (0, 30, 0, -60, 0, 90, 0) deg
    q = np.deg2rad([0, 30, 0, -60, 0, 90, 0])
    p, r = kin.forward(q)
    assert p == pytest.approx([0.21 + 0.40, 0.0, 0.36 + 0.42 * math.cos(math.pi / 6) - 0.126], abs=1e-12)
    assert r == pytest.approx(DOWN, abs=1e-12)


def test_kuka_euler_home_orientation_and_round_trip():
    assert kin.euler_zyx_to_matrix(*HOME_POSE.abc_rad) == pytest.approx(np.diag([-1.0, 1.0, -1.0]), abs=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(200):
        a, c = rng.uniform(-math.pi, math.pi, 2)
        b = rng.uniform(-1.5, 1.5)
        r = kin.euler_zyx_to_matrix(a, b, c)
        assert np.allclose(kin.matrix_to_euler_zyx(r), (a, b, c), atol=1e-9)
    a, b, c = kin.matrix_to_euler_zyx(kin.euler_zyx_to_matrix(0.3, math.pi / 2, 0.0))  # gimbal lock
    assert kin.euler_zyx_to_matrix(a, b, c) == pytest.approx(kin.euler_zyx_to_matrix(0.3, math.pi / 2, 0.0), abs=1e-9)


def test_home_pose_inverse():
    q = kin.inverse((np.array(HOME_POSE.position_m), DOWN))
    p, r = kin.forward(q)
    assert p == pytest.approx(HOME_POSE.position_m, abs=1e-9)
    assert r == pytest.approx(DOWN, abs=1e-9)
    assert q[3] < 0 and q[5] > 0 and kin.within_limits(q)
    assert q == pytest.approx(kin.DEFAULT_SEED, abs=2e-3)
    # the same pose given as 6 numbers (m, KUKA Euler)
    q6 = kin.inverse((*HOME_POSE.position_m, *HOME_POSE.abc_rad))
    assert q6 == pytest.approx(q)


def test_inverse_over_the_bench_workspace():
    """Flange down at z = 0.40 m, x 0.38..0.78 m, y +-0.2 m wherever the wrist is within reach."""
    seed = kin.DEFAULT_SEED
    solved = 0
    for x in np.linspace(0.38, 0.78, 21):
        for y in np.linspace(-0.2, 0.2, 9):
            target = np.array([x, y, 0.40])
            wrist_r = math.hypot(x, y)
            if math.hypot(wrist_r, 0.40 + 0.126 - 0.36) > 0.82:
                with pytest.raises(kin.KinematicsError, match="out of reach"):
                    kin.inverse((target, DOWN), seed)
                continue
            q = kin.inverse((target, DOWN), seed)
            p, r = kin.forward(q)
            assert p == pytest.approx(target, abs=1e-9)
            assert r == pytest.approx(DOWN, abs=1e-9)
            assert kin.within_limits(q)
            solved += 1
    assert solved > 170


def test_arm_angle_zero_keeps_the_elbow_in_the_vertical_plane():
    for target in ([0.5, 0.15, 0.4], [0.7, -0.1, 0.45]):
        q = kin.inverse((np.array(target), DOWN))
        _, shoulder, elbow, wrist, _ = kin.joint_points(q)
        normal = np.cross([0, 0, 1.0], wrist - shoulder)      # the plane through the base axis and wrist
        assert float(normal @ (elbow - shoulder)) == pytest.approx(0.0, abs=1e-9)
        assert q[2] == pytest.approx(0.0, abs=1e-9)
    q = kin.inverse((np.array([0.6, 0.0, 0.4]), DOWN), elbow=0.4)
    assert abs(q[2]) > 0.1 and kin.forward(q)[0] == pytest.approx([0.6, 0.0, 0.4], abs=1e-9)
    assert kin.arm_angle(q) == pytest.approx(0.4, abs=1e-9)
    assert kin.arm_angle(kin.DEFAULT_SEED) == pytest.approx(0.0, abs=1e-9)


def test_inverse_of_random_configurations_round_trips():
    rng = np.random.default_rng(7)
    done = 0
    for _ in range(300):
        q = rng.uniform(-0.9, 0.9, 7) * kin.JOINT_LIMITS_RAD
        p, r = kin.forward(q)
        # at the arm angle of q, IK seeded near q must find q itself
        try:
            q_ik = kin.inverse((p, r), q_seed=q + 0.01, elbow=kin.arm_angle(q))
        except kin.KinematicsError:
            continue
        p2, r2 = kin.forward(q_ik)
        assert p2 == pytest.approx(p, abs=1e-8)
        assert r2 == pytest.approx(r, abs=1e-8)
        assert q_ik == pytest.approx(q, abs=1e-6)
        done += 1
    assert done > 200


def test_seeded_inverse_changes_minimally_along_a_path():
    q = kin.DEFAULT_SEED
    previous = None
    for x in np.linspace(0.40, 0.78, 200):
        q = kin.inverse((np.array([x, 0.05, 0.40]), DOWN), q)
        if previous is not None:
            assert np.max(np.abs(q - previous)) < 0.05
        previous = q


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(20):
        q = rng.uniform(-1, 1, 7) * kin.JOINT_LIMITS_RAD
        jac = kin.jacobian(q)
        p0, r0 = kin.forward(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            p1, r1 = kin.forward(q + dq)
            assert jac[0:3, i] == pytest.approx((p1 - p0) / h, abs=1e-5)
            assert jac[3:6, i] == pytest.approx(kin.rotation_log(r1 @ r0.T) / h, abs=1e-5)


def test_out_of_reach_and_too_close_are_clear_errors():
    with pytest.raises(kin.KinematicsError, match="out of reach"):
        kin.inverse((np.array([1.2, 0.0, 0.4]), DOWN))
    # flange down at z = 0.40: x = 0.35 m needs |q4| = 124 deg > 120 deg
    with pytest.raises(kin.KinematicsError, match="too close"):
        kin.inverse((np.array([0.35, 0.0, 0.40]), DOWN))
    with pytest.raises(kin.KinematicsError):
        kin.inverse((np.array([math.nan, 0.0, 0.4]), DOWN))
    assert issubclass(kin.KinematicsError, ValueError)


def test_joint_vector_shape_is_checked():
    with pytest.raises(ValueError, match="7 elements"):
        kin.forward(np.zeros(6))


# --- robot models, media flanges, tool: golden values from the hand calculation ---------------------

JOINT_HOME = np.deg2rad(kin.APPLICATION_JOINT_HOME_DEG)


def _hand_home_mm(d_bs, l_upper, l_fore, d_wf):
    """The joint home worked by hand: the arm in the x-z plane, upper arm 30 deg from vertical, forearm
    at 30 + 80 = 110 deg, the flange at 110 + 70 = 180 deg (pointing straight down)."""
    x = l_upper * math.sin(math.radians(30)) + l_fore * math.sin(math.radians(110))
    z = d_bs + l_upper * math.cos(math.radians(30)) + l_fore * math.cos(math.radians(110)) - d_wf
    return np.array([x, 0.0, z]) * 1000.0


@pytest.mark.parametrize("model, flange, offset_mm, expected_mm", [
    ("iiwa14_r820", "none", None, (585.877, 0.0, 460.9226)),
    ("iiwa7_r800", "none", None, (575.877, 0.0, 423.6021)),
    ("iiwa7_r800", None, 26.0, (575.877, 0.0, 397.6021)),            # 0.152 m wrist-to-flange
    ("iiwa14_r820", "media_flange_electric", None, (585.877, 0.0, 425.9226)),
    ("iiwa14_r820", "media_flange_touch_pneumatic", None, (585.877, 0.0, 399.9226)),
    ("iiwa7_r800", "media_flange_io", None, (575.877, 0.0, 388.6021)),
    ("iiwa7_r800", "media_flange_touch_pneumatic", None, (575.877, 0.0, 362.6021)),
])
def test_joint_home_golden(model, flange, offset_mm, expected_mm):
    arm = kin.make_kinematics(model, flange, offset_mm)
    p, r = arm.forward(JOINT_HOME)
    assert p * 1000.0 == pytest.approx(expected_mm, abs=1e-3)
    m = kin.ROBOT_MODELS[model]
    assert p * 1000.0 == pytest.approx(_hand_home_mm(m.d_base_shoulder_m, m.l_upper_arm_m, m.l_forearm_m,
                                                     arm.wrist_to_flange_m), abs=1e-9)
    assert r == pytest.approx(DOWN, abs=1e-12)                         # (pi, 0, pi)


def test_kuka_link_lengths():
    i14, i7 = kin.ROBOT_MODELS["iiwa14_r820"], kin.ROBOT_MODELS["iiwa7_r800"]
    assert (i14.d_base_shoulder_m, i14.l_upper_arm_m, i14.l_forearm_m, i14.d_wrist_flange_m) == (0.360, 0.420, 0.400, 0.126)
    assert (i7.d_base_shoulder_m, i7.l_upper_arm_m, i7.l_forearm_m, i7.d_wrist_flange_m) == (0.340, 0.400, 0.400, 0.126)
    assert kin.FLANGES["media_flange_electric"] == kin.FLANGES["media_flange_pneumatic"] == kin.FLANGES["media_flange_io"] == 0.035
    assert kin.FLANGES["media_flange_touch_pneumatic"] == 0.061 and kin.FLANGES["none"] == 0.0


def test_application_cartesian_home_is_the_joint_home_of_an_iiwa7_with_152_mm():
    """The application's hard-coded Cartesian home is (within 0.1 mm) its joint home on an iiwa 7 R800
    with 0.152 m wrist-to-flange: the IK of HOME_POSE on that arm comes back to the joint home."""
    arm = kin.make_kinematics("iiwa7_r800", flange_offset_mm=26.0)
    q = arm.inverse((*HOME_POSE.position_m, *HOME_POSE.abc_rad), JOINT_HOME)
    assert np.rad2deg(q) == pytest.approx(kin.APPLICATION_JOINT_HOME_DEG, abs=0.02)
    # ... and not on an iiwa 14 with the bare flange: there the joint home is 10 mm and 63 mm away
    p14, _ = kin.make_kinematics("iiwa14_r820").forward(JOINT_HOME)
    assert p14 * 1000.0 - np.array([HOME_POSE.x_mm, HOME_POSE.y_mm, HOME_POSE.z_mm]) == pytest.approx(
        [10.007, -0.05, 63.363], abs=1e-3)


@pytest.mark.parametrize("model", list(kin.ROBOT_MODELS))
@pytest.mark.parametrize("flange", list(kin.FLANGES))
def test_home_pose_round_trip_every_model_and_flange(model, flange):
    arm = kin.make_kinematics(model, flange)
    q = arm.inverse((np.array(HOME_POSE.position_m), DOWN))
    p, r = arm.forward(q)
    assert p == pytest.approx(HOME_POSE.position_m, abs=1e-9) and r == pytest.approx(DOWN, abs=1e-9)
    assert arm.within_limits(q) and abs(arm.arm_angle(q)) < 1e-9
    # the wrist centre does not depend on the flange: the flange frame is wrist + d_wf * z
    wrist = arm.joint_points(q)[3]
    assert wrist == pytest.approx(p - arm.wrist_to_flange_m * r[:, 2], abs=1e-12)


def test_jacobian_matches_finite_differences_iiwa7_flange_and_tcp():
    tool = kin.make_tool({"name": "probe", "tcp_mm": [10.0, -5.0, 120.0], "tcp_abc_deg": [0.0, 0.0, 30.0]})
    arm = kin.make_kinematics("iiwa7_r800", "media_flange_touch_pneumatic", tool=tool)
    q = np.array([0.3, 0.5, -0.2, -1.3, 0.4, 0.9, 0.1])
    h = 1e-7
    for frame, fk in (("flange", arm.forward), ("tcp", arm.forward_tcp)):
        jac = arm.jacobian(q, frame)
        p0, r0 = fk(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            p1, r1 = fk(q + dq)
            assert (p1 - p0) / h == pytest.approx(jac[0:3, i], abs=1e-5)
            assert kin.rotation_log(r0.T @ r1) / h == pytest.approx(r0.T @ jac[3:6, i], abs=1e-5)


def test_tool_tcp_is_in_the_flange_frame():
    arm = kin.make_kinematics("iiwa14_r820", tool={"name": "gripper", "tcp_mm": [0, 0, 100]})
    p, r = arm.forward(JOINT_HOME)
    p_tcp, r_tcp = arm.forward_tcp(JOINT_HOME)
    assert p_tcp * 1000.0 == pytest.approx(p * 1000.0 + [0.0, 0.0, -100.0], abs=1e-9)   # flange points down
    assert r_tcp == pytest.approx(r)
    assert "gripper" in arm.describe() and "LBR iiwa 14 R820" in arm.describe()


def test_module_level_api_is_the_stock_arm():
    assert kin.DEFAULT_KINEMATICS == kin.make_kinematics()
    assert kin.DEFAULT_KINEMATICS.wrist_to_flange_m == 0.126
    q = np.array([0.1, 0.4, 0.0, -1.2, 0.0, 1.0, 0.2])
    assert kin.forward(q)[0] == pytest.approx(kin.make_kinematics("iiwa14_r820", "none").forward(q)[0], abs=0)


@pytest.mark.parametrize("kwargs, message", [
    ({"model": "iiwa14"}, "robot model 'iiwa14' unknown; expected one of iiwa14_r820, iiwa7_r800"),
    ({"flange": "media"}, "flange 'media' unknown"),
    ({"flange": "none", "flange_offset_mm": 35.0}, "either a flange"),
    ({"flange_offset_mm": -1.0}, "flange_offset_mm: expected a number 0..500"),
    ({"flange_offset_mm": math.nan}, "flange_offset_mm"),
    ({"tool": {"tcp_mm": [0, 0]}}, "tool.tcp_mm: expected 3 finite numbers"),
    ({"tool": {"mass_kg": 1.0}}, "tool: unknown key"),
    ({"tool": 3}, "tool: expected"),
])
def test_make_kinematics_names_the_bad_key(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        kin.make_kinematics(**kwargs)


def test_explicit_offset_names_a_matching_flange():
    assert kin.make_kinematics(flange_offset_mm=35.0).flange_name == "media_flange_electric"
    assert kin.make_kinematics(flange_offset_mm=26.0).flange_name == "custom"
    assert kin.flange_names_for_offset(0.0612) == ["media_flange_touch_pneumatic"]
