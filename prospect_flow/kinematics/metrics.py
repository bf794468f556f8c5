"""Pose-error metrics of the paper's kinematic validation (§IV-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import matrix_to_quaternion

__all__ = ["PoseErrorStats", "pose_error_stats", "position_rmse", "quaternion_error", "rotation_error"]


def position_rmse(observed: ArrayLike, commanded: ArrayLike) -> float:
    """Root mean squared 3D distance (m) between observed and commanded positions (n, 3)."""
    a = np.asarray(observed, dtype=float).reshape(-1, 3)
    b = np.asarray(commanded, dtype=float).reshape(-1, 3)
    if a.shape != b.shape or a.shape[0] == 0:
        raise KinematicsError(f"position sets must match and be non-empty, got {a.shape} and {b.shape}")
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def quaternion_error(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Per-sample rotation error arccos(|q1·q2|) rad of unit quaternions (..., 4); sign-invariant.

    This is Huynh's Φ3 metric the paper cites; it lies in [0, π/2] and is half the geodesic angle.
    """
    a = np.asarray(q1, dtype=float)
    b = np.asarray(q2, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0))


def rotation_error(r1: ArrayLike, r2: ArrayLike) -> np.ndarray:
    """The paper's quaternion error (..., ) rad between rotation matrices (..., 3, 3)."""
    return quaternion_error(matrix_to_quaternion(r1), matrix_to_quaternion(r2))


@dataclass(frozen=True, slots=True)
class PoseErrorStats:
    """Summary of observed-vs-commanded pose errors, as the paper reports them (m, rad)."""

    n: int
    position_rmse: float
    position_mean: float
    position_std: float
    rotation_mean: float
    rotation_std: float


def pose_error_stats(
    observed_translation: ArrayLike,
    observed_rotation: ArrayLike,
    commanded_translation: ArrayLike,
    commanded_rotation: ArrayLike,
) -> PoseErrorStats:
    """Position RMSE, mean ± std of position error (m) and of quaternion error (rad) over n samples."""
    to = np.asarray(observed_translation, dtype=float).reshape(-1, 3)
    tc = np.asarray(commanded_translation, dtype=float).reshape(-1, 3)
    dist = np.linalg.norm(to - tc, axis=-1)
    rot = rotation_error(
        np.asarray(observed_rotation, dtype=float).reshape(-1, 3, 3),
        np.asarray(commanded_rotation, dtype=float).reshape(-1, 3, 3),
    )
    if rot.shape != dist.shape:
        raise KinematicsError(f"{dist.size} positions but {rot.size} rotations")
    return PoseErrorStats(
        n=int(dist.size),
        position_rmse=position_rmse(to, tc),
        position_mean=float(dist.mean()),
        position_std=float(dist.std()),
        rotation_mean=float(rot.mean()),
        rotation_std=float(rot.std()),
    )
