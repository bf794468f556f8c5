"""ToF plane/normal estimation and normal matching against ray-cast analytic planes."""

import math

import numpy as np
import pytest

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import Pose, euler_zyx_to_matrix
from prospect_flow.kinematics.stewart import StewartGeometry, inverse_kinematics
from prospect_flow.kinematics.tof import (
    EstimateReason,
    SurfaceEstimateError,
    ToFLayout,
    VL53L4CDStatus,
    estimate_surface,
    match_surface,
)

LAYOUT = ToFLayout.prospect()
STEWART = StewartGeometry.prospect()
H0 = STEWART.neutral_height


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ray_cast(pose, normal, point):
    """Ranges of the three sensor axes of a platform at ``pose`` onto the plane n·(x - point) = 0."""
    origins = pose.apply(LAYOUT.positions)
    axis = pose.rotation @ LAYOUT.axis
    return (normal @ point - origins @ normal) / (axis @ normal)


def test_layout_is_the_published_one():
    np.testing.assert_allclose(LAYOUT.positions[:, :2] * 1e3, [[0, -22], [20, 10], [-18, 14]])
    assert VL53L4CDStatus.VALID == 0
    assert (LAYOUT.min_range, LAYOUT.max_range) == (0.001, 1.3)


def test_normal_on_tilted_planes_is_exact_noise_free():
    rng = np.random.default_rng(7)
    n = 500
    tilt = rng.uniform(0, math.radians(35), n)
    azimuth = rng.uniform(-math.pi, math.pi, n)
    normal = -np.stack([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)], -1)
    dist = rng.uniform(0.025, 0.04, n)
    point = dist[:, None] * LAYOUT.axis  # the plane crosses the probe axis at dist
    origins = LAYOUT.positions
    ranges = (np.sum(normal * point, -1)[:, None] - normal @ origins.T) / (normal @ LAYOUT.axis)[:, None]
    est = estimate_surface(ranges)
    assert np.all(est.ok)
    err = np.degrees(np.arccos(np.clip(np.sum(est.normal * normal, -1), -1, 1)))
    assert err.max() < 0.5
    np.testing.assert_allclose(est.normal, normal, atol=1e-12)
    np.testing.assert_allclose(est.distance, dist, atol=1e-12)
    np.testing.assert_allclose(est.tilt, tilt, atol=1e-7)


def test_small_noise_gives_a_small_normal_error():
    rng = np.random.default_rng(8)
    ranges = 0.03 + rng.normal(0, 0.0002, (200, 3))  # 0.2 mm noise on a level plane
    est = estimate_surface(ranges)
    assert np.all(est.ok)
    assert np.degrees(est.tilt).max() < 2.0


@pytest.mark.parametrize(
    ("ranges", "status", "reason", "bad"),
    [
        ([0.03, 0.03, 0.03], [0, 2, 0], EstimateReason.SENSOR_STATUS, [False, True, False]),
        ([0.03, 0.03, 0.03], [0, 0, 255], EstimateReason.SENSOR_STATUS, [False, False, True]),
        ([np.nan, 0.03, 0.03], None, EstimateReason.NOT_FINITE, [True, False, False]),
        ([0.03, np.inf, 0.03], None, EstimateReason.NOT_FINITE, [False, True, False]),
        ([0.0005, 0.03, 0.03], None, EstimateReason.OUT_OF_RANGE, [True, False, False]),
        ([0.03, 0.03, 1.5], None, EstimateReason.OUT_OF_RANGE, [False, False, True]),
        ([0.03, 0.07, 0.03], None, EstimateReason.TOO_FAR_FOR_NORMAL, [False, True, False]),
        ([0.001, 0.059, 0.001], None, EstimateReason.TOO_STEEP, [False, False, False]),
    ],
)
def test_invalid_readings_give_no_estimate(ranges, status, reason, bad):
    est = estimate_surface(ranges, status=status)
    assert not est.ok
    assert est.reason == reason
    assert est.bad_sensors.tolist() == bad
    assert np.all(np.isnan(est.normal)) and np.isnan(est.distance)
    with pytest.raises(SurfaceEstimateError, match=reason.name.lower()):
        est.require()
    pose = Pose([0, 0, H0], np.eye(3))
    with pytest.raises(SurfaceEstimateError):
        match_surface(pose, ranges, 0.03, status=status)


def test_batched_estimates_keep_good_sets():
    ranges = np.array([[[0.03, 0.03, 0.03], [0.03, np.nan, 0.03]], [[0.02, 0.025, 0.03], [0.04, 0.04, 0.04]]])
    status = np.zeros((2, 2, 3), dtype=int)
    status[1, 1, 0] = VL53L4CDStatus.SIGMA_ABOVE_THRESHOLD
    est = estimate_surface(ranges, status=status)
    assert est.ok.tolist() == [[True, False], [True, False]]
    assert est.normal.shape == (2, 2, 3) and est.points.shape == (2, 2, 3, 3)
    assert est.distance[0, 0] == pytest.approx(0.03)
    assert np.isnan(est.points[0, 1, 1]).all() and np.isfinite(est.points[0, 1, 0]).all()


def surface_case(seed):
    rng = np.random.default_rng(seed)
    normal = unit(np.r_[rng.uniform(-0.35, 0.35, 2), -1.0])  # faces the platform, tilted up to ~26°
    point = np.array([rng.uniform(-0.005, 0.005), rng.uniform(-0.005, 0.005), H0 + rng.uniform(0.025, 0.04)])
    start = Pose([0.002, -0.001, H0], euler_zyx_to_matrix([0.05, -0.03, 0.04]))
    return normal, point, start


@pytest.mark.parametrize("seed", range(5))
def test_match_surface_converges_on_a_tilted_plane(seed):
    normal, point, pose = surface_case(seed)
    target = 0.03
    for _ in range(3):
        pose = match_surface(pose, ray_cast(pose, normal, point), target)
    axis = pose.rotation @ LAYOUT.axis
    np.testing.assert_allclose(axis, -normal, atol=1e-12)
    tip = pose.apply(LAYOUT.fiber_tip)
    assert normal @ (tip - point) == pytest.approx(target, abs=1e-12)
    est = estimate_surface(ray_cast(pose, normal, point))
    assert est.distance == pytest.approx(target, abs=1e-12) and est.tilt < 1e-8
    # the result is a pose the platform can actually take
    assert inverse_kinematics(pose.translation, pose.rotation, STEWART).reachable


def test_match_surface_with_partial_gain_converges_monotonically():
    normal, point, pose = surface_case(11)
    errors = []
    for _ in range(25):
        pose = match_surface(pose, ray_cast(pose, normal, point), 0.03, gain=0.5)
        axis = pose.rotation @ LAYOUT.axis
        tip = pose.apply(LAYOUT.fiber_tip)
        errors.append(math.acos(min(1.0, -axis @ normal)) + abs(normal @ (tip - point) - 0.03) / 0.03)
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False) if a > 1e-12)
    assert errors[-1] < 1e-6


def test_match_surface_keeps_the_aimed_spot():
    normal, point, pose = surface_case(3)
    axis = pose.rotation @ LAYOUT.axis
    tip = pose.apply(LAYOUT.fiber_tip)
    spot = tip + axis * ((normal @ (point - tip)) / (normal @ axis))
    new = match_surface(pose, ray_cast(pose, normal, point), 0.025)
    np.testing.assert_allclose(new.apply(LAYOUT.fiber_tip), spot + 0.025 * normal, atol=1e-12)


def test_match_surface_rejects_bad_options():
    pose = Pose([0, 0, H0], np.eye(3))
    with pytest.raises(KinematicsError):
        match_surface(pose, [0.03] * 3, -0.01)
    with pytest.raises(KinematicsError):
        match_surface(pose, [0.03] * 3, 0.03, gain=0.0)
    with pytest.raises(KinematicsError):
        match_surface(pose, [[0.03] * 3] * 2, 0.03)
