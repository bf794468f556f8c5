"""Radiometry of the probe: lamp irradiance on the surface and what the fiber collects from it.

A Lambertian surface element dA at point p, normal n, reflectance ρ(λ), lit by lamps j at L_j with
beam axes a_j, has radiance ρ·E/π with E = Σ_j cos^m(∠(p − L_j, a_j))·cos(∠(L_j − p, n)) / |L_j − p|².
The fiber tip at o, axis z, core area A_c, collects from it
dΦ = (ρ E / π) · dA · cos δ · A_c cos γ / s², s = |o − p|, δ = ∠(o − p, n), γ = ∠(p − o, z),
for every element inside the acceptance cone (γ ≤ asin NA) that the tip sees. `collection_weights`
returns dΦ/ρ up to the constant A_c/π, which the spectrometer's calibration absorbs. Lamp shadows
and interreflections are not modelled.

Consequences that tests rely on: over a uniform plane filling the cone, the collected power does not
depend on the distance (radiance invariance), so moving the probe away lowers the signal only through
the lamps' 1/r² falloff, and widens the footprint so that neighbouring materials mix in.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["axis_frame", "collection_weights", "lamp_irradiance", "reference_tile"]


def lamp_irradiance(
    points: np.ndarray, normals: np.ndarray, lamp_positions: np.ndarray, lamp_axes: np.ndarray, exponent: float
) -> np.ndarray:
    """Irradiance (n,) (relative units, m⁻²) at points (n, 3) with unit normals from lamps (L, 3)."""
    e = np.zeros(points.shape[0])
    for pos, axis in zip(lamp_positions, lamp_axes, strict=True):
        r = pos - points  # toward the lamp
        dist = np.sqrt(np.einsum("ij,ij->i", r, r))
        cos_inc = np.einsum("ij,ij->i", normals, r) / dist
        cos_beam = -(r @ axis) / dist
        e += np.where((cos_inc > 0) & (cos_beam > 0), np.maximum(cos_beam, 0.0) ** exponent * cos_inc, 0.0) / (
            dist * dist
        )
    return e


def collection_weights(
    points: np.ndarray,
    normals: np.ndarray,
    area_m2: np.ndarray,
    tip: np.ndarray,
    axis: np.ndarray,
    lamp_positions: np.ndarray,
    lamp_axes: np.ndarray,
    exponent: float,
) -> np.ndarray:
    """Collected power per unit reflectance (n,) of surface elements (points, unit normals, areas m²)."""
    v = tip - points  # toward the tip
    s2 = np.einsum("ij,ij->i", v, v)
    s = np.sqrt(s2)
    cos_delta = np.einsum("ij,ij->i", normals, v) / s
    cos_gamma = -(v @ axis) / s
    irradiance = lamp_irradiance(points, normals, lamp_positions, lamp_axes, exponent)
    w = area_m2 * irradiance * np.maximum(cos_delta, 0.0) * np.maximum(cos_gamma, 0.0) / s2
    return w


def reference_tile(distance_m: float, na: float, *, spacing_m: float = 2.5e-4) -> tuple[np.ndarray, np.ndarray]:
    """Grid points (n, 3) and their areas (n,) of a flat tile at `distance_m` along +z from a tip at the
    origin, covering the acceptance cone of numerical aperture `na` (normals are −z)."""
    radius = distance_m * math.tan(math.asin(na))
    k = int(math.ceil(radius / spacing_m))
    g = (np.arange(-k, k + 1) + 0.0) * spacing_m
    x, y = np.meshgrid(g, g, indexing="ij")
    inside = x * x + y * y <= radius * radius
    pts = np.column_stack([x[inside], y[inside], np.full(int(inside.sum()), distance_m)])
    return pts, np.full(pts.shape[0], spacing_m * spacing_m)


def axis_frame(axis: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose z column is the unit `axis` (x, y complete a right-handed frame)."""
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, a)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(a, x), a])
