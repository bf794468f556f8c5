"""Stewart platform: geometry, IK (paper eqs. 5-8), FK, physical limits, continuity, workspace, servo
ticks, config, metrics."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from prospect_flow.errors import ConfigError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.metrics import (
    pose_error_stats,
    position_rmse,
    quaternion_error,
    rotation_error,
)
from prospect_flow.kinematics.rotations import euler_zyx_to_matrix, matrix_to_euler_zyx, rotvec_to_matrix
from prospect_flow.kinematics.stewart import (
    LegStatus,
    PoseBox,
    ServoCalibration,
    StewartGeometry,
    StewartUnreachableError,
    forward_kinematics,
    goal_ticks,
    inverse_kinematics,
    neutral_pose,
    path_reachable,
    workspace,
)
from prospect_flow.kinematics.stewart._rods import EXACT_BELOW, segment_distance

DATA = Path(__file__).parent / "data"
G = StewartGeometry.prospect()
H0 = G.neutral_height


def random_poses(n, *, seed=0, xy=0.015, z=0.02, angle=0.3):
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 3)) * (xy, xy, z) + (0.0, 0.0, H0)
    e = rng.uniform(-angle, angle, (n, 3))
    return t, e


def test_published_geometry_matches_design_facts():
    np.testing.assert_allclose(G.base_anchors[0], [-0.0105, -0.06396, 0.0], atol=1e-15)
    np.testing.assert_allclose(G.platform_anchors[0], [-0.0075, -0.06296, 0.003], atol=1e-15)
    np.testing.assert_allclose(G.base_anchors[1], [0.0105, -0.06396, 0.0], atol=1e-15)
    # legs 3-6 are legs 1-2 rotated by 120° and 240°
    rz120 = euler_zyx_to_matrix([2 * math.pi / 3, 0, 0])
    np.testing.assert_allclose(G.base_anchors[2:4], G.base_anchors[0:2] @ rz120.T, atol=1e-15)
    np.testing.assert_allclose(G.platform_anchors[4:6], G.platform_anchors[2:4] @ rz120.T, atol=1e-15)
    np.testing.assert_allclose(np.degrees(G.beta), [180, 0, 300, 120, 60, 240])
    assert (G.horn_length, G.rod_length) == (0.040, 0.100)
    assert G.servo_min == pytest.approx(math.radians(-50)) and G.servo_max == pytest.approx(math.radians(90))
    assert H0 == pytest.approx(0.08728, abs=1e-5)


def test_horns_are_horizontal_at_the_neutral_height():
    ik = inverse_kinematics(*neutral_pose(G), G)
    assert ik.reachable
    np.testing.assert_allclose(ik.angles, 0.0, atol=1e-12)
    # just above and below, horns tilt the same way on every leg
    assert np.all(inverse_kinematics([0, 0, H0 + 0.002], np.eye(3), G).angles > 0.0)
    assert np.all(inverse_kinematics([0, 0, H0 - 0.002], np.eye(3), G).angles < 0.0)


@pytest.mark.parametrize("z", [0.075, 0.08, 0.095, 0.105])
def test_level_pose_gives_six_equal_angles(z):
    ik = inverse_kinematics([0.0, 0.0, z], np.eye(3), G)
    assert ik.reachable
    np.testing.assert_allclose(ik.angles, ik.angles[0], atol=1e-12)


def test_from_parameters_reproduces_the_published_anchors():
    g = StewartGeometry.from_parameters(
        math.hypot(10.5, 63.96) * 1e-3,
        math.hypot(7.5, 62.96) * 1e-3,
        2 * math.atan2(10.5, 63.96),
        2 * math.atan2(7.5, 62.96),
        0.040,
        0.100,
        platform_anchor_z=0.003,
    )
    np.testing.assert_allclose(g.base_anchors, G.base_anchors, atol=1e-12)
    np.testing.assert_allclose(g.platform_anchors, G.platform_anchors, atol=1e-12)
    np.testing.assert_allclose(np.exp(1j * g.beta), np.exp(1j * G.beta), atol=1e-12)
    assert g.neutral_height == pytest.approx(H0, abs=1e-12)


def test_euler_convention_is_scipy_intrinsic_zyx():
    rng = np.random.default_rng(3)
    e = rng.uniform(-math.pi, math.pi, (500, 3)) * (1, 0.49, 1)
    expected = Rotation.from_euler("ZYX", e).as_matrix()
    np.testing.assert_allclose(euler_zyx_to_matrix(e), expected, atol=1e-14)
    np.testing.assert_allclose(matrix_to_euler_zyx(expected), e, atol=1e-10)
    t, e = random_poses(200, seed=4)
    a = inverse_kinematics(t, geometry=G, euler=e).angles
    b = inverse_kinematics(t, Rotation.from_euler("ZYX", e).as_matrix(), G).angles
    np.testing.assert_allclose(a, b, atol=1e-13)


def test_ik_angles_satisfy_the_rod_length_equation():
    t, e = random_poses(2000, seed=5)
    r = euler_zyx_to_matrix(e)
    ik = inverse_kinematics(t, r, G)
    ok = ik.reachable
    assert ok.sum() > 500
    tips = G.horn_tips(ik.angles[ok])
    anchors = t[ok, None, :] + G.platform_anchors @ np.swapaxes(r[ok], -1, -2)
    np.testing.assert_allclose(np.linalg.norm(anchors - tips, axis=-1), G.rod_length, atol=1e-12)


def test_ik_equals_the_paper_arcsine_form():
    t, e = random_poses(3000, seed=6, xy=0.03, z=0.04, angle=0.6)
    r = euler_zyx_to_matrix(e)
    ik = inverse_kinematics(t, r, G)
    lv = t[:, None, :] + G.platform_anchors @ np.swapaxes(r, -1, -2) - G.base_anchors
    a = 2 * G.horn_length * lv[..., 2]
    b = 2 * G.horn_length * (np.cos(G.beta) * lv[..., 0] + np.sin(G.beta) * lv[..., 1])
    c = np.sum(lv**2, -1) - (G.rod_length**2 - G.horn_length**2)
    ratio = c / np.sqrt(a**2 + b**2)
    np.testing.assert_allclose(ik.ratio, ratio, rtol=1e-12)
    solvable = np.abs(ratio) <= 1
    assert 0 < solvable.mean() < 1  # the sample covers both cases
    paper = np.arcsin(np.clip(ratio, -1, 1)) - np.arctan2(b, a)  # eq. 5
    wrapped = np.angle(np.exp(1j * paper))
    np.testing.assert_allclose(ik.angles[solvable], wrapped[solvable], atol=1e-12)
    assert np.array_equal(ik.leg_status == LegStatus.NO_SOLUTION, ~solvable)


def test_fk_inverts_ik_on_thousands_of_reachable_poses():
    t, e = random_poses(6000, seed=1)
    r = euler_zyx_to_matrix(e)
    ik = inverse_kinematics(t, r, G)
    ok = ik.reachable
    assert ok.sum() > 2000
    t_fk, r_fk = forward_kinematics(ik.angles[ok], G)
    assert np.max(np.abs(t_fk - t[ok])) < 1e-9
    assert np.max(np.abs(r_fk - r[ok])) < 1e-9


def test_fk_single_pose_shapes_and_guess():
    t = np.array([0.004, -0.003, H0 + 0.01])
    r = euler_zyx_to_matrix([0.1, -0.2, 0.15])
    angles = inverse_kinematics(t, r, G).raise_if_unreachable()
    t_fk, r_fk = forward_kinematics(angles, G, guess=(t + 0.002, np.eye(3)))
    assert t_fk.shape == (3,) and r_fk.shape == (3, 3)
    np.testing.assert_allclose(t_fk, t, atol=1e-12)
    np.testing.assert_allclose(r_fk, r, atol=1e-12)


def test_fk_reports_non_convergence():
    angles = inverse_kinematics([0.01, 0, H0 + 0.01], geometry=G, euler=[0, 0.3, 0]).angles
    with pytest.raises(KinematicsError, match="did not converge"):
        forward_kinematics(angles, G, max_iter=1)
    with pytest.raises(KinematicsError):
        forward_kinematics([0.0, np.nan, 0, 0, 0, 0], G)


def test_ik_is_continuous_along_a_path():
    s = np.linspace(-1.0, 1.0, 4001)
    t = np.stack([0.006 * s, 0.005 * s**2, H0 + 0.01 * np.sin(3 * s)], axis=-1)
    e = np.stack([0.15 * s, 0.2 * np.sin(2 * s), -0.2 * s], axis=-1)
    ik = inverse_kinematics(t, geometry=G, euler=e)
    assert np.all(ik.reachable)
    # steps of 0.5 mm / 0.1 mrad move no servo more than ~1 mrad: no branch jump
    assert np.max(np.abs(np.diff(ik.angles, axis=0))) < 1.5e-3


def test_broadcasting_one_rotation_many_translations():
    t, _ = random_poses(7, seed=2)
    r = euler_zyx_to_matrix([0.0, 0.1, -0.1])
    a = inverse_kinematics(t.reshape(7, 1, 3), r, G).angles
    assert a.shape == (7, 1, 6)
    np.testing.assert_allclose(a[3, 0], inverse_kinematics(t[3], r, G).angles)


def test_unreachable_report_names_every_failing_leg():
    ik = inverse_kinematics([[0.0, 0.0, 0.07], [0.0, 0.0, H0]], geometry=G, euler=[[0.0, 0.6, 0.0], [0.0, 0.0, 0.0]])
    assert ik.reachable.tolist() == [False, True]
    assert np.all(np.isfinite(ik.angles))
    failing = np.flatnonzero(ik.leg_status[0])
    assert len(failing) >= 2
    with pytest.raises(StewartUnreachableError) as info:
        ik.raise_if_unreachable()
    assert isinstance(info.value, UnreachablePoseError)
    assert len(info.value.failures) == len(failing)
    for leg in failing:
        assert f"leg {leg + 1}:" in str(info.value)
    with pytest.raises(StewartUnreachableError):
        goal_ticks(ik, G)


def test_window_and_no_solution_reasons():
    far = inverse_kinematics([0, 0, 0.2], np.eye(3), G)
    assert np.all(far.leg_status == LegStatus.NO_SOLUTION)
    assert np.all(np.abs(far.ratio) > 1) and np.all(np.isfinite(far.angles))
    assert "|C|/sqrt(A²+B²)" in str(pytest.raises(StewartUnreachableError, far.raise_if_unreachable).value)
    # horns almost vertical: reachable by the formula, above the 90° window only on a narrower window
    narrow = StewartGeometry(
        G.base_anchors, G.platform_anchors, G.beta, 0.04, 0.1, servo_max=math.radians(10)
    )
    high = inverse_kinematics([0, 0, H0 + 0.015], np.eye(3), narrow)
    assert np.all(high.leg_status == LegStatus.ABOVE_WINDOW)
    low = inverse_kinematics([0, 0, 0.06], np.eye(3), G)
    assert np.all(low.leg_status == LegStatus.BELOW_WINDOW)
    assert "below the servo window" in str(
        pytest.raises(StewartUnreachableError, low.raise_if_unreachable).value
    )


finite = st.floats(-0.2, 0.2, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def expected_status(ik, g):
    """The leg status from the result's own numbers: the first failing check, in LegStatus order."""
    checks = [
        (np.abs(ik.ratio) > 1, LegStatus.NO_SOLUTION),
        (ik.angles < g.servo_min, LegStatus.BELOW_WINDOW),
        (ik.angles > g.servo_max, LegStatus.ABOVE_WINDOW),
        (ik.horn_misalignment > g.horn_joint_max_misalignment, LegStatus.BALL_JOINT_HORN),
        (ik.platform_misalignment > g.platform_joint_max_misalignment, LegStatus.BALL_JOINT_PLATFORM),
        (ik.rod_clearance < 0, LegStatus.ROD_INTERFERENCE),
        (ik.plate_clearance < 0, LegStatus.PLATFORM_INTERFERENCE),
    ]
    out = np.zeros(ik.leg_status.shape, dtype=np.uint8)
    for failing, status in reversed(checks):
        out[failing] = status
    return out


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, st.floats(-0.05, 0.25)), st.tuples(angle, angle, angle))
def test_no_nan_ever_escapes_and_reachable_is_consistent(t, e):
    ik = inverse_kinematics(np.array(t), geometry=G, euler=np.array(e))
    assert np.all(np.isfinite(ik.angles)) and np.all(np.isfinite(ik.ratio) | np.isinf(ik.ratio))
    assert np.all(np.isfinite(ik.horn_misalignment)) and np.all(np.isfinite(ik.platform_misalignment))
    assert not np.any(np.isnan(ik.rod_clearance)) and not np.any(np.isnan(ik.plate_clearance))
    np.testing.assert_array_equal(ik.leg_status, expected_status(ik, G))
    assert bool(ik.reachable) == bool(np.all(ik.leg_status == LegStatus.OK))
    if ik.reachable:
        ticks = goal_ticks(ik, G)
        assert ticks.dtype == np.int64
        assert np.all((ticks >= G.servos.tick_min) & (ticks <= G.servos.tick_max))
    else:
        with pytest.raises(StewartUnreachableError) as info:
            goal_ticks(ik, G)
        assert len(info.value.failures) == np.count_nonzero(ik.leg_status)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=6, max_size=6))
def test_servo_ticks_never_wrap_or_clamp(angles):
    a = np.array(angles)
    try:
        ticks = G.servos.to_ticks(a)
    except StewartUnreachableError as e:
        ok = np.isfinite(a) & (a >= G.servo_min - 1e-3) & (a <= G.servo_max + 1e-3)
        assert {f.leg - 1 for f in e.failures} >= set(np.flatnonzero(~ok).tolist())
    else:
        np.testing.assert_allclose(G.servos.to_angles(ticks), a, atol=math.pi / 4096)


def test_non_finite_or_bad_rotation_input_raises():
    with pytest.raises(KinematicsError):
        inverse_kinematics([0, 0, np.nan], np.eye(3), G)
    with pytest.raises(KinematicsError):
        inverse_kinematics([0, 0, H0], np.eye(3) * 1.1, G)
    with pytest.raises(KinematicsError):
        inverse_kinematics([0, 0, H0], geometry=G, euler=[0, np.inf, 0])
    with pytest.raises(KinematicsError):
        inverse_kinematics([0, 0, H0], geometry=G)


def test_servo_mapping_direction_zero_and_round_trip():
    s = G.servos
    assert s.direction.tolist() == [1, -1, 1, -1, 1, -1]
    ticks = s.to_ticks(np.full(6, math.pi / 4))  # 45° = 512 ticks
    assert ticks.tolist() == [2560, 1536, 2560, 1536, 2560, 1536]
    np.testing.assert_allclose(s.to_angles(ticks), math.pi / 4)
    assert s.to_ticks(np.radians([90, -50, 0, 0, 0, 0])).tolist()[:2] == [3072, 2048 + 569]
    zeros = [1000, 1100, 1200, 1300, 1400, 1500]
    custom = ServoCalibration.for_window(-0.5, 0.5, direction=[1] * 6, zero_ticks=zeros)
    assert custom.to_ticks(np.zeros(6)).tolist() == zeros


def test_out_of_window_goals_list_every_failing_leg():
    a = np.radians([95.0, 0.0, -60.0, 0.0, 2 * 180.0 + 10.0, 0.0])  # 370° must not wrap to 10°
    with pytest.raises(StewartUnreachableError) as info:
        G.servos.to_ticks(a)
    assert [f.leg for f in info.value.failures] == [1, 3, 5]
    assert [f.status for f in info.value.failures] == [
        LegStatus.ABOVE_WINDOW,
        LegStatus.BELOW_WINDOW,
        LegStatus.ABOVE_WINDOW,
    ]
    with pytest.raises(StewartUnreachableError, match="leg 2"):
        G.servos.to_ticks([0, np.nan, 0, 0, 0, 0])
    with pytest.raises(KinematicsError):
        ServoCalibration([1] * 6, [2048] * 6, [0] * 6, [4096] * 6)


def test_workspace_of_the_paper_validation_box():
    box = PoseBox.paper_validation(G)
    assert box.center[2] == H0 and box.half_width == (0.0, 0.0, 0.02, 0.0, 0.4, 0.4)
    rep = workspace(G, n=20_000, seed=0)
    shares = (
        rep.reachable_fraction,
        rep.no_solution_fraction,
        rep.window_fraction,
        rep.ball_joint_horn_fraction,
        rep.ball_joint_platform_fraction,
        rep.rod_interference_fraction,
        rep.platform_interference_fraction,
    )
    assert sum(shares) == pytest.approx(1.0)
    assert 0.6 < rep.reachable_fraction < 0.85
    assert 0.0 < rep.ball_joint_platform_fraction < 0.02  # the rod ends cost little of the paper's box
    assert workspace(G, n=20_000, seed=0) == rep
    small = workspace(G, box=PoseBox((0, 0, H0, 0, 0, 0), (0.005, 0.005, 0.005, 0.05, 0.05, 0.05)), n=2000)
    assert small.reachable_fraction == 1.0


def test_geometry_from_toml_matches_published():
    g = StewartGeometry.from_toml(DATA / "rig_stewart.toml")
    np.testing.assert_allclose(g.base_anchors, G.base_anchors, atol=1e-10)
    np.testing.assert_allclose(g.platform_anchors, G.platform_anchors, atol=1e-10)
    assert g.neutral_height == pytest.approx(H0, abs=1e-9)
    assert g.servos.tick_max.tolist() == G.servos.tick_max.tolist()
    empty = StewartGeometry.from_mapping({"stewart": {}})
    np.testing.assert_array_equal(empty.base_anchors, G.base_anchors)
    param = StewartGeometry.from_mapping(
        {
            "stewart": {
                "base_radius_m": 0.065,
                "platform_radius_m": 0.06,
                "theta_b_deg": 20,
                "theta_p_deg": 12,
                "rod_length_m": 0.11,
                "servos": {"zero_ticks": 2000},
            }
        }
    )
    assert param.rod_length == 0.11 and param.servos.zero_ticks.tolist() == [2000] * 6
    fixed = StewartGeometry.from_mapping({"stewart": {"neutral_height_m": 0.09}})
    assert fixed.neutral_height == 0.09
    assert inverse_kinematics([0, 0, param.neutral_height], np.eye(3), param).reachable


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"horn_length_m": "abc"}, "stewart.horn_length_m: expected a finite number, got 'abc'"),
        ({"horn_length_m": True}, "stewart.horn_length_m: expected a finite number"),
        ({"neutral_height_m": math.nan}, "stewart.neutral_height_m: expected a finite number"),
        ({"horn_lenght_m": 0.04}, "stewart.horn_lenght_m: unknown option"),
        (
            {"beta_deg": [0] * 5, "base_anchors_m": [[0, 0, 0]] * 6, "platform_anchors_m": [[0, 0, 0]] * 6},
            "stewart.beta_deg: expected 6 values, got 5",
        ),
        (
            {"base_anchors_m": [[0, 0]] * 6, "platform_anchors_m": [[0, 0, 0]] * 6, "beta_deg": [0] * 6},
            "stewart.base_anchors_m[0]: expected 3 values, got 2",
        ),
        (
            {"base_anchors_m": [[0, 0, "a"]] * 6, "platform_anchors_m": [[0, 0, 0]] * 6, "beta_deg": [0] * 6},
            "stewart.base_anchors_m[0][2]: expected a finite number, got 'a'",
        ),
        (
            {"base_anchors_m": 0.1, "platform_anchors_m": [[0, 0, 0]] * 6, "beta_deg": [0] * 6},
            "stewart.base_anchors_m: expected a list",
        ),
        ({"base_anchors_m": [[0, 0, 0]] * 6}, "stewart.platform_anchors_m: required together with base_anchors_m"),
        ({"base_radius_m": 0.06}, "stewart.platform_radius_m: required"),
        (
            {"base_radius_m": 0.06, "platform_radius_m": 0.06, "theta_b_rad": 0.3},
            "stewart.theta_p_deg: required together with base_radius_m, platform_radius_m, theta_b_rad",
        ),
        ({"platform_anchor_z_m": 0.003}, "stewart.platform_anchor_z_m: only used with base_radius_m"),
        ({"servo_min_deg": -50.0, "servo_min_rad": -0.8}, "stewart.servo_min_rad: give servo_min_deg or"),
        (
            {
                "base_anchors_m": [[0, 0, 0]] * 6,
                "platform_anchors_m": [[0, 0, 0]] * 6,
                "beta_deg": [0] * 6,
                "beta_rad": [0] * 6,
            },
            "stewart.beta_rad: give beta_deg or beta_rad, not both",
        ),
        (
            {
                "base_radius_m": 0.06,
                "platform_radius_m": 0.06,
                "theta_b_deg": 1,
                "theta_p_deg": 1,
                "beta_deg": [0] * 6,
            },
            "not both",
        ),
        ({"servos": {"direction": [1, 2, 1, 1, 1, 1]}}, "stewart.servos.direction: expected +1 or -1"),
        ({"servos": {"direction": "up"}}, "stewart.servos.direction: expected"),
        ({"servos": {"tick_min": [1000] * 5}}, "stewart.servos.tick_min: expected"),
        ({"servos": {"zero_ticks": 5000}}, "stewart.servos.zero_ticks: expected ticks in 0..4095"),
        ({"servos": {"zero_ticks": 4000}}, "stewart.servos.zero_ticks: the servo window does not fit"),
        ({"servos": {"tick_max": 5000}}, "stewart.servos.tick_max"),
        ({"servos": {"offset": 1}}, "stewart.servos.offset: unknown option"),
        ({"servos": 3}, "stewart.servos: expected a table"),
        ({"rod_length_m": 0.01}, "impossible geometry"),
        (
            {"horn_joint_max_misalignment_deg": 0.0},
            "stewart.horn_joint_max_misalignment_deg: expected 0 < angle <= 90 (degrees), got 0.0",
        ),
        ({"platform_joint_max_misalignment_deg": 95}, "platform_joint_max_misalignment_deg: expected 0 < angle"),
        ({"platform_joint_max_misalignment_rad": 2.0}, "platform_joint_max_misalignment_rad: expected 0 < angle"),
        ({"horn_joint_max_misalignment_deg": "wide"}, "stewart.horn_joint_max_misalignment_deg: expected a finite"),
        (
            {"horn_joint_max_misalignment_deg": 30, "horn_joint_max_misalignment_rad": 0.5},
            "stewart.horn_joint_max_misalignment_rad: give horn_joint_max_misalignment_deg or",
        ),
        ({"rod_radius_m": -0.001}, "stewart.rod_radius_m: expected a radius >= 0 m, got -0.001"),
        ({"platform_plate_radius_m": -1}, "stewart.platform_plate_radius_m: expected a radius >= 0 m"),
        ({"platform_joint_axes": [[0, 1, 0]] * 5}, "stewart.platform_joint_axes: expected 6 values, got 5"),
        (
            {"platform_joint_axes": [[0, 1, 0]] * 5 + [[0, 0, 0]]},
            "stewart.platform_joint_axes[5]: expected a non-zero direction, got [0.0, 0.0, 0.0]",
        ),
        ({"rod_radius_mm": 2}, "stewart.rod_radius_mm: unknown option"),
    ],
)
def test_bad_config_names_the_key_path(table, message):
    with pytest.raises(ConfigError) as info:
        StewartGeometry.from_mapping({"stewart": table})
    assert message in str(info.value)


def test_bad_toml_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        StewartGeometry.from_toml(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[stewart\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        StewartGeometry.from_toml(tmp_path / "bad.toml")
    (tmp_path / "other.toml").write_text("[arm]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"\[stewart\]"):
        StewartGeometry.from_toml(tmp_path / "other.toml")


def assert_bit_identical(a, b):
    """Every array and float of two geometries equal to the bit."""
    for name in ("base_anchors", "platform_anchors", "beta", "platform_joint_axes"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
    for name in (
        "horn_length",
        "rod_length",
        "servo_min",
        "servo_max",
        "neutral_height",
        "horn_joint_max_misalignment",
        "platform_joint_max_misalignment",
        "rod_radius",
        "plate_radius",
    ):
        x, y = getattr(a, name), getattr(b, name)
        assert type(x) is type(y) is float and np.float64(x).tobytes() == np.float64(y).tobytes(), name
    for name in ("direction", "zero_ticks", "tick_min", "tick_max"):
        x, y = getattr(a.servos, name), getattr(b.servos, name)
        assert x.dtype == y.dtype == np.int64 and x.tobytes() == y.tobytes(), name


MODIFIED = StewartGeometry(
    G.base_anchors,
    G.platform_anchors,
    G.beta,
    G.horn_length,
    0.105,  # a longer rod, turnbuckle adjusted
    servo_min=-0.8,  # radians that are no round number of degrees
    servo_max=1.3,
    servos=ServoCalibration([-1, 1, -1, 1, -1, 1], [2040, 2051, 2046, 2049, 2050, 2047], [1200] * 6, [2900] * 6),
    horn_joint_max_misalignment=0.45,  # radians again
    platform_joint_max_misalignment=math.radians(25.0),
    platform_joint_axes=np.array([[0.0, 1.0, 0.2]] * 6),  # any length
    rod_radius=0.003,
    plate_radius=0.05,
)
PARAMETRIC = StewartGeometry.from_parameters(0.065, 0.06, math.radians(20), math.radians(12), 0.04, 0.11)


@pytest.mark.parametrize("g", [G, MODIFIED, PARAMETRIC], ids=["published", "modified", "parametric"])
def test_to_mapping_round_trips_bit_identical(g, tmp_path):
    import tomli_w

    table = g.to_mapping()
    again = StewartGeometry.from_mapping({"stewart": table})
    assert_bit_identical(again, g)
    assert again.to_mapping() == table
    # plain Python values only, through a TOML file and back
    path = tmp_path / "rig.toml"
    path.write_text(tomli_w.dumps({"stewart": table}))
    assert_bit_identical(StewartGeometry.from_toml(path), g)
    explicit = {
        "horn_length_m",
        "rod_length_m",
        "base_anchors_m",
        "platform_anchors_m",
        "neutral_height_m",
        "platform_joint_axes",
        "rod_radius_m",
        "platform_plate_radius_m",
    }
    assert explicit | {"servos"} <= set(table)
    assert set(table["servos"]) == {"direction", "zero_ticks", "tick_min", "tick_max"}
    assert not {"base_radius_m", "platform_radius_m", "theta_b_deg", "theta_p_deg"} & set(table)
    ik = inverse_kinematics(*neutral_pose(g), g)
    np.testing.assert_array_equal(inverse_kinematics(*neutral_pose(again), again).angles, ik.angles)


def test_to_mapping_writes_degrees_where_they_read_back_exactly():
    table = G.to_mapping()
    assert table["beta_deg"] == [180.0, 0.0, 300.0, 120.0, 60.0, 240.0]
    assert (table["servo_min_deg"], table["servo_max_deg"]) == (-50.0, 90.0)
    assert table["rod_length_m"] == 0.1 and table["servos"]["tick_max"] == [3072, 2617, 3072, 2617, 3072, 2617]
    modified = MODIFIED.to_mapping()
    assert (modified["servo_min_rad"], modified["servo_max_rad"]) == (-0.8, 1.3)
    assert "servo_min_deg" not in modified and modified["rod_length_m"] == 0.105
    assert modified["servos"]["direction"] == [-1, 1, -1, 1, -1, 1]
    assert modified["servos"]["zero_ticks"] == [2040, 2051, 2046, 2049, 2050, 2047]
    assert PARAMETRIC.to_mapping()["beta_rad"] == PARAMETRIC.beta.tolist()
    assert (table["horn_joint_max_misalignment_deg"], table["platform_joint_max_misalignment_deg"]) == (30.0, 30.0)
    assert table["rod_radius_m"] == 0.0025 and table["platform_plate_radius_m"] == pytest.approx(0.0569, abs=1e-4)
    assert modified["horn_joint_max_misalignment_rad"] == 0.45
    assert modified["platform_joint_max_misalignment_deg"] == 25.0
    assert modified["platform_joint_axes"] == [[0.0, 1.0, 0.2]] * 6


def test_angles_in_radians_read_like_degrees():
    rad = StewartGeometry.from_mapping(
        {
            "stewart": {
                "base_radius_m": 0.065,
                "platform_radius_m": 0.06,
                "theta_b_rad": math.radians(20),
                "theta_p_deg": 12,
                "servo_max_rad": math.radians(90),
            }
        }
    )
    deg = StewartGeometry.from_mapping(
        {"stewart": {"base_radius_m": 0.065, "platform_radius_m": 0.06, "theta_b_deg": 20, "theta_p_deg": 12}}
    )
    assert_bit_identical(rad, deg)


def test_config_errors_name_the_file_and_key(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('[stewart]\nrod_length_m = "x"\n')
    with pytest.raises(ConfigError, match=r"rig\.toml: stewart\.rod_length_m: expected a finite number, got 'x'$"):
        StewartGeometry.from_toml(path)
    path.write_text("stewart = 3\n")
    with pytest.raises(ConfigError, match=r"rig\.toml: stewart: expected a table"):
        StewartGeometry.from_toml(path)


def test_the_example_rig_config_reads_as_the_published_geometry():
    g = StewartGeometry.from_toml(Path(__file__).parents[1] / "config" / "rig.example.toml")
    np.testing.assert_allclose(g.base_anchors, G.base_anchors, atol=1e-10)
    np.testing.assert_allclose(g.beta, G.beta, atol=1e-12)
    assert g.servos.tick_min.tolist() == G.servos.tick_min.tolist()


def test_every_function_needs_the_geometry():
    with pytest.raises(TypeError, match="needs the geometry"):
        inverse_kinematics([0, 0, H0], np.eye(3))
    with pytest.raises(TypeError, match="needs the geometry"):
        inverse_kinematics([0, 0, H0], euler=[0, 0, 0])
    ik = inverse_kinematics([0, 0, H0], np.eye(3), G)
    for call in (
        lambda: forward_kinematics(np.zeros(6)),
        lambda: neutral_pose(),
        lambda: goal_ticks(ik),
        lambda: PoseBox.paper_validation(),
        lambda: workspace(n=10),
    ):
        with pytest.raises(TypeError):
            call()


# --- physical limits: rod ends, interference, continuity -------------------------------------------------

RELAXED = StewartGeometry(  # the published legs without the rod ends' limits
    G.base_anchors,
    G.platform_anchors,
    G.beta,
    G.horn_length,
    G.rod_length,
    horn_joint_max_misalignment=math.pi / 2,
    platform_joint_max_misalignment=math.pi / 2,
    rod_radius=0.0,
    plate_radius=0.0,
)


def test_published_rod_ends_and_pins():
    assert G.horn_joint_max_misalignment == G.platform_joint_max_misalignment == pytest.approx(math.radians(30))
    # the platform pins default to the servo shafts' direction: every rod end centred in the neutral pose
    np.testing.assert_allclose(G.platform_joint_axes, np.stack([-np.sin(G.beta), np.cos(G.beta), 0 * G.beta], -1))
    ik = inverse_kinematics(*neutral_pose(G), G)
    assert np.all(ik.horn_misalignment < math.radians(1)) and np.all(ik.platform_misalignment < math.radians(1))
    assert np.all(ik.rod_clearance == EXACT_BELOW) and np.all(ik.touching_rod == 0)
    assert np.all(ik.plate_clearance > 0.003)


def test_the_flipped_branch_at_106_degrees_is_refused_by_the_ball_joints():
    """A 1.85 rad tilt about x solves inside the servo window, but on a branch no rod end allows."""
    t, r = [0.0, 0.0, H0], euler_zyx_to_matrix([0.0, 0.0, 1.85])
    assert inverse_kinematics(t, r, RELAXED).reachable  # what the IK alone reported
    ik = inverse_kinematics(t, r, G)
    assert not ik.reachable
    assert ik.leg_status[:2].tolist() == [LegStatus.BALL_JOINT_HORN] * 2
    assert ik.horn_misalignment[0] == pytest.approx(math.radians(51.7), abs=math.radians(0.1))
    with pytest.raises(StewartUnreachableError) as info:
        ik.raise_if_unreachable()
    assert "leg 1: horn ball joint at 51.7° > 30° limit" in str(info.value)
    assert [f.status for f in info.value.failures][:2] == [LegStatus.BALL_JOINT_HORN] * 2


@pytest.mark.parametrize("tilt", [0.0, 0.05, 0.1, 0.2, -0.2])
def test_the_neutral_pose_and_small_tilts_stay_reachable(tilt):
    for euler in ([0.0, tilt, 0.0], [0.0, 0.0, tilt], [tilt, tilt / 2, -tilt / 2]):
        assert inverse_kinematics([0.0, 0.0, H0], geometry=G, euler=euler).reachable, euler


def test_a_platform_end_tilted_past_its_rod_end_is_refused():
    limited = StewartGeometry(
        G.base_anchors, G.platform_anchors, G.beta, 0.04, 0.1, platform_joint_max_misalignment=math.radians(10)
    )
    ik = inverse_kinematics([0.0, 0.0, H0], geometry=limited, euler=[0.0, 0.0, 0.3])
    assert LegStatus.BALL_JOINT_PLATFORM in ik.leg_status.tolist()
    message = str(pytest.raises(StewartUnreachableError, ik.raise_if_unreachable).value)
    assert "platform ball joint at" in message and "> 10° limit" in message


def test_crossing_rods_are_refused_as_interference():
    """Legs 1 and 2 with their platform anchors swapped: the two rods cross in the neutral pose."""
    swapped = G.platform_anchors[[1, 0, 2, 3, 4, 5]]
    crossed = StewartGeometry(G.base_anchors, swapped, G.beta, G.horn_length, G.rod_length)
    ik = inverse_kinematics(*neutral_pose(crossed), crossed)
    assert not ik.reachable
    assert ik.leg_status.tolist() == [LegStatus.ROD_INTERFERENCE] * 2 + [LegStatus.OK] * 4
    assert ik.touching_rod.tolist()[:2] == [2, 1]
    assert ik.rod_clearance[0] == pytest.approx(-2 * crossed.rod_radius, abs=1e-4)  # the axes meet
    message = str(pytest.raises(StewartUnreachableError, ik.raise_if_unreachable).value)
    assert "leg 1: rod touches rod 2, axes 0.00 mm apart < 5 mm rod diameter" in message


def test_rods_through_the_platform_plate_are_refused():
    wide = StewartGeometry(G.base_anchors, G.platform_anchors, G.beta, 0.04, 0.1, plate_radius=0.07)
    ik = inverse_kinematics(*neutral_pose(wide), wide)
    assert ik.leg_status.tolist() == [LegStatus.PLATFORM_INTERFERENCE] * 6
    with pytest.raises(StewartUnreachableError, match="leg 1: rod touches the platform plate, .* mm overlap"):
        ik.raise_if_unreachable()
    # the published plate stops short of the anchors' rod-end eyes
    assert G.plate_radius == pytest.approx(math.hypot(7.5, 62.96) * 1e-3 - 0.0065)


THICK_RODS = StewartGeometry(G.base_anchors, G.platform_anchors, G.beta, 0.04, 0.1, rod_radius=0.006)


@pytest.mark.parametrize("g", [G, THICK_RODS], ids=["published", "thick-rods"])
def test_rod_clearance_is_the_exact_segment_distance(g):
    """Against every pair measured directly: exact below the cap, the cap above it."""
    t, e = random_poses(4000, seed=8, xy=0.03, z=0.03, angle=0.9)
    ik = inverse_kinematics(t, geometry=g, euler=e)
    r = euler_zyx_to_matrix(e)
    tips = g.horn_tips(ik.angles)
    rods = t[:, None, :] + G.platform_anchors @ np.swapaxes(r, -1, -2) - tips
    valid = (ik.leg_status != LegStatus.NO_SOLUTION) & (ik.angles >= g.servo_min) & (ik.angles <= g.servo_max)
    gap = np.full((len(t), 6), np.inf)
    for i, j in itertools.combinations(range(6), 2):
        d = segment_distance(tuple(tips[:, i].T), tuple(rods[:, i].T), tuple(tips[:, j].T), tuple(rods[:, j].T))[0]
        d = np.where(valid[:, i] & valid[:, j], d - 2 * g.rod_radius, np.inf)
        gap[:, i], gap[:, j] = np.minimum(gap[:, i], d), np.minimum(gap[:, j], d)
    assert np.any(gap < 0)
    np.testing.assert_allclose(ik.rod_clearance, np.minimum(gap, EXACT_BELOW), atol=1e-12)


def test_plate_clearance_never_overstates_the_distance():
    t, e = random_poses(3000, seed=9, xy=0.03, z=0.03, angle=0.9)
    ik = inverse_kinematics(t, geometry=G, euler=e)
    r = euler_zyx_to_matrix(e)
    tips = np.einsum("nji,nkj->nki", r, G.horn_tips(ik.angles) - t[:, None, :])  # platform frame
    s = np.linspace(0.0, 1.0, 801)[:, None]
    true = np.empty((len(t), 6))
    for leg in range(6):
        q = tips[:, leg, None, :] + s * (G.platform_anchors[leg] - tips[:, leg, None, :])
        outside = np.maximum(np.hypot(q[..., 0], q[..., 1]) - G.plate_radius, 0.0)
        true[:, leg] = np.hypot(outside, q[..., 2]).min(axis=-1) - G.rod_radius
    valid = ik.leg_status != LegStatus.NO_SOLUTION
    assert np.all(ik.plate_clearance[valid] <= true[valid] + 1e-9)
    assert np.any(true[valid] < 0) and not np.any((true < 0) & (ik.plate_clearance >= 0) & valid)
    assert np.all(true[ik.reachable] > 0)


def test_a_path_across_the_branch_flip_is_refused():
    start, far = neutral_pose(G), ([0.0, 0.0, H0], euler_zyx_to_matrix([0.0, 0.0, 1.85]))
    # without the rod-end limits the far pose itself passes, but not the way there
    for g in (G, RELAXED):
        path = path_reachable(start, far, g)
        assert not path.reachable
        assert 0 < path.first_failure < len(path.translations) - 1
        assert path.first_failure == pytest.approx(0.45 / 1.85 * (len(path.translations) - 1), abs=4)
        assert "below the servo window" in path.reason or "no solution" in path.reason
        with pytest.raises(StewartUnreachableError, match=f"at step {path.first_failure} of"):
            path.raise_if_unreachable()
    np.testing.assert_allclose(path.rotations[-1], far[1], atol=1e-12)
    assert np.max(np.linalg.norm(np.diff(path.translations, axis=0), axis=-1)) <= 1e-3


def test_a_path_between_nearby_poses_passes_from_servo_angles_or_a_pose():
    a = (np.array([0.002, -0.001, H0 + 0.003]), euler_zyx_to_matrix([0.05, 0.1, -0.05]))
    b = (np.array([-0.004, 0.003, H0 - 0.006]), euler_zyx_to_matrix([-0.1, -0.15, 0.12]))
    path = path_reachable(a, b, G)
    assert path.reachable and path.first_failure is None and path.reason == ""
    turn = np.arccos((np.trace(a[1].T @ b[1]) - 1) / 2)
    steps = max(math.ceil(np.linalg.norm(b[0] - a[0]) / 1e-3), math.ceil(turn / 0.01))
    assert len(path.translations) == steps + 1
    angles = path.raise_if_unreachable()
    assert angles.shape == (steps + 1, 6)
    assert np.max(np.abs(np.diff(angles, axis=0))) < 0.05
    from_angles = path_reachable(inverse_kinematics(*a, G).angles, b, G, step_rad=0.005)
    assert from_angles.reachable and len(from_angles.translations) == math.ceil(turn / 0.005) + 1
    np.testing.assert_allclose(from_angles.translations[0], a[0], atol=1e-9)


def test_a_fast_but_continuous_servo_move_is_not_a_branch_jump():
    """Every step moves the servos more than the limit, but halving the step halves the move."""
    a = (np.array([0.0, 0.0, H0]), np.eye(3))
    b = (np.array([0.0, 0.0, H0 + 0.004]), euler_zyx_to_matrix([0.0, 0.05, 0.0]))
    path = path_reachable(a, b, G, max_servo_step_rad=1e-4)
    assert path.reachable
    assert np.max(np.abs(np.diff(path.angles, axis=0))) > 1e-4


def test_a_path_from_servo_angles_on_another_branch_is_refused():
    """The neutral pose with leg 1's horn on the rod equation's other solution (pointing back, −176°)."""
    ik = inverse_kinematics(*neutral_pose(G), G)
    lv = G.platform_anchors + (0, 0, H0) - G.base_anchors
    a = 2 * G.horn_length * lv[:, 2]
    b = 2 * G.horn_length * (np.cos(G.beta) * lv[:, 0] + np.sin(G.beta) * lv[:, 1])
    c = np.sum(lv**2, -1) - (G.rod_length**2 - G.horn_length**2)
    other = np.pi - np.arcsin(c / np.hypot(a, b)) - np.arctan2(b, a)  # eq. 5's second root
    angles = ik.angles.copy()
    angles[0] = np.angle(np.exp(1j * other[0]))
    assert abs(angles[0]) > 1.0
    t, r = forward_kinematics(angles, G, guess=neutral_pose(G))
    np.testing.assert_allclose(inverse_kinematics(t, r, G).angles[1:], angles[1:], atol=1e-6)
    path = path_reachable(angles, neutral_pose(G), G)
    assert not path.reachable and path.first_failure == 0
    assert "on another IK branch (leg 1 is 176.19° from the IK of their pose)" in path.reason


def test_path_arguments_are_checked():
    with pytest.raises(KinematicsError, match="servo angles"):
        path_reachable(np.zeros(5), neutral_pose(G), G)
    with pytest.raises(KinematicsError, match="must be positive"):
        path_reachable(neutral_pose(G), neutral_pose(G), G, step_m=0.0)
    one = path_reachable(neutral_pose(G), neutral_pose(G), G)
    assert one.reachable and len(one.translations) == 2


def test_pose_error_metrics():
    a = np.zeros((4, 3))
    b = np.array([[0.003, 0, 0], [0, 0.004, 0], [0, 0, 0], [0, 0, 0.001]])
    assert position_rmse(a, b) == pytest.approx(math.sqrt((9 + 16 + 1) / 4) * 1e-3)
    q = Rotation.from_euler("ZYX", [[0.3, 0.1, -0.2]]).as_quat()
    assert quaternion_error(q, -q)[0] == pytest.approx(0.0, abs=1e-7)
    r1 = np.eye(3)[None]
    r2 = rotvec_to_matrix([[0.0, 0.0, 0.2]])
    assert rotation_error(r1, r2)[0] == pytest.approx(0.1)  # arccos(|q1·q2|) is half the angle
    stats = pose_error_stats(b, np.repeat(r2, 4, 0), a, np.repeat(r1, 4, 0))
    assert stats.n == 4 and stats.rotation_mean == pytest.approx(0.1) and stats.rotation_std < 1e-9
    assert stats.position_mean == pytest.approx(2e-3)
    assert stats.position_rmse == pytest.approx(position_rmse(a, b))
