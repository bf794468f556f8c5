"""Viewpoint planning (Algorithm 1) on a sphere, its ablations and reachability drops."""

from __future__ import annotations

import math
import sys
import types

import numpy as np
import pytest

from prospect_flow.errors import ConfigError, PlanningError
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.planning.viewpoints import (
    DropReason,
    PlanConfig,
    PlanMode,
    plan_viewpoints,
    stewart_reachable,
)

CENTER = np.array([0.10, -0.20, 0.50])
RADIUS = 0.10
D = 0.03  # scan distance
G = StewartGeometry.prospect()


def accept_all(translations, rotations):
    return np.ones(len(translations), dtype=bool)


def tilt_of(rotations):
    return np.arccos(np.clip(rotations[:, 2, 2], -1.0, 1.0))


def max_tilt(limit_rad):
    return lambda translations, rotations: tilt_of(rotations) <= limit_rad


@pytest.fixture(scope="module")
def sphere():
    rng = np.random.default_rng(7)
    d = rng.normal(size=(60_000, 3))
    return CENTER + RADIUS * d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def plan(sphere):
    return plan_viewpoints(sphere, geometry=G, config=PlanConfig(), reachable=accept_all)


def test_normals_point_outward_and_viewpoints_sit_at_scan_distance(plan):
    radial = plan.downsampled - CENTER
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", radial, plan.downsampled_normals)
    assert cos.min() > 0.95  # every normal outward, close to radial
    assert len(plan) == len(plan.downsampled) > 500
    surface = plan.downsampled[plan.indices]
    np.testing.assert_allclose(np.linalg.norm(plan.tips - surface, axis=1), D, rtol=1e-12)
    np.testing.assert_allclose(plan.tips - surface, D * plan.normals, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(plan.tips - CENTER, axis=1), RADIUS + D, atol=2e-3)
    np.testing.assert_allclose(plan.probe_axes, -plan.normals)


def test_arm_points_and_stewart_poses(plan):
    arm_offset = np.array([0.0, 0.0, 0.05])
    np.testing.assert_allclose(plan.arm_positions_m, plan.tips + arm_offset)  # identity camera → base
    np.testing.assert_allclose(
        plan.stewart_offsets_m, np.broadcast_to(-arm_offset, plan.tips.shape), atol=1e-15
    )
    np.testing.assert_allclose(plan.arm_rotations[:, :, 2], np.tile([0, 0, 1.0], (len(plan), 1)))
    rot = plan.stewart_rotations
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    # platform z in the Stewart base (arm frame turned π about x) is the probe's look direction
    flip = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(rot[:, :, 2], plan.probe_axes @ flip, atol=1e-12)
    # tilt of the platform = angle between the normal and up
    np.testing.assert_allclose(tilt_of(rot), np.arccos(np.clip(plan.normals[:, 2], -1, 1)), atol=1e-9)
    top = np.argmax(plan.normals[:, 2])
    np.testing.assert_allclose(rot[top], np.eye(3), atol=0.1)
    np.testing.assert_allclose(plan.stewart_translations_m, np.tile([0, 0, 0.08728], (len(plan), 1)))


def test_full_coverage_matches_brute_force(plan, sphere):
    assert plan.coverage == pytest.approx(plan.covered.mean())
    assert plan.coverage > 0.99
    covered = np.zeros(len(sphere), dtype=bool)
    half = math.asin(0.5)
    depth = plan.cone_depth_m
    assert depth == pytest.approx(D + 0.005)
    for tip, axis in zip(plan.tips[::7], plan.probe_axes[::7], strict=True):
        v = sphere - tip
        h = v @ axis
        covered |= (h >= 0) & (h <= depth) & (h >= np.linalg.norm(v, axis=1) * math.cos(half))
    assert not np.any(covered & ~plan.covered)  # every brute-force hit is in the plan's union
    assert plan.footprint_area_m2 == pytest.approx(math.pi * (D * math.tan(half)) ** 2)


def test_planning_is_deterministic(sphere, plan):
    again = plan_viewpoints(sphere, geometry=G, config=PlanConfig(), reachable=accept_all)
    for name in ("downsampled", "downsampled_normals", "tips", "stewart_rotations", "covered"):
        np.testing.assert_array_equal(getattr(again, name), getattr(plan, name))


def test_camera_to_base_transform_moves_arm_frames(sphere):
    c, s = math.cos(0.3), math.sin(0.3)
    transform = np.array([[c, -s, 0, 0.4], [s, c, 0, -0.1], [0, 0, 1, 0.2], [0, 0, 0, 1.0]])
    moved = plan_viewpoints(sphere, geometry=G, camera_to_base=transform, reachable=accept_all)
    np.testing.assert_allclose(
        moved.arm_positions_m, (moved.tips + [0, 0, 0.05]) @ transform[:3, :3].T + [0.4, -0.1, 0.2]
    )
    np.testing.assert_allclose(moved.arm_rotations[0], transform[:3, :3] @ np.eye(3), atol=1e-12)


def test_three_axis_ablation_points_every_normal_up(sphere, plan):
    gantry = plan_viewpoints(sphere, geometry=G, config=PlanConfig(mode=PlanMode.THREE_AXIS), reachable=accept_all)
    assert gantry.mode is PlanMode.THREE_AXIS
    np.testing.assert_allclose(gantry.normals, np.tile([0, 0, 1.0], (len(gantry), 1)))
    np.testing.assert_allclose(
        gantry.tips - gantry.downsampled[gantry.indices], np.tile([0, 0, D], (len(gantry), 1))
    )
    np.testing.assert_allclose(
        gantry.stewart_rotations, np.broadcast_to(np.eye(3), gantry.stewart_rotations.shape)
    )
    np.testing.assert_allclose(gantry.downsampled_normals, plan.downsampled_normals)


def test_no_rotation_ablation_keeps_positions_but_not_orientation(sphere, plan):
    poor = plan_viewpoints(sphere, geometry=G, config=PlanConfig(mode=PlanMode.NO_ROTATION), reachable=accept_all)
    np.testing.assert_allclose(poor.tips, plan.tips)
    np.testing.assert_allclose(
        poor.stewart_rotations, np.broadcast_to(np.eye(3), poor.stewart_rotations.shape)
    )
    np.testing.assert_allclose(poor.probe_axes, np.tile([0, 0, -1.0], (len(poor), 1)))
    assert poor.coverage < plan.coverage - 0.3  # looking straight down misses the flanks


def test_unreachable_viewpoints_are_dropped_with_a_reason(sphere, plan):
    limit = 0.6
    seen = {}

    def judge(translations, rotations):
        seen["shapes"] = translations.shape, rotations.shape
        return max_tilt(limit)(translations, rotations)

    limited = plan_viewpoints(sphere, geometry=G, reachable=judge)
    n = len(plan.downsampled)
    assert seen["shapes"] == ((n, 3), (n, 3, 3))
    assert 0 < len(limited) < n and len(limited) + len(limited.dropped) == n
    assert tilt_of(limited.stewart_rotations).max() <= limit
    dropped_tilts = tilt_of(plan.stewart_rotations[[d.index for d in limited.dropped]])
    assert dropped_tilts.min() > limit
    assert all(d.reason is DropReason.UNREACHABLE and "tilt" in d.detail for d in limited.dropped)
    assert not set(limited.indices) & {d.index for d in limited.dropped}
    assert limited.coverage < plan.coverage


def test_reachability_misuse_and_total_loss_raise(sphere):
    with pytest.raises(PlanningError, match="bool mask"):
        plan_viewpoints(sphere, geometry=G, reachable=lambda t, r: np.ones(3, dtype=bool))
    with pytest.raises(PlanningError, match="all .* viewpoints were dropped"):
        plan_viewpoints(sphere, geometry=G, reachable=lambda t, r: np.zeros(len(t), dtype=bool))
    with pytest.raises(PlanningError, match="non-empty"):
        plan_viewpoints(np.empty((0, 3)), geometry=G, reachable=accept_all)


def test_default_reachability_calls_stewart_inverse_kinematics(sphere, monkeypatch):
    calls = []

    class FakeIK:
        def __init__(self, rotation):
            self.reachable = tilt_of(rotation) < 0.5

        def failures(self):
            return [
                types.SimpleNamespace(
                    pose=(int(i),), describe=lambda i=i: f"pose ({i},) leg 3: α above the window"
                )
                for i in np.flatnonzero(~self.reachable)
            ]

    def inverse_kinematics(translation, rotation, geometry):
        calls.append((translation.shape, rotation.shape, geometry))
        return FakeIK(rotation)

    fake = types.ModuleType("prospect_flow.kinematics.stewart")
    fake.inverse_kinematics = inverse_kinematics
    monkeypatch.setitem(sys.modules, "prospect_flow.kinematics.stewart", fake)
    planned = plan_viewpoints(sphere, geometry=G)
    assert len(calls) == 1 and calls[0][2] is G  # the planner's geometry, not a default
    assert tilt_of(planned.stewart_rotations).max() < 0.5 and planned.dropped
    assert planned.dropped[0].detail.endswith("rad): leg 3: α above the window")


def test_default_reachability_is_the_inverse_kinematics_of_the_given_geometry(sphere):
    narrow = StewartGeometry(G.base_anchors, G.platform_anchors, G.beta, G.horn_length, G.rod_length,
                             servo_min=math.radians(-20), servo_max=math.radians(20))
    published = plan_viewpoints(sphere, geometry=G)
    limited = plan_viewpoints(sphere, geometry=narrow)
    assert len(limited) < len(published)
    same = plan_viewpoints(sphere, geometry=narrow, reachable=lambda t, r: stewart_reachable(t, r, narrow))
    np.testing.assert_array_equal(same.indices, limited.indices)


def test_plan_config_from_mapping():
    cfg = PlanConfig.from_mapping({"voxel_size_m": 0.05, "mode": "three-axis", "arm_offset_m": [0, 0, 0.06]})
    assert (
        cfg.mode is PlanMode.THREE_AXIS and cfg.arm_offset_m == (0.0, 0.0, 0.06) and cfg.voxel_size_m == 0.05
    )
    with pytest.raises(
        ConfigError, match=r"^plan\.mode: expected one of 'normal', 'three-axis', 'no-rotation'"
    ):
        PlanConfig.from_mapping({"mode": "gantry"})
    with pytest.raises(ConfigError, match=r"^plan\.scan_distance: unknown option"):
        PlanConfig.from_mapping({"scan_distance": 0.03})
    with pytest.raises(ConfigError, match=r"^plan\.scan_distance_m: must be > 0"):
        PlanConfig.from_mapping({"scan_distance_m": 0})
    with pytest.raises(ConfigError, match=r"^plan\.normal_max_nn: expected an integer"):
        PlanConfig.from_mapping({"normal_max_nn": True})


def test_flat_patch_normals_face_up_and_tips_hover_at_scan_distance():
    # on a flat patch the centroid direction is tangent everywhere: orientation falls back to `up`
    i, j = np.meshgrid(np.arange(-100, 101), np.arange(-100, 101), indexing="ij")
    patch = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * 1e-3
    flat = plan_viewpoints(patch, geometry=G, reachable=accept_all)
    np.testing.assert_allclose(
        flat.downsampled_normals, np.tile([0, 0, 1.0], (len(flat.downsampled), 1)), atol=1e-9
    )
    np.testing.assert_allclose(flat.tips[:, 2], D, atol=1e-9)
    np.testing.assert_allclose(
        flat.stewart_rotations, np.broadcast_to(np.eye(3), flat.stewart_rotations.shape), atol=1e-9
    )
    assert flat.coverage == 1.0
