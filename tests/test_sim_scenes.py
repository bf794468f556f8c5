"""Procedural scenes of the simulated rig: geometry, spectra, determinism, and the camera → planning path."""

from __future__ import annotations

import numpy as np
import pytest

from prospect_flow.errors import ConfigError
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.kinematics.tof import estimate_surface
from prospect_flow.planning.viewpoints import PlanConfig, plan_from_raw
from prospect_flow.sim import PartKind, SimRig, SimRigConfig, build_scene
from prospect_flow.sim.spectra import colorchecker_reflectance, wavelength_axis

SCENES = ("checker", "slab", "boulder")


def test_wavelength_axis_is_a_256_band_polynomial_over_500_1100_nm():
    wl = wavelength_axis()
    assert wl.shape == (256,)
    assert wl[0] == pytest.approx(500.0) and wl[-1] == pytest.approx(1100.0)
    step = np.diff(wl)
    assert np.all(step > 0) and step[-1] > step[0]  # non-linear dispersion


@pytest.mark.parametrize("name", SCENES)
def test_scene_samples_are_consistent(name):
    s = build_scene(name, n_points=150_000)
    n = len(s)
    assert 0.9 * 150_000 < n <= 150_000
    assert s.points.shape == (n, 3) and s.normals.shape == (n, 3) and s.area_m2.shape == (n,)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)
    assert set(np.unique(s.part)) == {PartKind.TABLE, PartKind.OBJECT, PartKind.CLUTTER}
    assert np.all(s.points[:, 2] >= -1e-9)  # nothing below the table top
    r = s.reflectance()
    assert r.shape == (n, s.wavelengths_nm.size) and np.all((r >= 0) & (r <= 1))
    # every sample faces the outside: its normal points away from the mesh interior (checked by a ray cast)
    sub = np.random.default_rng(0).choice(n, 500, replace=False)
    origin = s.points[sub] + 0.002 * s.normals[sub]
    t, _, _ = s.raycaster.cast(origin, -s.normals[sub].astype(np.float64))
    assert np.mean(np.abs(t - 0.002) < 1e-4) > 0.97
    # per-point areas add up to the surface they stand for, locally too (low-discrepancy sampling)
    table = s.part == PartKind.TABLE
    box = table & (np.abs(s.points[:, 0] - 0.15) < 0.05) & (np.abs(s.points[:, 1] - 0.3) < 0.05)
    assert s.area_m2[box].sum() == pytest.approx(0.01, rel=0.01)
    again = build_scene(name, n_points=150_000)
    assert again is s  # cached
    other = build_scene(name, n_points=150_000, seed=1)
    assert not np.array_equal(other.points[:1000], s.points[:1000])


def test_checker_patches_carry_the_tabulated_reflectances():
    s = build_scene("checker", n_points=150_000)
    table = colorchecker_reflectance(s.wavelengths_nm)
    wl = s.wavelengths_nm
    red = table[14]
    assert red[np.argmin(np.abs(wl - 700.0))] == pytest.approx(0.729, abs=0.003)  # Ohta: red at 700 nm
    for k, name in enumerate(("dark skin", "red", "black 2")):
        at = np.linalg.norm(s.points - s.landmarks[f"patch:{name}"], axis=1) < 0.01
        assert at.sum() > 50
        np.testing.assert_allclose(s.reflectance(np.flatnonzero(at)), table[[0, 14, 23][k]][None].repeat(at.sum(), 0))
    # NIR continuation: smooth, coloured patches rise, black stays black
    assert np.max(np.abs(np.diff(table, n=2, axis=1))) < 0.01
    assert table[12, -1] > 0.4 and table[23, -1] < 0.05


def test_boulder_is_gypsum_with_iron_oxide_deposits_in_a_pattern():
    s = build_scene("boulder", n_points=150_000)
    wl = s.wavelengths_nm
    gypsum = s.endmembers[s.endmember_names.index("gypsum")]
    iron = s.endmembers[s.endmember_names.index("iron oxide")]
    assert gypsum.min() > 0.8 and np.ptp(gypsum) < 0.08  # bright and flat
    at = lambda nm: float(iron[np.argmin(np.abs(wl - nm))])  # noqa: E731
    assert at(750) > 2.5 * at(520)  # the red rise
    assert at(900) < at(780) - 0.05 and at(900) < at(1080) - 0.05  # the ~900 nm Fe³⁺ band
    obj = np.flatnonzero(s.part == PartKind.OBJECT)
    f = s.fraction[obj].astype(float)
    assert 0.05 < np.mean(f > 0.5) < 0.6  # deposits cover part of the rock
    # spatially coherent: neighbours within 3 mm agree far more often than random pairs (not always: the
    # millimetre grains and veinlets below the footprint, sim.texture, change the material between neighbours)
    from scipy.spatial import cKDTree

    tree = cKDTree(s.points[obj])
    _, nn = tree.query(s.points[obj[:5000]], k=2)
    near = np.mean(np.abs(f[:5000] - f[nn[:, 1]]) < 0.2)
    rand = np.mean(np.abs(f[:5000] - np.random.default_rng(0).permutation(f)[:5000]) < 0.2)
    assert near > 0.85 and near > rand + 0.15


def test_unknown_scene_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown scene"):
        build_scene("moon")


def test_camera_cloud_plans_viewpoints_that_land_on_the_object():
    """Depth frame → preprocessing → Algorithm 1 → probe placed at a viewpoint: frames line up."""
    rig = SimRig(SimRigConfig(scene="boulder", n_points=150_000), geometry=StewartGeometry.prospect())
    cloud = rig.camera.capture()
    up = rig.camera_pose.rotation.T @ np.array([0.0, 0.0, 1.0])  # world up in the camera frame
    config = PlanConfig(voxel_size_m=0.05, up=tuple(up))
    clean, plan = plan_from_raw(cloud, config=config, camera_to_base=rig.camera_to_base, geometry=rig.geometry)
    assert len(plan) >= 5
    to_world = rig.camera_to_base
    tips = plan.tips @ to_world[:3, :3].T + to_world[:3, 3]
    axes = plan.probe_axes @ to_world[:3, :3].T
    top = int(np.argmax(tips[:, 2]))
    rig.arm.move_tool(*rig.tool_pose_for_probe(tips[top], axes[top]))
    reading = rig.tof_lamp.read_ranges()
    est = estimate_surface(reading.distance_m, status=reading.status)
    assert bool(est.ok)
    assert float(est.distance) == pytest.approx(0.03, abs=0.008)
    rig.tof_lamp.set_lamps(True)
    rig.wait(1_000_000_000)
    rig.spectrometer.capture(1)
    seen = rig.spectrometer.last_footprint.indices
    assert seen.size > 100 and np.all(rig.scene.part[seen] == PartKind.OBJECT)
