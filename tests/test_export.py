"""`prospect export`: the committed boulder scan's 4D cloud in every format, each read back by its own library."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from prospect_flow import topics
from prospect_flow.errors import ConfigError, RecordingError
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.spectral.cloud4d import load_npz, load_ply
from prospect_flow.spectral.export import ExportFormat, acquisition_log, export_cloud, export_paths
from prospect_flow.spectral.storage import load_mcap

SCAN = Path(__file__).resolve().parents[1] / "recordings" / "scan-boulder.mcap"


@pytest.fixture(scope="module")
def scan():
    cloud = load_mcap(SCAN)
    with RecordingReader(SCAN) as r:
        acquisitions = [m.envelope.decode() for m in r.messages([topics.ACQUISITION.key])]
    return cloud, acquisition_log(cloud, acquisitions), acquisitions


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return np.array_equal(np.asarray(a, np.float64), np.asarray(b, np.float64), equal_nan=True)


def test_the_acquisition_log_joins_observations_with_their_probe_poses(scan):
    cloud, log, acquisitions = scan
    assert len(log) == len(cloud.observations) == len(acquisitions) > 10
    by_id = {a.header.acquisition_id: a for a in acquisitions}
    for k in range(len(log)):
        a = by_id[int(log.acquisition_id[k])]
        assert log.viewpoint[k] == a.header.viewpoint_index
        assert log.tip_m[k] == pytest.approx([a.probe_pose.position.x, a.probe_pose.position.y,
                                              a.probe_pose.position.z])
        assert np.linalg.norm(log.axis[k]) == pytest.approx(1.0)
        assert log.depth_m[k] == pytest.approx(a.depth_m)
    assert all(np.array_equal(i, o.indices) for i, o in zip(log.indices, cloud.observations, strict=True))


def test_ply_and_npz_read_back(tmp_path, scan):
    cloud, log, _ = scan
    (ply,) = export_cloud(cloud, tmp_path / "s", ExportFormat.PLY, log=log)
    back = load_ply(ply)
    assert _same(back.points, cloud.points) and _same(back.reflectance, cloud.reflectance)
    assert np.array_equal(back.count, cloud.count) and _same(back.wavelengths_nm, cloud.wavelengths_nm)
    import open3d as o3d

    assert len(o3d.io.read_point_cloud(str(ply)).points) == len(cloud)  # another reader agrees
    (npz,) = export_cloud(cloud, tmp_path / "s", ExportFormat.NPZ, log=log)
    back = load_npz(npz)
    assert _same(back.reflectance, cloud.reflectance) and len(back.observations) == len(cloud.observations)


def test_csv_reads_back_with_the_standard_library(tmp_path, scan):
    cloud, log, _ = scan
    points, acq = export_cloud(cloud, tmp_path / "s", ExportFormat.CSV, log=log)
    with open(points, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["x_m", "y_m", "z_m", "count"] and len(rows[0]) == 4 + cloud.wavelengths_nm.size
    assert rows[0][4] == f"r_{cloud.wavelengths_nm[0]:.2f}nm"
    values = np.array([[float(v) if v else np.nan for v in row] for row in rows[1:]])
    assert _same(values[:, :3], cloud.points) and np.array_equal(values[:, 3], cloud.count)
    assert _same(values[:, 4:].astype(np.float32), cloud.reflectance)
    with open(acq, newline="") as f:
        log_rows = list(csv.DictReader(f))
    assert [int(r["acquisition_id"]) for r in log_rows] == log.acquisition_id.tolist()
    assert [int(i) for i in log_rows[0]["point_indices"].split()] == log.indices[0].tolist()


def test_parquet_reads_back_with_pyarrow(tmp_path, scan):
    import pyarrow.parquet as pq

    cloud, log, _ = scan
    points, acq = export_cloud(cloud, tmp_path / "s", ExportFormat.PARQUET, log=log, description="boulder")
    t = pq.read_table(points)
    assert t.num_rows == len(cloud)
    refl = np.asarray(t.column("reflectance").combine_chunks().flatten()).reshape(len(cloud), -1)
    assert _same(refl, cloud.reflectance) and np.array_equal(t.column("count").to_numpy(), cloud.count)
    meta = t.schema.metadata
    assert _same(json.loads(meta[b"prospect.wavelengths_nm"]), cloud.wavelengths_nm)
    assert meta[b"prospect.description"] == b"boulder"
    a = pq.read_table(acq)
    assert a.column("acquisition_id").to_pylist() == log.acquisition_id.tolist()
    assert a.column("point_indices").to_pylist()[3] == log.indices[3].tolist()


def test_envi_reads_back_with_spectral_python(tmp_path, scan):
    import spectral

    cloud, log, _ = scan
    paths = export_cloud(cloud, tmp_path / "s", ExportFormat.ENVI, log=log)
    assert [p.name for p in paths] == ["s.hdr", "s.img", "s_points.hdr", "s_points.img", "s_acquisitions.hdr",
                                       "s_acquisitions.sli"]
    img = spectral.open_image(str(paths[0]))
    assert img.shape == (len(cloud), 1, cloud.wavelengths_nm.size)
    assert _same(img.bands.centers, cloud.wavelengths_nm)
    assert _same(np.asarray(img.load())[:, 0, :], cloud.reflectance)
    xyz = np.asarray(spectral.open_image(str(paths[2])).open_memmap())[:, 0, :]  # float64 as stored
    assert _same(xyz[:, :3], cloud.points) and np.array_equal(xyz[:, 3], cloud.count)
    lib = spectral.envi.open(str(paths[4]), str(paths[5]))
    assert _same(lib.spectra, log.reflectance) and lib.names[0] == f"acquisition {log.acquisition_id[0]}"


def test_an_export_never_overwrites_without_force_and_leaves_nothing_when_it_fails(tmp_path, scan):
    cloud, log, _ = scan
    out = tmp_path / "s.csv"
    export_cloud(cloud, out, ExportFormat.CSV, log=log)
    before = out.read_bytes()
    with pytest.raises(ConfigError, match="s.csv exists; pass --force"):
        export_cloud(cloud, out, ExportFormat.CSV, log=log)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out.unlink()
    out.symlink_to(victim)  # a symlink at the output is replaced, never followed
    export_cloud(cloud, out, ExportFormat.CSV, log=log, force=True)
    assert victim.read_text() == "keep me" and not out.is_symlink() and out.read_bytes() == before
    with pytest.raises(ConfigError, match="no directory"):
        export_cloud(cloud, tmp_path / "missing" / "s", ExportFormat.NPZ, log=log)

    class Broken:  # a disk that fills half way through: nothing is left behind
        wavelengths_nm = cloud.wavelengths_nm
        observations = ()

        @property
        def reflectance(self):
            raise OSError(28, "No space left on device")

    with pytest.raises(RecordingError, match="cannot write .*broken.csv: No space left on device"):
        export_cloud(Broken(), tmp_path / "broken", ExportFormat.CSV, log=log)
    assert not any(p.exists() for p in export_paths(tmp_path / "broken", ExportFormat.CSV))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.acquisitions.csv", "s.csv", "victim.txt"]


def test_prospect_export_writes_beside_the_recording_and_refuses_to_overwrite(tmp_path, capsys):
    import shutil

    from prospect_flow.apps.cli import main

    src = tmp_path / "scan.mcap"
    shutil.copy(SCAN, src)
    assert main(["export", str(src), "--format", "npz"]) == 0
    assert "exported 1878 points" in capsys.readouterr().out
    assert _same(load_npz(tmp_path / "scan.npz").reflectance, load_mcap(SCAN).reflectance)
    assert main(["export", str(src), "--format", "npz"]) == 2
    assert "scan.npz exists; pass --force" in capsys.readouterr().err
    assert main(["export", str(src), "--format", "npz", "--force"]) == 0
    capsys.readouterr()
    link = tmp_path / "link.ply"
    link.hardlink_to(src)  # never over the input, even with --force
    before = src.read_bytes()
    assert main(["export", str(src), "--format", "ply", "--out", str(link), "--force"]) == 2
    assert "is the same file as the input" in capsys.readouterr().err and src.read_bytes() == before


def test_prospect_export_names_the_scan_its_recording_stores(tmp_path):
    import pyarrow.parquet as pq

    from prospect_flow.apps.cli import main
    from prospect_flow.rig.stored import stored_scan_id
    from prospect_flow.runtime.recording.reader import RecordingReader

    with RecordingReader(SCAN) as r:
        scan_id = stored_scan_id(r.metadata())
    assert scan_id.startswith("boulder")
    assert main(["export", str(SCAN), "--format", "parquet", "--out", str(tmp_path / "c.parquet")]) == 0
    meta = pq.read_schema(tmp_path / "c.parquet").metadata
    assert meta[b"prospect.description"].decode().endswith(f"(scan {scan_id})")
