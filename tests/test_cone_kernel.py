"""The compiled cone kernel (numba) against the numpy reference: the same indices, always."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from prospect_flow import spectral
from prospect_flow.errors import ProspectError
from prospect_flow.spectral import association
from prospect_flow.spectral.association import ConeAssociator, ConeKernel, delaunay_reference, load_kernel

pytestmark = pytest.mark.skipif(load_kernel() is not ConeKernel.COMPILED, reason="numba is not installed")


def both(points, **kw):
    return (ConeAssociator(points, kernel=ConeKernel.COMPILED, **kw),
            ConeAssociator(points, kernel=ConeKernel.NUMPY, **kw))


def random_cloud(rng, n):
    """A mix of a noisy surface, a blob and scattered points, in shuffled order."""
    xy = rng.uniform(-0.1, 0.1, (n // 2, 2))
    surface = np.column_stack([xy, 0.01 * np.sin(40 * xy[:, 0]) + rng.normal(0, 5e-4, n // 2)])
    blob = rng.normal([0.02, -0.01, 0.03], 0.02, (n // 3, 3))
    scattered = rng.uniform(-0.2, 0.2, (n - n // 2 - n // 3, 3))
    return rng.permutation(np.vstack([surface, blob, scattered]))


def random_cones(rng, points, n, scale=0.05):
    """Cones looking at (near) cloud points, from tips inside the cloud and outside it."""
    depths = scale * 10.0 ** rng.uniform(-2.5, 0.7, n)  # footprints from ~0.1 mm to ~15 cm
    targets = points[rng.integers(0, len(points), n)]
    look = rng.normal(size=(n, 3))
    look /= np.linalg.norm(look, axis=1, keepdims=True)
    tips = targets - rng.uniform(0.1, 1.2, n)[:, None] * depths[:, None] * look
    axes = look + rng.normal(0, 0.3, (n, 3))
    return tips, axes, depths


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_compiled_equals_numpy_on_random_clouds_and_cones(seed):
    rng = np.random.default_rng(seed)
    points = random_cloud(rng, 30_000)
    na = [0.5, 0.22, 0.9, 0.05][seed]
    compiled, numpy_ = both(points, na=na)
    tips, axes, depths = random_cones(rng, points, 60)
    got = compiled.query_many(tips, axes, depths)
    want = numpy_.query_many(tips, axes, depths)
    assert sum(w.size > 0 for w in want) >= 15 and sum(w.size for w in want) > 400  # not only empty sets
    for k in range(len(tips)):
        np.testing.assert_array_equal(got[k], want[k])
        np.testing.assert_array_equal(compiled.query(tips[k], axes[k], depths[k]), want[k])


def test_points_on_the_cone_surface_are_treated_alike():
    # a 1 mm lattice under a 30° cone 20 mm above it (421 points inside); a depth of exactly 20 mm puts
    # the lattice on the cone's base plane (h == depth), a tie the kernels must break alike
    i, j = np.meshgrid(np.arange(-30, 31), np.arange(-30, 31), indexing="ij")
    points = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * 1e-3
    compiled, numpy_ = both(points)
    for tip, depth in (([0, 0, 0.020], 0.021), ([0, 0, 0.020], 0.020), ([0.0005, 0.0, 0.010], 0.0125)):
        got = compiled.query(tip, [0, 0, -1], depth)
        np.testing.assert_array_equal(got, numpy_.query(tip, [0, 0, -1], depth))
    assert compiled.query([0, 0, 0.020], [0, 0, -1], 0.021).size == 421


def test_far_from_the_origin_and_degenerate_clouds():
    rng = np.random.default_rng(7)
    far = random_cloud(rng, 20_000) + [4.2e5, 5.1e6, 310.0]  # UTM-sized coordinates
    compiled, numpy_ = both(far)
    tips, axes, depths = random_cones(rng, far, 30)
    for g, w in zip(compiled.query_many(tips, axes, depths), numpy_.query_many(tips, axes, depths), strict=True):
        np.testing.assert_array_equal(g, w)
    # one point, repeated points, a flat line: zero spans along some axes
    for cloud in (np.zeros((1, 3)), np.tile([0.01, 0.02, 0.0], (50, 1)), np.column_stack([np.linspace(0, 1, 99),
                                                                                          np.zeros(99), np.zeros(99)])):
        compiled, numpy_ = both(cloud)
        for tip, axis, depth in (([0.0, 0.0, 0.05], [0, 0, -1], 0.1), ([0.5, 0.0, 0.01], [0, 0, -1], 0.02),
                                 ([-0.1, 0.0, 0.0], [1, 0, 0], 2.0), ([0.01, 0.02, 0.0], [1, 1, 1], 1e-9)):
            np.testing.assert_array_equal(compiled.query(tip, axis, depth), numpy_.query(tip, axis, depth))


def test_degenerate_depths_and_empty_results():
    rng = np.random.default_rng(5)
    points = random_cloud(rng, 5000)
    compiled, numpy_ = both(points)
    for depth in (1e-12, 1e-6, 50.0):  # sub-picometre floor of the cell size, and a cone over everything
        tip, axis = np.array([0.0, 0.0, 0.2]), np.array([0.0, 0.1, -1.0])
        np.testing.assert_array_equal(compiled.query(tip, axis, depth), numpy_.query(tip, axis, depth))
    assert compiled.query([0, 0, 0.2], [0, 0, -1], 50.0).size > 1000
    away = compiled.query([0, 0, 0.5], [0, 0, 1], 0.05)
    beyond = compiled.query([5.0, 5.0, 0.0], [0, 0, -1], 0.05)
    assert away.dtype == beyond.dtype == np.int64 and away.size == beyond.size == 0
    empty = ConeAssociator(np.empty((0, 3)), kernel=ConeKernel.COMPILED)
    assert empty.query([0, 0, 0], [0, 0, 1], 1.0).size == 0
    assert [h.size for h in empty.query_many(np.zeros((2, 3)), np.tile([0, 0, 1.0], (2, 1)), 1.0)] == [0, 0]
    assert compiled.query_many(np.empty((0, 3)), np.empty((0, 3)), 0.1) == []


def test_query_many_equals_query_across_threads_and_levels(monkeypatch):
    monkeypatch.setattr(association, "_cpu_count", lambda: 3)  # threads even on a 1-core runner
    rng = np.random.default_rng(11)
    points = random_cloud(rng, 40_000)
    compiled, numpy_ = both(points)
    n = 300
    tips, axes, _ = random_cones(rng, points, n)
    depths = rng.choice([0.003, 0.012, 0.04], n)  # three grid levels in one call
    many = compiled.query_many(tips, axes, depths)
    assert len(many) == n
    for k in range(n):
        assert many[k].dtype == np.int64 and np.all(np.diff(many[k]) > 0)
        np.testing.assert_array_equal(many[k], compiled.query(tips[k], axes[k], depths[k]))
    for g, w in zip(many, numpy_.query_many(tips, axes, depths), strict=True):
        np.testing.assert_array_equal(g, w)


def test_grid_without_a_row_index_gives_the_same_indices(monkeypatch):
    rng = np.random.default_rng(13)
    points = random_cloud(rng, 20_000)
    tips, axes, depths = random_cones(rng, points, 40)
    want = ConeAssociator(points, kernel=ConeKernel.NUMPY).query_many(tips, axes, depths)
    monkeypatch.setattr(association, "_MAX_ROWS_PER_POINT", -(10**9))  # sparse grids: binary search only
    compiled = ConeAssociator(points, kernel=ConeKernel.COMPILED)
    for g, w in zip(compiled.query_many(tips, axes, depths), want, strict=True):
        np.testing.assert_array_equal(g, w)
    assert all(grid.rows.size == 0 for grid in compiled._grids.values())


def test_jaccard_against_the_paper_cone():
    # a dense wavy patch (~20 points/mm²), oblique probes: the paper's ρ = 32 cone is inscribed in
    # the exact one (expected Jaccard 0.9936)
    rng = np.random.default_rng(17)
    xy = rng.uniform(-0.05, 0.05, (200_000, 2))
    points = np.column_stack([xy, 0.004 * np.sin(60 * xy[:, 0]) * np.cos(45 * xy[:, 1])])
    compiled = ConeAssociator(points, kernel=ConeKernel.COMPILED)
    for _ in range(4):
        target = np.append(rng.uniform(-0.03, 0.03, 2), 0.0)
        tilt, azimuth = rng.uniform(0.0, 0.7), rng.uniform(0, 2 * math.pi)
        axis = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), -math.cos(tilt)])
        tip = target - 0.02 * axis
        got = compiled.query(tip, axis, 0.025)
        ref = delaunay_reference(points, tip, axis, 0.025, rho=32)
        assert got.size > 3000
        assert np.intersect1d(got, ref).size / np.union1d(got, ref).size >= 0.99


def test_default_kernel_is_numpy_until_numba_has_loaded_then_compiled(monkeypatch):
    rng = np.random.default_rng(19)
    points = random_cloud(rng, 20_000)
    tips, axes, _ = random_cones(rng, points, 40)
    depths = np.full(40, 0.02)
    loaded = association._kernel_module
    monkeypatch.setattr(association, "_kernel_module", None)  # still loading ...
    monkeypatch.setattr(association, "warm_kernel", lambda: None)  # ... and held there
    auto = ConeAssociator(points)
    assert auto.kernel is ConeKernel.NUMPY
    before = [auto.query(t, x, d) for t, x, d in zip(tips, axes, depths, strict=True)]
    monkeypatch.setattr(association, "_kernel_module", loaded)  # the load finishes mid-stream
    assert auto.kernel is ConeKernel.COMPILED
    after = auto.query_many(tips, axes, depths)
    assert len(auto._grids) == 1  # one cell size for both kernels: the first grid kept serving
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(b, a)


def test_missing_numba_falls_back_with_one_warning_or_refuses(monkeypatch):
    points = np.zeros((3, 3))
    monkeypatch.setattr(association, "_kernel_module", None)
    monkeypatch.setattr(association, "_loader", None)
    monkeypatch.setitem(sys.modules, "prospect_flow.spectral._cone_kernel", None)  # the import now fails
    monkeypatch.delattr(spectral, "_cone_kernel", raising=False)
    with pytest.warns(RuntimeWarning, match="numba is unavailable"):
        assert load_kernel() is ConeKernel.NUMPY
    assert ConeAssociator(points).kernel is ConeKernel.NUMPY
    with pytest.raises(ProspectError, match="pip install"):
        ConeAssociator(points, kernel=ConeKernel.COMPILED)


def test_warm_kernel_loads_in_the_background_once():
    code = (
        "import sys, time; from prospect_flow.spectral import association as a; "
        "t = time.perf_counter(); a.warm_kernel(); a.warm_kernel(); started = time.perf_counter() - t; "
        "assert started < 0.2, started; a._loader.join(120); assert a.load_kernel() is a.ConeKernel.COMPILED; "
        "assert 'numba' in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=150)


def test_a_new_process_loads_the_kernel_from_the_cache():
    code = (
        "from prospect_flow.spectral import _cone_kernel as k; "
        "print(sum(k.cone_hits.stats.cache_hits.values()), sum(k.cone_hits.stats.cache_misses.values()))"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
    hits, misses = map(int, out.stdout.split())
    assert (hits, misses) == (1, 0), "the numba cache was not written, or is not found by a new process"
