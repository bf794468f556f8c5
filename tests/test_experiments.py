"""The paper's experiments in quick mode: each gives physically meaningful numbers, and the CLI prints them."""

import math

import numpy as np
import pytest

from prospect_flow.apps import experiments
from prospect_flow.apps.experiments import run_ablation, run_alignment, run_kinematics
from prospect_flow.apps.experiments.ablation import ABLATIONS, sam_colours
from prospect_flow.apps.experiments.matched import placement
from prospect_flow.errors import ConfigError, ProspectError
from prospect_flow.kinematics.stewart import StewartGeometry


@pytest.fixture(scope="module")
def ablation(tmp_path_factory):
    return run_ablation(tmp_path_factory.mktemp("ablation"), quick=True, log=lambda s: None)


def test_ablation_compares_each_ablation_with_normal_matching_point_by_point(ablation):
    assert ablation.voxel_m == 0.06
    assert [s.mode for s in ablation.scans] == ["normal", "arm-assisted", *ABLATIONS]
    for s in ablation.scans:
        assert s.done > 0 and s.done + s.skipped == s.planned
        assert 0 < s.observed_fraction < 1
        # every scan sees the boulder's own spectra: close to the truth, but never equal (mixing, noise)
        assert 0 < s.truth_sam_mean < 0.2
    for mode in ABLATIONS:
        # R_stew = I (or a vertical normal) is always reachable: what is dropped collides (the platform disk
        # over the flanks, with the probe held vertical)
        assert set(ablation.scan(mode).drops) <= {"DROP_COLLISION", "DROP_PATH_BLOCKED"}
        c = ablation.comparison(mode)
        s = c.sam
        assert 100 < s.n_points == np.count_nonzero(np.isfinite(s.per_point)) < ablation.n_points
        assert 0 < s.mean < math.pi / 2 and s.std > 0
        assert s.range == pytest.approx(s.max - s.min) and s.range > s.std
        assert sum(b.n_points for b in c.tilt_bins) == s.n_points
        assert -1 <= c.tilt_pearson <= 1 and -1 <= c.tilt_spearman <= 1
    assert 0 < ablation.n_common < ablation.n_points
    tilt = ablation.tilt_rad
    assert tilt.shape == (ablation.n_points,) and np.all((tilt >= 0) & (tilt <= math.pi / 2 + 1e-12))
    assert np.ptp(tilt) > math.radians(60)  # a boulder: flat top to steep flanks


def test_matched_placements_show_what_normal_matching_is_for(ablation):
    """Physics, not expected numbers: where every mode stands at the same points, the normal-matched probe
    is closest to the truth, and the ablations drift from it as the surface tilts (paper §VI)."""
    placed = ablation.scenes[0].matched
    assert placed is not None and placed.scene == "boulder"
    assert placed.n_common >= 0.8 * placed.targets.shape[0]
    assert np.ptp(placed.tilt_rad) > math.radians(45)  # stratified from level to steep
    normal = placed.mode("normal")
    for mode in ABLATIONS:
        m = placed.mode(mode)
        assert m.sam_truth_mean > normal.sam_truth_mean
        assert m.normal_spearman > 0.3  # SAM to normal matching grows with the tilt
        ok = np.isfinite(m.per_target_normal)
        assert ok.sum() == placed.n_common and np.all(m.per_target_normal[ok] >= 0)
    assert math.isnan(normal.sam_normal_mean)


def test_matched_placement_geometry():
    n = np.array([0.6, 0.0, 0.8])
    p = np.array([0.1, 0.2, 0.3])
    tip, axis = placement("normal", p, n, 0.03)
    assert np.allclose(tip, p + 0.03 * n) and np.allclose(axis, -n)
    tip, axis = placement("three-axis", p, n, 0.03)
    assert np.allclose(tip, p + [0, 0, 0.03]) and np.allclose(axis, [0, 0, -1])
    tip, axis = placement("no-rotation", p, n, 0.03)
    assert np.allclose(tip, p + 0.03 * n) and np.allclose(axis, [0, 0, -1])
    with pytest.raises(ProspectError, match="unknown mode 'sideways'"):
        placement("sideways", p, n, 0.03)


def test_ablation_view_holds_the_clouds_coloured_by_sam(ablation):
    import rerun.chunk as rc

    entities = {str(chunk.entity_path) for chunk in rc.RrdReader(ablation.view).store().stream()}
    for mode in ABLATIONS:
        assert f"/world/{mode}/sam" in entities
    assert "/world/normal/cloud" in entities and "/table" in entities
    colours = sam_colours(np.array([0.0, 0.5, 1.0, np.nan]), vmax=1.0)
    assert colours[0].tolist() == [68, 1, 84] and colours[2].tolist() == [253, 231, 37]
    assert colours[3].tolist() == [128, 128, 128]


def test_alignment_lift_and_tilt_mix_in_the_neighbouring_patches(tmp_path):
    res = run_alignment(tmp_path, quick=True)
    nominal, repeat = res.case("nominal"), res.case("nominal (repeat)")
    lift, tilt11, tilt17 = res.case("lift +12 mm"), res.case("tilt 11°"), res.case("tilt 17°")
    assert nominal.sam_to_nominal == 0.0
    assert nominal.distance_m == pytest.approx(0.030, abs=1e-3)
    assert lift.distance_m == pytest.approx(0.042, abs=1e-3)
    assert math.degrees(tilt17.tilt_rad) == pytest.approx(17.0, abs=0.5)
    # at 3 cm the cone's footprint fits inside the 36 mm patch
    assert nominal.target_fraction > 0.99
    for case in (lift, tilt11, tilt17):
        assert case.sam_to_nominal > 0
        assert case.neighbour_fraction + case.frame_fraction > nominal.neighbour_fraction + nominal.frame_fraction
    assert lift.neighbour_fraction > nominal.neighbour_fraction
    assert lift.footprint_points > 1.5 * nominal.footprint_points  # footprint area ~ distance²
    assert tilt17.neighbour_fraction > tilt11.neighbour_fraction
    assert tilt17.sam_to_nominal > repeat.sam_to_nominal  # above the noise floor
    assert res.view is not None and res.view.stat().st_size > 0


def test_alignment_refuses_an_unknown_patch():
    with pytest.raises(ConfigError, match="no checker patch 'mauve'"):
        run_alignment(None, quick=True, patch="mauve")


def test_kinematics_reports_the_pose_error_over_reachable_poses(tmp_path):
    res = run_kinematics(tmp_path, quick=True)
    assert res.n == res.stats.n == 30
    assert res.refused == 0 and res.drawn >= 30
    assert 0 < res.stats.position_rmse < 0.020
    assert res.stats.position_rmse >= res.stats.position_mean > 0
    assert 0 < res.stats.rotation_mean < 0.2
    # the encoders read the output shafts: FK of the present ticks is far closer to the truth than the command
    assert res.encoder_stats.position_rmse < 0.1 * res.stats.position_rmse
    neutral = StewartGeometry.prospect().neutral_height
    assert np.all(np.abs(res.commanded_translation[:, 2] - neutral) <= 0.020)  # the paper's box
    assert np.all(res.commanded_translation[:, :2] == 0.0)
    assert res.csv is not None and len(res.csv.read_text().splitlines()) == 31


def test_cli_prints_the_kinematics_table(tmp_path, capsys):
    from prospect_flow.apps.cli import main

    assert main(["experiment", "kinematics", "--quick", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "30 reachable poses" in out and "paper (mocap)" in out and "3.73 ± 3.10" in out


def test_run_refuses_an_unknown_experiment(tmp_path):
    with pytest.raises(ConfigError, match="unknown experiment"):
        experiments.run("nope", out=tmp_path)
