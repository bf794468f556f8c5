"""4D cloud: accumulation across acquisitions and NPZ/PLY round trips."""

from __future__ import annotations

import numpy as np
import pytest

from prospect_flow.spectral.cloud4d import SpectralCloud, load_npz, load_ply, save_npz, save_ply

WL = np.linspace(500.0, 1100.0, 8)


@pytest.fixture
def cloud():
    points = np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)]) * 0.01
    c = SpectralCloud(points, wavelengths_nm=WL)
    c.annotate([0, 1, 2], np.full(8, 0.2), acquisition_id=10, time_ns=1_000)
    c.annotate([1, 2, 3], np.full(8, 0.4), acquisition_id=11, time_ns=2_000)
    c.annotate(np.array([2, 2, 3]), np.full(8, 0.9), acquisition_id=12, time_ns=3_000)  # duplicates once
    c.annotate([], np.full(8, 0.5), acquisition_id=13, time_ns=4_000)  # saw nothing
    return c


def test_counts_means_and_unobserved(cloud):
    np.testing.assert_array_equal(cloud.count, [1, 2, 3, 2, 0, 0])
    np.testing.assert_allclose(cloud.reflectance[0], 0.2, rtol=1e-6)
    np.testing.assert_allclose(cloud.reflectance[1], 0.3, rtol=1e-6)
    np.testing.assert_allclose(cloud.reflectance[2], 0.5, rtol=1e-6)
    np.testing.assert_allclose(cloud.reflectance[3], 0.65, rtol=1e-6)
    assert np.all(np.isnan(cloud.reflectance[4:]))
    np.testing.assert_array_equal(cloud.observed, [True, True, True, True, False, False])
    assert cloud.reflectance.dtype == np.float32
    with pytest.raises(ValueError):
        cloud.count[0] = 5  # read-only view


def test_median_and_contributors(cloud):
    med = cloud.median_reflectance()
    np.testing.assert_allclose(med[2], 0.4, rtol=1e-6)  # median of 0.2, 0.4, 0.9 (mean is 0.5)
    np.testing.assert_allclose(med[1], 0.3, rtol=1e-6)
    assert np.all(np.isnan(med[4:]))
    offsets, ids = cloud.contributors()
    assert offsets.tolist() == [0, 1, 3, 6, 8, 8, 8]
    assert ids[offsets[2] : offsets[3]].tolist() == [10, 11, 12]
    assert cloud.contributors_of(3).tolist() == [11, 12]
    assert cloud.contributors_of(5).tolist() == []


def test_annotate_refuses_bad_input(cloud):
    with pytest.raises(ValueError, match="already"):
        cloud.annotate([0], np.ones(8), acquisition_id=10)
    with pytest.raises(ValueError, match="bands"):
        cloud.annotate([0], np.ones(7), acquisition_id=20)
    with pytest.raises(ValueError, match="outside"):
        cloud.annotate([6], np.ones(8), acquisition_id=21)
    with pytest.raises(ValueError, match="NaN"):
        cloud.annotate([0], np.full(8, np.nan), acquisition_id=22)
    np.testing.assert_array_equal(cloud.count, [1, 2, 3, 2, 0, 0])  # nothing half-applied


def test_array_layout_maps_to_messages(cloud):
    arrays = cloud.to_arrays()
    assert arrays.points.dtype == np.float64 and arrays.points.shape == (6, 3)
    assert arrays.reflectance.dtype == np.float32 and arrays.reflectance.shape == (6, 8)
    assert arrays.count.dtype == np.int64 and arrays.count.shape == (6,)
    assert arrays.acquisition_ids.tolist() == [10, 11, 12, 13]
    assert arrays.acquisition_offsets.tolist() == [0, 3, 6, 8, 8]
    assert arrays.acquisition_indices.tolist() == [0, 1, 2, 1, 2, 3, 2, 3]


def test_npz_round_trip_keeps_everything(cloud, tmp_path):
    path = tmp_path / "cloud.npz"
    save_npz(cloud, path)
    back = load_npz(path)
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.wavelengths_nm, WL)
    np.testing.assert_array_equal(back.count, cloud.count)
    np.testing.assert_array_equal(back.reflectance, cloud.reflectance)  # NaN == NaN here
    assert [o.acquisition_id for o in back.observations] == [10, 11, 12, 13]
    assert [o.time_ns for o in back.observations] == [1_000, 2_000, 3_000, 4_000]
    np.testing.assert_array_equal(back.median_reflectance(), cloud.median_reflectance())
    back.annotate([4], np.full(8, 0.1), acquisition_id=14)  # keeps accumulating after a load
    assert back.count[4] == 1 and back.reflectance[4, 0] == pytest.approx(0.1)


def test_ply_round_trip_and_open3d_reads_it(cloud, tmp_path):
    import open3d as o3d

    path = tmp_path / "cloud.ply"
    save_ply(cloud, path)
    back = load_ply(path)
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.wavelengths_nm, WL)
    np.testing.assert_array_equal(back.count, cloud.count)
    np.testing.assert_array_equal(back.reflectance, cloud.reflectance)
    assert not back.has_full_log and cloud.has_full_log
    with pytest.raises(ValueError, match="log"):
        back.median_reflectance()
    np.testing.assert_allclose(np.asarray(o3d.io.read_point_cloud(str(path)).points), cloud.points)


def test_ply_loader_refuses_other_files(tmp_path):
    path = tmp_path / "other.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ValueError, match="not a binary"):
        load_ply(path)
    np.savez(tmp_path / "x.npz", a=np.zeros(1))
    with pytest.raises(ValueError, match="version"):
        load_npz(tmp_path / "x.npz")


def test_mcap_round_trip_is_bit_exact(tmp_path):
    from prospect_flow.spectral.storage import load_mcap, save_mcap

    rng = np.random.default_rng(5)
    cloud = SpectralCloud(rng.normal(size=(500, 3)), wavelengths_nm=np.linspace(500, 1100, 16))
    for acq in range(1, 6):
        idx = np.unique(rng.integers(0, 500, size=60))
        cloud.annotate(idx, rng.random(16).astype(np.float32), acquisition_id=acq, time_ns=acq * 10)
    save_mcap(cloud, tmp_path / "c.mcap", stamp_ns=99, scan_id="s1")
    back = load_mcap(tmp_path / "c.mcap")
    a, b = cloud.to_arrays(), back.to_arrays()
    for name in a.__dataclass_fields__:
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    seen = np.concatenate([o.indices for o in cloud.observations])
    assert not back.observed[np.setdiff1d(np.arange(500), seen)].any()
