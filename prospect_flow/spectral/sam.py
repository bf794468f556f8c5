"""Spectral Angle Mapper and the point-by-point comparison of two 4D clouds (paper Table I)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SamSummary", "compare_clouds", "sam"]


def sam(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Spectral angle in radians, in [0, π], over the last axis; leading dims broadcast.

    Equals arccos(a·b / (|a||b|)), computed as 2·atan2(|â − b̂|, |â + b̂|) on the unit vectors,
    which is exact near 0 and π where the arccos form loses digits (and never leaves [0, π]).
    Zero vectors: sam(0, 0) = 0, sam(0, b≠0) = π/2. NaN/inf in either input gives NaN.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim == 0 or b.ndim == 0 or a.shape[-1] != b.shape[-1]:
        raise ValueError(f"spectra must share the band axis (last), got {a.shape} and {b.shape}")
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        ua = np.where(na > 0, a / na, 0.0)
        ub = np.where(nb > 0, b / nb, 0.0)
    angle = 2.0 * np.arctan2(np.linalg.norm(ua - ub, axis=-1), np.linalg.norm(ua + ub, axis=-1))
    zero_a, zero_b = na[..., 0] == 0, nb[..., 0] == 0
    angle = np.where(zero_a ^ zero_b, np.pi / 2, angle)
    angle = np.where(zero_a & zero_b, 0.0, angle)
    angle = np.where(np.isfinite(na[..., 0]) & np.isfinite(nb[..., 0]), angle, np.nan)
    return np.clip(angle, 0.0, np.pi)


@dataclass(frozen=True, slots=True)
class SamSummary:
    """SAM statistics over the points observed in both clouds (radians)."""

    mean: float
    std: float
    range: float
    min: float
    max: float
    n_points: int
    per_point: np.ndarray  # (N,) SAM, NaN where either cloud did not observe the point

    def row(self, label: str) -> str:
        """One line in the paper's table format: approach, mean, σ, range."""
        return f"{label} & {self.mean:.3f} & {self.std:.3f} & {self.range:.3f}"


def compare_clouds(reference: np.ndarray, other: np.ndarray) -> SamSummary:
    """Point-by-point SAM between two (N, B) reflectance arrays over the same points.

    Rows with NaN (unobserved) in either cloud are left out of the statistics; σ is the
    population standard deviation. `reference` is the PROSPECT (normal-matched) cloud.
    """
    ref = np.asarray(reference, dtype=np.float64)
    oth = np.asarray(other, dtype=np.float64)
    if ref.ndim != 2 or ref.shape != oth.shape:
        raise ValueError(f"need two (N, B) reflectance arrays of one cloud, got {ref.shape} and {oth.shape}")
    both = np.all(np.isfinite(ref), axis=1) & np.all(np.isfinite(oth), axis=1)
    per_point = np.full(ref.shape[0], np.nan)
    per_point[both] = sam(ref[both], oth[both])
    values = per_point[both]
    if values.size == 0:
        return SamSummary(np.nan, np.nan, np.nan, np.nan, np.nan, 0, per_point)
    lo, hi = float(values.min()), float(values.max())
    return SamSummary(float(values.mean()), float(values.std()), hi - lo, lo, hi, int(values.size), per_point)
