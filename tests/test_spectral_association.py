"""Acceptance-cone association: paper method vs the fast exact cone."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prospect_flow.spectral import association
from prospect_flow.spectral.association import (
    ConeAssociator,
    cone_depth,
    delaunay_reference,
    footprint_area,
    half_angle,
)

NA = 0.5


def brute_cone(points, tip, axis, depth, na=NA):
    """Independent exact cone test, point by point in numpy."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    v = points - tip
    h = v @ axis
    angle = np.arccos(np.clip(h / np.maximum(np.linalg.norm(v, axis=1), 1e-300), -1, 1))
    return np.flatnonzero((h >= 0) & (h <= depth) & (angle <= math.asin(na) + 1e-12))


def jaccard(a, b):
    union = np.union1d(a, b).size
    return 1.0 if union == 0 else np.intersect1d(a, b).size / union


def tilted(axis_down_tilt_rad, azimuth_rad):
    return np.array(
        [
            math.sin(axis_down_tilt_rad) * math.cos(azimuth_rad),
            math.sin(axis_down_tilt_rad) * math.sin(azimuth_rad),
            -math.cos(axis_down_tilt_rad),
        ]
    )


@pytest.fixture(scope="module")
def wavy_surface():
    """200k points on a 10 cm × 10 cm wavy patch (~20 points/mm²)."""
    rng = np.random.default_rng(11)
    xy = rng.uniform(-0.05, 0.05, (200_000, 2))
    z = 0.004 * np.sin(60 * xy[:, 0]) * np.cos(45 * xy[:, 1])
    return np.column_stack([xy, z])


def test_flat_grid_matches_hand_count():
    # 1 mm grid on z = 0; tip 20 mm above, looking down: footprint radius 20·tan(30°) = 11.547 mm,
    # so the points inside are the lattice points with i² + j² ≤ 133 (none on the boundary)
    i, j = np.meshgrid(np.arange(-30, 31), np.arange(-30, 31), indexing="ij")
    points = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * 1e-3
    expected = sum(1 for a in range(-30, 31) for b in range(-30, 31) if a * a + b * b <= 133)
    assert expected == 421
    fast = ConeAssociator(points, na=NA).query([0, 0, 0.020], [0, 0, -1], 0.021)
    assert fast.size == expected
    np.testing.assert_array_equal(fast, np.flatnonzero(i.ravel() ** 2 + j.ravel() ** 2 <= 133))
    # the cone stops at depth: a 19 mm cone does not reach the plane
    assert ConeAssociator(points, na=NA).query([0, 0, 0.020], [0, 0, -1], 0.019).size == 0
    # the paper's ρ-gon is inscribed in the circle: never more points, and close
    ref = delaunay_reference(points, [0, 0, 0.020], [0, 0, -1], 0.021, na=NA, rho=64)
    assert set(ref) <= set(fast) and ref.size >= expected - 8


@pytest.mark.parametrize("rho", [32, 64])
def test_reference_and_fast_agree_on_random_oblique_probes(wavy_surface, rho):
    assoc = ConeAssociator(wavy_surface, na=NA)
    rng = np.random.default_rng(rho)
    for _ in range(6):
        target = np.append(rng.uniform(-0.03, 0.03, 2), 0.0)
        axis = tilted(rng.uniform(0.0, 0.7), rng.uniform(0, 2 * math.pi))  # up to 40° oblique
        tip = target - 0.02 * axis
        fast = assoc.query(tip, axis, 0.025)
        ref = delaunay_reference(wavy_surface, tip, axis, 0.025, na=NA, rho=rho)
        assert fast.size > 3000
        assert jaccard(fast, ref) >= 0.99
        np.testing.assert_array_equal(fast, brute_cone(wavy_surface, tip, axis, 0.025))


def test_query_many_equals_single_queries_and_handles_mixed_depths(wavy_surface):
    assoc = ConeAssociator(wavy_surface, na=NA)
    rng = np.random.default_rng(3)
    n = 40
    targets = np.column_stack([rng.uniform(-0.06, 0.06, (n, 2)), np.zeros(n)])  # some off the patch
    axes = np.array([tilted(rng.uniform(0, 1.2), rng.uniform(0, 6.3)) for _ in range(n)])
    depths = rng.choice([0.004, 0.012, 0.03], n)  # several grid levels in one batch
    tips = targets - 0.8 * depths[:, None] * axes
    many = assoc.query_many(tips, axes, depths)
    assert len(many) == n
    for k in range(n):
        assert many[k].dtype == np.int64
        assert np.all(np.diff(many[k]) > 0)
        np.testing.assert_array_equal(many[k], brute_cone(wavy_surface, tips[k], axes[k], depths[k]))
        np.testing.assert_array_equal(many[k], assoc.query(tips[k], axes[k], depths[k]))


def test_small_candidate_budget_splits_batches_without_changing_results(wavy_surface, monkeypatch):
    tips = np.array([[0.0, 0.0, 0.02], [0.01, 0.0, 0.02], [-0.02, 0.01, 0.02]])
    axes = np.tile([0.0, 0.0, -1.0], (3, 1))
    expected = ConeAssociator(wavy_surface).query_many(tips, axes, 0.025)
    monkeypatch.setattr(association, "_CANDIDATE_BUDGET", 1000)  # the numpy kernel's batches
    split = ConeAssociator(wavy_surface, kernel=association.ConeKernel.NUMPY).query_many(tips, axes, 0.025)
    for a, b in zip(expected, split, strict=True):
        np.testing.assert_array_equal(a, b)
        assert a.size > 1000


def test_empty_results():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.1, 0.1, (1000, 3)) * [1, 1, 0]
    assoc = ConeAssociator(points)
    away = assoc.query([0, 0, 0.02], [0, 0, 1], 0.05)  # looking away from the plane
    far = assoc.query([5.0, 5.0, 0.02], [0, 0, -1], 0.05)  # beyond the cloud
    assert away.dtype == far.dtype == np.int64 and away.size == far.size == 0
    assert delaunay_reference(points, [0, 0, 0.02], [0, 0, 1], 0.05).size == 0
    empty = ConeAssociator(np.empty((0, 3)))
    assert empty.query([0, 0, 0], [0, 0, 1], 1.0).size == 0
    assert empty.query_many(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), 1.0)[1].size == 0
    assert ConeAssociator(points).query_many(np.empty((0, 3)), np.empty((0, 3)), 0.1) == []


def test_ten_point_cloud():
    points = np.array([[0, 0, z] for z in np.linspace(0, 0.09, 10)])
    assoc = ConeAssociator(points)
    np.testing.assert_array_equal(assoc.query([0, 0, 0.1], [0, 0, -1], 0.055), np.arange(5, 10))
    np.testing.assert_array_equal(assoc.query([0.1, 0, 0.1], [0, 0, -1], 1.0), [])


def test_axis_is_normalised_and_bad_input_refused(wavy_surface):
    assoc = ConeAssociator(wavy_surface)
    np.testing.assert_array_equal(
        assoc.query([0, 0, 0.02], [0, 0, -7.0], 0.025), assoc.query([0, 0, 0.02], [0, 0, -1.0], 0.025)
    )
    with pytest.raises(ValueError, match="axis"):
        assoc.query([0, 0, 0.02], [0, 0, 0], 0.025)
    with pytest.raises(ValueError, match="depth"):
        assoc.query([0, 0, 0.02], [0, 0, -1], 0.0)
    with pytest.raises(ValueError, match="NaN"):
        ConeAssociator(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="aperture"):
        ConeAssociator(wavy_surface, na=1.2)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 400),
    na=st.floats(0.05, 0.95),
    depth=st.floats(1e-3, 2.0),
)
def test_fast_equals_exact_cone_property(seed, n, na, depth):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3)) * rng.uniform(0.001, 1.0)
    tip = rng.normal(size=3) * 0.5
    axis = rng.normal(size=3)
    got = ConeAssociator(points, na=na).query(tip, axis, depth)
    want = brute_cone(points, tip, axis, depth, na=na)
    # the two tests differ only by rounding at the boundary
    assert np.setxor1d(got, want).size <= 1


def test_footprint_area_and_cone_depth():
    # A = π (d tan(asin NA))²: NA 0.5 → tan 30° = 1/√3, so A = π d² / 3
    assert footprint_area(0.03) == pytest.approx(math.pi * 0.03**2 / 3, rel=1e-12)
    np.testing.assert_allclose(
        footprint_area(np.array([0.01, 0.02]), na=0.5), math.pi * np.array([1e-4, 4e-4]) / 3
    )
    assert ConeAssociator(np.zeros((1, 3))).footprint_area(0.03) == pytest.approx(footprint_area(0.03))
    assert half_angle(0.5) == pytest.approx(math.pi / 6)
    assert cone_depth([0.031, 0.029, 0.0305], epsilon_m=0.002) == pytest.approx(0.033)


def test_importing_the_spectral_package_loads_no_heavy_module():
    code = (
        "import sys, prospect_flow.spectral.association, prospect_flow.spectral.calibration, "
        "prospect_flow.spectral.cloud4d, prospect_flow.spectral.sam, prospect_flow.planning.viewpoints; "
        "bad = [m for m in ('open3d', 'zenoh', 'rerun', 'mcap') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
