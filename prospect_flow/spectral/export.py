"""The 4D cloud of a scan in other tools' formats: PLY, CSV, NPZ, ENVI, Parquet (`prospect export`).

Every format carries the points (x y z, metres, the arm base frame), each point's observation count,
its mean reflectance per band (NaN/empty where unobserved) and the wavelengths (nm); the acquisition
log — per acquisition: id, time, viewpoint, the probe's tip and axis, the ToF ranges, the cone depth,
its calibrated spectrum and the cloud points its cone contained — goes beside it where the format
cannot hold it in the same file:

| format  | files (OUT = the output path without its suffix)                                  | read back by |
|---------|-----------------------------------------------------------------------------------|--------------|
| ply     | OUT.ply (points; wavelengths in a header comment: spectral.cloud4d.save_ply)       | Open3D, `load_ply` |
| csv     | OUT.csv (a row per point) + OUT.acquisitions.csv                                   | csv, numpy |
| npz     | OUT.npz (points and the whole log: spectral.cloud4d.save_npz)                      | numpy, `load_npz` |
| envi    | OUT.hdr/.img (reflectance: N lines × 1 sample × B bands, BIP, float32, wavelength  | spectral (SPy) |
|         | metadata), OUT_points.hdr/.img (x y z count as 4 bands), OUT_acquisitions.sli/.hdr |              |
|         | (an ENVI spectral library: one spectrum per acquisition)                           |              |
| parquet | OUT.parquet (x y z count, reflectance as a fixed-size list per point; wavelengths  | pyarrow      |
|         | in the schema metadata) + OUT.acquisitions.parquet                                 |              |

Files appear only when complete: each is written to a temporary file beside it and renamed.
"""

from __future__ import annotations

import contextlib
import csv
import enum
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prospect_flow.errors import ConfigError, RecordingError
from prospect_flow.spectral.cloud4d import SpectralCloud, save_npz, save_ply

__all__ = ["AcquisitionLog", "ExportFormat", "acquisition_log", "export_cloud", "export_paths"]


class ExportFormat(enum.Enum):
    PLY = "ply"
    CSV = "csv"
    NPZ = "npz"
    ENVI = "envi"
    PARQUET = "parquet"


@dataclass(frozen=True, slots=True)
class AcquisitionLog:
    """The scan's acquisitions as columns (M rows), joined with the cloud's observations by id."""

    acquisition_id: np.ndarray  # (M,) int64
    time_ns: np.ndarray  # (M,) int64
    viewpoint: np.ndarray  # (M,) int64, -1 when unknown
    tip_m: np.ndarray  # (M, 3) probe tip, arm base frame (NaN when the recording has no Acquisition for it)
    axis: np.ndarray  # (M, 3) unit probe axis
    tof_m: np.ndarray  # (M, T) ToF ranges (NaN padded)
    depth_m: np.ndarray  # (M,) cone length
    reflectance: np.ndarray  # (M, B) float32 calibrated spectrum
    indices: tuple[np.ndarray, ...]  # per acquisition: the cloud points in its cone

    def __len__(self) -> int:
        return int(self.acquisition_id.size)


def acquisition_log(cloud: SpectralCloud, acquisitions=()) -> AcquisitionLog:
    """The cloud's observations with their `prospect.Acquisition` messages (probe pose, ToF), by id."""
    from prospect_flow.messages.geometry import from_pose

    by_id = {int(a.header.acquisition_id): a for a in acquisitions}
    obs = cloud.observations
    m = len(obs)
    n_tof = max((len(a.tof_distance_m) for a in by_id.values()), default=0)
    tip, axis = np.full((m, 3), np.nan), np.full((m, 3), np.nan)
    tof, depth = np.full((m, n_tof), np.nan), np.full(m, np.nan)
    viewpoint = np.full(m, -1, dtype=np.int64)
    for k, o in enumerate(obs):
        a = by_id.get(o.acquisition_id)
        if a is None:
            continue
        t, r = from_pose(a.probe_pose)
        tip[k], axis[k] = t, r[:, 2]
        tof[k, : len(a.tof_distance_m)] = a.tof_distance_m
        depth[k] = a.depth_m
        if a.header.HasField("viewpoint_index"):
            viewpoint[k] = a.header.viewpoint_index
    b = cloud.wavelengths_nm.size
    return AcquisitionLog(
        acquisition_id=np.array([o.acquisition_id for o in obs], dtype=np.int64),
        time_ns=np.array([o.time_ns for o in obs], dtype=np.int64),
        viewpoint=viewpoint, tip_m=tip, axis=axis, tof_m=tof, depth_m=depth,
        reflectance=np.stack([o.reflectance for o in obs]).astype(np.float32) if obs else np.empty((0, b), np.float32),
        indices=tuple(o.indices for o in obs),
    )


def export_paths(out: Path, fmt: ExportFormat) -> list[Path]:
    """Every file `export_cloud` writes for `out` in format `fmt` (the first is `out` with its suffix)."""
    stem = out.with_suffix("")
    if fmt is ExportFormat.PLY:
        return [stem.with_suffix(".ply")]
    if fmt is ExportFormat.NPZ:
        return [stem.with_suffix(".npz")]
    if fmt is ExportFormat.CSV:
        return [stem.with_suffix(".csv"), _beside(stem, ".acquisitions.csv")]
    if fmt is ExportFormat.PARQUET:
        return [stem.with_suffix(".parquet"), _beside(stem, ".acquisitions.parquet")]
    points, acq = _beside(stem, "_points"), _beside(stem, "_acquisitions")
    return [stem.with_suffix(".hdr"), stem.with_suffix(".img"), points.with_suffix(".hdr"), points.with_suffix(".img"),
            acq.with_suffix(".hdr"), acq.with_suffix(".sli")]


def export_cloud(cloud: SpectralCloud, out: Path, fmt: ExportFormat, *, log: AcquisitionLog | None = None,
                 description: str = "", force: bool = False, inputs: Sequence[Path] = ()) -> list[Path]:
    """Write `cloud` (and its acquisition log) to `out` in `fmt`; returns the files written. Each file
    follows runtime.outputs' rule (never one of `inputs`, --force to replace an existing one, a symlink
    replaced and not followed); nothing is left behind by a failed export."""
    from prospect_flow.runtime.outputs import check_output

    fmt = ExportFormat(fmt)
    log = log if log is not None else acquisition_log(cloud)
    paths = export_paths(Path(out), fmt)
    for p in paths:
        check_output(p, inputs=inputs, force=force)
    parent = paths[0].parent
    if not parent.is_dir():
        raise ConfigError(f"cannot write {paths[0]}: no directory {parent}")
    with _staged(paths) as staged:
        writer = {ExportFormat.PLY: _ply, ExportFormat.NPZ: _npz, ExportFormat.CSV: _csv,
                  ExportFormat.PARQUET: _parquet, ExportFormat.ENVI: _envi}[fmt]
        writer(cloud, log, staged, description)
    return paths


# --- writers: each writes the staged (temporary) paths, in export_paths' order ---------------------------


def _ply(cloud, log, paths, description) -> None:
    save_ply(cloud, paths[0])


def _npz(cloud, log, paths, description) -> None:
    with open(paths[0], "wb") as f:  # numpy appends .npz to a bare path; a file object keeps the staged name
        save_npz(cloud, f, compress=True)


def _band_names(cloud) -> list[str]:
    return [f"r_{w:.2f}nm" for w in cloud.wavelengths_nm]


def _csv(cloud, log, paths, description) -> None:
    bands = _band_names(cloud)
    with open(paths[0], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x_m", "y_m", "z_m", "count", *bands])
        refl = cloud.reflectance
        for i in range(len(cloud)):
            row = refl[i]
            w.writerow([*(repr(float(v)) for v in cloud.points[i]), int(cloud.count[i]),
                        *(("" if not np.isfinite(v) else repr(float(v))) for v in row)])
    n_tof = log.tof_m.shape[1]
    with open(paths[1], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["acquisition_id", "time_ns", "viewpoint", "tip_x_m", "tip_y_m", "tip_z_m", "axis_x", "axis_y",
                    "axis_z", *(f"tof_{k}_m" for k in range(n_tof)), "depth_m", "points", "point_indices", *bands])
        for k in range(len(log)):
            w.writerow([int(log.acquisition_id[k]), int(log.time_ns[k]), int(log.viewpoint[k]),
                        *(_num(v) for v in log.tip_m[k]), *(_num(v) for v in log.axis[k]),
                        *(_num(v) for v in log.tof_m[k]), _num(log.depth_m[k]), log.indices[k].size,
                        " ".join(str(int(i)) for i in log.indices[k]), *(_num(v) for v in log.reflectance[k])])


def _num(v) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def _parquet(cloud, log, paths, description) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    b = cloud.wavelengths_nm.size
    meta = {b"prospect.wavelengths_nm": json.dumps([float(w) for w in cloud.wavelengths_nm]).encode(),
            b"prospect.description": description.encode()}
    refl = pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(cloud.reflectance, np.float32).ravel()), b)
    points = pa.table({"x_m": cloud.points[:, 0], "y_m": cloud.points[:, 1], "z_m": cloud.points[:, 2],
                       "count": np.asarray(cloud.count, np.int64), "reflectance": refl})
    pq.write_table(points.replace_schema_metadata(meta), paths[0])
    offsets = np.zeros(len(log) + 1, dtype=np.int32)
    np.cumsum([i.size for i in log.indices], out=offsets[1:])
    flat = np.concatenate(log.indices) if len(log) else np.empty(0, np.int64)
    acq = pa.table({
        "acquisition_id": log.acquisition_id, "time_ns": log.time_ns, "viewpoint": log.viewpoint,
        "tip_m": pa.FixedSizeListArray.from_arrays(pa.array(log.tip_m.ravel()), 3),
        "axis": pa.FixedSizeListArray.from_arrays(pa.array(log.axis.ravel()), 3),
        "tof_m": pa.ListArray.from_arrays(pa.array(np.arange(len(log) + 1, dtype=np.int32) * log.tof_m.shape[1]),
                                          pa.array(log.tof_m.ravel())),
        "depth_m": log.depth_m,
        "point_indices": pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat)),
        "reflectance": pa.FixedSizeListArray.from_arrays(pa.array(log.reflectance.ravel()), b),
    })
    pq.write_table(acq.replace_schema_metadata(meta), paths[1])


def _envi(cloud, log, paths, description) -> None:
    from spectral.io import envi

    wavelengths = [float(w) for w in cloud.wavelengths_nm]
    common = {"wavelength units": "Nanometers", "description": description or "prospect_flow 4D spectral cloud"}
    n, b = len(cloud), len(wavelengths)
    refl = np.asarray(cloud.reflectance, np.float32).reshape(n, 1, b)
    envi.save_image(str(paths[0]), refl, dtype=np.float32, interleave="bip", force=True, ext=".img",
                    metadata={**common, "wavelength": wavelengths, "band names": _band_names(cloud),
                              "data ignore value": "nan"})
    xyzc = np.column_stack([cloud.points, cloud.count.astype(np.float64)]).reshape(n, 1, 4)
    envi.save_image(str(paths[2]), xyzc, dtype=np.float64, interleave="bip", force=True, ext=".img",
                    metadata={**common, "band names": ["x_m", "y_m", "z_m", "count"]})
    library = envi.SpectralLibrary(np.asarray(log.reflectance, np.float32).reshape(len(log), b),
                                   {**common, "wavelength": wavelengths,
                                    "spectra names": [f"acquisition {int(i)}" for i in log.acquisition_id]}, {})
    library.save(str(paths[5].with_suffix("")), description=common["description"])


def _beside(stem: Path, suffix: str) -> Path:
    return stem.with_name(stem.name + suffix)


@contextlib.contextmanager
def _staged(paths: list[Path]) -> Iterator[list[Path]]:
    """Temporary paths (same names, in a temporary directory beside them); renamed into place on success."""
    parent = paths[0].parent
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".prospect-export-", dir=parent))
    except OSError as e:
        raise ConfigError(f"cannot write {paths[0]}: {e.strerror}") from None
    try:
        staged = [tmp / p.name for p in paths]
        try:
            yield staged
        except OSError as e:
            raise RecordingError(f"cannot write {paths[0]}: {e.strerror or e}") from None
        missing = [s.name for s in staged if not s.exists()]
        if missing:
            raise RecordingError(f"export wrote no {', '.join(missing)}")
        for s, p in zip(staged, paths, strict=True):
            if p.is_symlink():  # replaced, never followed
                p.unlink()
            os.replace(s, p)
    finally:
        for f in tmp.iterdir():
            f.unlink()
        tmp.rmdir()
