"""Preprocessing on a synthetic table + object + clutter + noise scene."""

from __future__ import annotations

import numpy as np
import pytest

from prospect_flow.errors import ConfigError, PlanningError
from prospect_flow.planning.preprocess import PreprocessConfig, PreprocessStep, preprocess, refine_plane

CROP = {"crop_min_m": [-0.45, -0.45, -0.05], "crop_max_m": [0.45, 0.45, 0.45]}


def make_scene(seed: int = 0):
    """Labelled scene: 0 table, 1 object (rock-like dome), 2 small clutter box, 3 air noise, 4 wall."""
    rng = np.random.default_rng(seed)
    table = np.column_stack([rng.uniform(-0.4, 0.4, (60_000, 2)), rng.normal(0, 0.0008, 60_000)])
    d = rng.normal(size=(40_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rock = d * [0.08, 0.06, 0.05] + [0.05, 0.0, 0.0]
    rock = rock[rock[:, 2] > 0.012]
    box = rng.uniform([-0.26, 0.19, 0.012], [-0.24, 0.21, 0.03], (600, 3))
    noise = rng.uniform([-0.4, -0.4, 0.08], [0.4, 0.4, 0.4], (1_500, 3))
    wall = np.column_stack([np.full(5_000, 0.6), rng.uniform(-0.4, 0.4, (5_000, 2))])
    parts = [table, rock, box, noise, wall]
    labels = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    order = rng.permutation(labels.size)
    return np.vstack(parts)[order], labels[order]


@pytest.fixture(scope="module")
def scene():
    points, labels = make_scene()
    return points, labels, preprocess(points, config=PreprocessConfig.from_mapping(CROP))


def test_object_survives_and_table_is_gone(scene):
    points, labels, result = scene
    kept = labels[result.indices]
    np.testing.assert_array_equal(result.points, points[result.indices])
    assert np.mean(kept == 1) >= 0.995  # almost only object points remain
    assert np.sum(kept == 1) >= 0.95 * np.sum(labels == 1)  # and almost all of them
    assert not np.any(np.isin(kept, [0, 2, 4]))  # no table, clutter or wall point
    assert np.sum(kept == 3) <= 10


def test_each_step_reports_what_it_removed(scene):
    points, labels, result = scene
    steps = [r.step for r in result.steps]
    assert steps == [
        PreprocessStep.CROP,
        PreprocessStep.PLANE,
        PreprocessStep.OUTLIERS,
        PreprocessStep.CLUSTER,
    ]
    assert result.removed(PreprocessStep.CROP) == np.sum(labels == 4)
    assert result.removed(PreprocessStep.PLANE) == np.sum(labels == 0)  # the table, exactly
    assert result.removed(PreprocessStep.CLUSTER) >= np.sum(labels == 2)
    assert sum(r.removed for r in result.steps) == len(points) - len(result.points)
    assert result.steps[-1].remaining == len(result.points)
    a, b, c, _ = result.plane_model
    assert abs(c) / np.linalg.norm([a, b, c]) > 0.999  # the table plane is horizontal


def test_deterministic(scene):
    points, _, result = scene
    again = preprocess(points, config=PreprocessConfig.from_mapping(CROP))
    np.testing.assert_array_equal(again.indices, result.indices)


def test_plane_refit_does_not_depend_on_the_ransac_hypothesis():
    # Open3D's threaded RANSAC can return slightly different planes run to run; the refit cannot
    points, labels = make_scene(seed=4)
    points, labels = points[labels != 4], labels[labels != 4]  # the wall is cropped before this step
    results = [
        refine_plane(points, np.array(model), 0.005)
        for model in ([0.0, 0.0, 1.0, 0.0], [0.002, -0.001, 1.0, 0.0004], [-0.001, 0.003, -1.0, 0.001])
    ]
    for model, inliers in results[1:]:
        np.testing.assert_array_equal(model, results[0][0])
        np.testing.assert_array_equal(inliers, results[0][1])
    assert np.array_equal(results[0][1], labels == 0)
    assert results[0][0][2] > 0.9999


def test_dbscan_on_every_point_keeps_the_same_object():
    points, labels = make_scene(seed=1)
    sub = np.flatnonzero(np.isin(labels, [1, 2]))[::4]  # object + clutter only, thinned: fast
    cfg = PreprocessConfig(remove_plane=False, cluster_voxel_m=None)
    result = preprocess(points[sub], config=cfg)
    assert set(labels[sub][result.indices]) == {1}


def test_non_finite_points_are_dropped_at_crop():
    points, _ = make_scene(seed=2)
    points[:100] = np.nan
    result = preprocess(points, config=PreprocessConfig.from_mapping(CROP))
    assert result.indices.min() >= 100 and "100 non-finite" in result.steps[0].detail


def test_empty_results_raise_naming_the_step():
    points, labels = make_scene(seed=3)
    with pytest.raises(PlanningError, match="'crop' left no points"):
        preprocess(points, config=PreprocessConfig(crop_min_m=(5.0, 5.0, 5.0), crop_max_m=(6.0, 6.0, 6.0)))
    table = points[labels == 0]
    with pytest.raises(PlanningError, match="'plane' left no points"):
        preprocess(table, config=PreprocessConfig(plane_distance_m=0.05))
    sparse = np.random.default_rng(0).uniform(-1, 1, (200, 3))
    with pytest.raises(PlanningError, match="'cluster' found no cluster"):
        preprocess(sparse, config=PreprocessConfig(remove_plane=False, cluster_eps_m=0.001))


def test_config_from_mapping():
    cfg = PreprocessConfig.from_mapping({"plane_distance_m": 0.004, "outlier_neighbors": 30, **CROP})
    assert cfg.plane_distance_m == 0.004 and cfg.crop_min_m == (-0.45, -0.45, -0.05)
    assert PreprocessConfig.from_mapping({"plane_distance_m": 1}).plane_distance_m == 1.0
    assert PreprocessConfig.from_mapping({"cluster_voxel_m": None}).cluster_voxel_m is None
    with pytest.raises(ConfigError, match=r"^preprocess\.plane_distanse_m: unknown option"):
        PreprocessConfig.from_mapping({"plane_distanse_m": 0.004})
    with pytest.raises(ConfigError, match=r"^preprocess\.plane_distance_m: expected a finite number"):
        PreprocessConfig.from_mapping({"plane_distance_m": "5 mm"})
    with pytest.raises(ConfigError, match=r"^preprocess\.outlier_neighbors: expected an integer"):
        PreprocessConfig.from_mapping({"outlier_neighbors": 2.5})
    with pytest.raises(ConfigError, match=r"^preprocess\.remove_plane: expected true/false"):
        PreprocessConfig.from_mapping({"remove_plane": 1})
    with pytest.raises(ConfigError, match=r"^preprocess\.crop_min_m: expected 3 values"):
        PreprocessConfig.from_mapping({"crop_min_m": [0.0, 0.0]})
    with pytest.raises(ConfigError, match=r"^preprocess\.crop_max_m\[1\]: expected a finite number"):
        PreprocessConfig.from_mapping({"crop_max_m": [0.0, "x", 0.0]})
    with pytest.raises(ConfigError, match=r"^preprocess\.plane_distance_m: must be > 0"):
        PreprocessConfig.from_mapping({"plane_distance_m": -0.001})
    with pytest.raises(ConfigError, match=r"^scan\.preprocess\.seed"):
        PreprocessConfig.from_mapping({"seed": "0"}, section="scan.preprocess")
