"""Rotation helpers shared by the kinematics modules: batched over leading dimensions, radians."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from prospect_flow.errors import KinematicsError

__all__ = [
    "Pose",
    "as_rotation_matrix",
    "euler_zyx_to_matrix",
    "matrix_to_euler_zyx",
    "matrix_to_quaternion",
    "matrix_to_rotvec",
    "rotation_between",
    "rotvec_to_matrix",
]

_ORTHO_TOL = 1e-6


def euler_zyx_to_matrix(euler: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from intrinsic Euler angles (..., 3) = (ψ, θ, φ) rad.

    R = Rz(ψ) Ry(θ) Rx(φ), the paper's convention (scipy's ``from_euler('ZYX', ...)``).
    """
    e = np.asarray(euler, dtype=float)
    if e.shape[-1:] != (3,):
        raise KinematicsError(f"Euler angles must have shape (..., 3), got {e.shape}")
    cz, cy, cx = np.cos(e[..., 0]), np.cos(e[..., 1]), np.cos(e[..., 2])
    sz, sy, sx = np.sin(e[..., 0]), np.sin(e[..., 1]), np.sin(e[..., 2])
    out = np.empty(e.shape[:-1] + (3, 3))
    out[..., 0, 0] = cz * cy
    out[..., 0, 1] = cz * sy * sx - sz * cx
    out[..., 0, 2] = cz * sy * cx + sz * sx
    out[..., 1, 0] = sz * cy
    out[..., 1, 1] = sz * sy * sx + cz * cx
    out[..., 1, 2] = sz * sy * cx - cz * sx
    out[..., 2, 0] = -sy
    out[..., 2, 1] = cy * sx
    out[..., 2, 2] = cy * cx
    return out


def matrix_to_euler_zyx(rotation: ArrayLike) -> np.ndarray:
    """Intrinsic Euler angles (..., 3) = (ψ, θ, φ) rad of rotation matrices (..., 3, 3); θ in [-π/2, π/2]."""
    r = np.asarray(rotation, dtype=float)
    theta = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    psi = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    phi = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return np.stack([psi, theta, phi], axis=-1)


def rotvec_to_matrix(rotvec: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3) rad (Rodrigues)."""
    w = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(w, axis=-1)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    # Taylor expansions below 1e-8 rad keep the result exact to double precision.
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2] = -w[..., 2], w[..., 1]
    k[..., 1, 0], k[..., 1, 2] = w[..., 2], -w[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -w[..., 1], w[..., 0]
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_quaternion(rotation: ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last (x, y, z, w), of rotation matrices (..., 3, 3)."""
    r = np.asarray(rotation, dtype=float)
    lead = r.shape[:-2]
    q = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat()
    return q.reshape(lead + (4,))


def matrix_to_rotvec(rotation: ArrayLike) -> np.ndarray:
    """Rotation vectors (..., 3) rad of rotation matrices (..., 3, 3)."""
    r = np.asarray(rotation, dtype=float)
    return Rotation.from_matrix(r.reshape(-1, 3, 3)).as_rotvec().reshape(r.shape[:-2] + (3,))


def rotation_between(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Smallest rotation (..., 3, 3) taking direction a (..., 3) onto direction b (..., 3)."""
    u = np.asarray(a, dtype=float)
    v = np.asarray(b, dtype=float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.cross(u, v)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(u * v, axis=-1)
    # Antiparallel: any axis perpendicular to u works; take the one from the least-aligned basis vector.
    helper = np.eye(3)[np.argmin(np.abs(u), axis=-1)]
    perp = np.cross(u, helper)
    perp = perp / np.linalg.norm(perp, axis=-1, keepdims=True)
    unit_axis = np.where((sin > 1e-12)[..., None], axis / np.where(sin > 1e-12, sin, 1.0)[..., None], perp)
    return rotvec_to_matrix(unit_axis * np.arctan2(sin, cos)[..., None])


def as_rotation_matrix(rotation: ArrayLike, *, name: str = "rotation") -> np.ndarray:
    """Validate rotation matrices (..., 3, 3): finite, orthonormal to 1e-6 and right-handed."""
    r = np.asarray(rotation, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise KinematicsError(f"{name} must have shape (..., 3, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise KinematicsError(f"{name} contains NaN or inf")
    gram = np.matmul(np.swapaxes(r, -1, -2), r)
    bad = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) > _ORTHO_TOL
    bad |= np.linalg.det(r) <= 0.0
    if np.any(bad):
        where = np.argwhere(np.atleast_1d(bad))[:5].tolist()
        raise KinematicsError(f"{name} is not a proper rotation matrix at index {where}")
    return r


@dataclass(frozen=True, slots=True, eq=False)
class Pose:
    """A rigid pose: translation (3,) m and rotation (3, 3) of a child frame in its parent frame."""

    translation: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        t = np.array(self.translation, dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise KinematicsError(f"pose translation must be 3 finite numbers, got {t!r}")
        r = np.array(as_rotation_matrix(self.rotation, name="pose rotation"), dtype=float)
        if r.shape != (3, 3):
            raise KinematicsError(f"pose rotation must be one (3, 3) matrix, got {r.shape}")
        t.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "rotation", r)

    @classmethod
    def from_euler(cls, translation: ArrayLike, euler: ArrayLike) -> Pose:
        """Pose from translation (3,) m and intrinsic Euler (ψ, θ, φ) rad."""
        return cls(np.asarray(translation, dtype=float), euler_zyx_to_matrix(euler))

    @property
    def euler(self) -> np.ndarray:
        """Intrinsic Euler angles (ψ, θ, φ) rad."""
        return matrix_to_euler_zyx(self.rotation)

    def apply(self, points: ArrayLike) -> np.ndarray:
        """Points (..., 3) in the child frame expressed in the parent frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation
