"""How a 4D cloud looks in viewers that show colour, not spectra: a pseudo-colour RGB from three bands,
and the cloud as a foxglove.PointCloud carrying that colour, the observation count and the reflectance
per band as fields (Foxglove's 3D panel and Rerun's MCAP loader show it with no project code)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["PSEUDO_RGB_NM", "UNOBSERVED_RGB", "band_field_name", "pseudo_colour", "to_point_cloud"]

PSEUDO_RGB_NM = (650.0, 580.0, 520.0)  # bands shown as red, green, blue
UNOBSERVED_RGB = (128, 128, 128)


def pseudo_colour(reflectance: np.ndarray, wavelengths_nm: np.ndarray, count: np.ndarray) -> np.ndarray:
    """(N, B) reflectance -> (N, 3) uint8 from the bands nearest PSEUDO_RGB_NM; unobserved grey."""
    bands = [int(np.argmin(np.abs(wavelengths_nm - nm))) for nm in PSEUDO_RGB_NM]
    rgb = np.nan_to_num(reflectance[:, bands], nan=0.0)
    colours = (np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)
    colours[np.asarray(count) == 0] = UNOBSERVED_RGB
    return colours


def band_field_name(wavelength_nm: float) -> str:
    """The point field of one band: "r_652.3nm"."""
    return f"r_{wavelength_nm:.1f}nm"


def to_point_cloud(cloud, *, stamp_ns: int = 0, frame_id: str = "base", bands: Sequence[int] | None = None):
    """The 4D cloud (spectral.cloud4d.SpectralCloud) as a foxglove.PointCloud: float64 x y z, uint8 RGBA
    (pseudo_colour), float32 `count` and a float32 reflectance field per band of `bands` (indices; default
    every band; NaN where unobserved)."""
    from prospect_flow.messages.geometry import point_cloud

    wl = np.asarray(cloud.wavelengths_nm)
    chosen = range(wl.size) if bands is None else [int(b) for b in bands]
    refl = np.asarray(cloud.reflectance)
    fields = {"count": np.asarray(cloud.count, dtype=np.float32)}
    for b in chosen:
        name = band_field_name(float(wl[b]))
        if name in fields:
            name = f"{name}_{b}"  # two bands closer than 0.05 nm
        fields[name] = refl[:, b]
    return point_cloud(cloud.points, stamp_ns=stamp_ns, frame_id=frame_id,
                       colors=pseudo_colour(refl, wl, cloud.count), fields=fields)
