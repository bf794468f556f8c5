"""Stewart inverse kinematics (paper §IV-A, eqs. 3-8), vectorised, and the servo goals it leads to."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import euler_zyx_to_matrix
from prospect_flow.kinematics.stewart.failures import LegFailure, LegStatus, StewartUnreachableError
from prospect_flow.kinematics.stewart.geometry import StewartGeometry
from prospect_flow.kinematics.stewart.servos import N_LEGS

__all__ = ["StewartIK", "goal_ticks", "inverse_kinematics", "raise_if_unreachable"]


@dataclass(frozen=True, slots=True, eq=False)
class StewartIK:
    """IK result: ``angles`` (..., 6) rad, ``reachable`` (...,), ``leg_status`` (..., 6) LegStatus codes.

    ``angles`` is always finite. A leg with no solution holds its closest approach (the arcsine
    argument clipped to ±1) and a leg outside the servo window its unclamped angle: neither may be
    sent; use :meth:`raise_if_unreachable` or :func:`goal_ticks`. ``ratio`` is C / sqrt(A² + B²).
    """

    angles: np.ndarray
    reachable: np.ndarray
    leg_status: np.ndarray
    ratio: np.ndarray

    def failures(self) -> list[LegFailure]:
        """Every failing leg of every pose, in batch order."""
        out = []
        for idx in np.argwhere(self.leg_status != LegStatus.OK):
            *pose, leg = (int(i) for i in idx)
            status = LegStatus(int(self.leg_status[tuple(idx)]))
            if status is LegStatus.NO_SOLUTION:
                value = float(abs(self.ratio[tuple(idx)]))
            else:
                value = float(self.angles[tuple(idx)])
            out.append(LegFailure(tuple(pose), leg + 1, status, value))
        return out

    def raise_if_unreachable(self) -> np.ndarray:
        """Angles (..., 6) rad if every pose is reachable, else StewartUnreachableError naming every leg."""
        if not np.all(self.reachable):
            raise StewartUnreachableError.listing("Stewart pose unreachable", self.failures())
        return self.angles


def raise_if_unreachable(result: StewartIK) -> np.ndarray:
    """Angles (..., 6) rad of an IK result, or StewartUnreachableError listing every failing leg."""
    return result.raise_if_unreachable()


def goal_ticks(result: StewartIK, geometry: StewartGeometry) -> np.ndarray:
    """Servo goal ticks (..., 6) for an IK result: refuses unreachable poses and out-of-window ticks."""
    return geometry.servos.to_ticks(result.raise_if_unreachable())


_IK_CHUNK = 1024  # poses per block: temporaries stay in L2, and OpenBLAS stays single-threaded


@functools.lru_cache(maxsize=16)  # geometries are immutable; hashed by identity
def _ik_linear_map(g: StewartGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Matrix K (12, 30) and offset k0 (30,) with [A | B | l_x | l_y | l_z] = [vec(R) | T] @ K + k0.

    l_i = T + R·p_i − b_i (eqs. 3-4), A_i = 2 l_h l_z and B_i = 2 l_h (cos β_i l_x + sin β_i l_y)
    (eqs. 6-7) are all linear in the pose entries, so one matrix product gives them for a block.
    """
    lin = np.zeros((12, 3, N_LEGS))
    for row in range(3):
        for col in range(3):
            lin[3 * row + col, row] = g.platform_anchors[:, col]
        lin[9 + row, row] = 1.0
    const = -g.base_anchors.T
    two_lh = 2.0 * g.horn_length
    cb, sb = np.cos(g.beta), np.sin(g.beta)
    k = np.concatenate(
        [two_lh * lin[:, 2], two_lh * (cb * lin[:, 0] + sb * lin[:, 1]), lin.reshape(12, -1)], 1
    )
    k0 = np.concatenate([two_lh * const[2], two_lh * (cb * const[0] + sb * const[1]), const.reshape(-1)])
    return k, k0


def _check_rotation_block(r: np.ndarray, offset: int) -> None:
    r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
    err = np.abs(np.einsum("ij,ij->i", r0, r0) - 1.0)
    err = np.maximum(err, np.abs(np.einsum("ij,ij->i", r1, r1) - 1.0))
    err = np.maximum(err, np.abs(np.einsum("ij,ij->i", r0, r1)))
    # r2 = r0 × r1 holds exactly for proper rotations (and fails for reflections).
    err = np.maximum(err, np.abs(r0[:, 1] * r1[:, 2] - r0[:, 2] * r1[:, 1] - r2[:, 0]))
    err = np.maximum(err, np.abs(r0[:, 2] * r1[:, 0] - r0[:, 0] * r1[:, 2] - r2[:, 1]))
    err = np.maximum(err, np.abs(r0[:, 0] * r1[:, 1] - r0[:, 1] * r1[:, 0] - r2[:, 2]))
    bad = ~(err <= 1e-6)
    if np.any(bad):
        index = offset + int(np.argmax(bad))
        raise KinematicsError(f"rotation is not a finite proper rotation matrix at flat pose index {index}")


@overload
def inverse_kinematics(translation: ArrayLike, rotation: ArrayLike, geometry: StewartGeometry) -> StewartIK: ...


@overload
def inverse_kinematics(
    translation: ArrayLike, rotation: None = None, *, geometry: StewartGeometry, euler: ArrayLike
) -> StewartIK: ...


def inverse_kinematics(
    translation: ArrayLike,
    rotation: ArrayLike | None = None,
    geometry: StewartGeometry | None = None,
    *,
    euler: ArrayLike | None = None,
) -> StewartIK:
    """Servo angles (..., 6) rad for platform poses of ``geometry``, per the paper's eqs. 3-8; vectorised.

    translation (..., 3) m (absolute z); rotation (..., 3, 3), or ``euler`` (..., 3) = (ψ, θ, φ) rad
    intrinsic Z-Y-X. Leading dimensions broadcast. The geometry is required (it only has a default
    because ``rotation`` before it is optional): ``StewartGeometry.prospect()`` is the published one.
    Non-finite or non-rotation input raises KinematicsError; unreachable poses are reported in the
    result, never as NaN.
    """
    if geometry is None:
        raise TypeError(
            "inverse_kinematics() needs the geometry: pass the rig's StewartGeometry "
            "(StewartGeometry.prospect() for the published one)"
        )
    g = geometry
    t = np.asarray(translation, dtype=float)
    if t.shape[-1:] != (3,):
        raise KinematicsError(f"translation must have shape (..., 3), got {t.shape}")
    if (rotation is None) == (euler is None):
        raise KinematicsError("give exactly one of rotation (..., 3, 3) or euler (..., 3)")
    if euler is not None:
        rot_in = np.asarray(euler, dtype=float)
        if rot_in.shape[-1:] != (3,):
            raise KinematicsError(f"euler must have shape (..., 3), got {rot_in.shape}")
        lead = np.broadcast_shapes(t.shape[:-1], rot_in.shape[:-1])
        rot_flat = np.broadcast_to(rot_in, lead + (3,)).reshape(-1, 3)
    else:
        rot_in = np.asarray(rotation, dtype=float)
        if rot_in.shape[-2:] != (3, 3):
            raise KinematicsError(f"rotation must have shape (..., 3, 3), got {rot_in.shape}")
        lead = np.broadcast_shapes(t.shape[:-1], rot_in.shape[:-2])
        rot_flat = np.broadcast_to(rot_in, lead + (3, 3)).reshape(-1, 3, 3)
    t_flat = np.broadcast_to(t, lead + (3,)).reshape(-1, 3)
    n = t_flat.shape[0]

    k, k0 = _ik_linear_map(g)
    k_rot, k_t = k[:9], k[9:]
    c_const = g.rod_length**2 - g.horn_length**2
    lo, hi = g.servo_min, g.servo_max
    angles = np.empty((n, N_LEGS))
    status = np.empty((n, N_LEGS), dtype=np.uint8)
    ratio = np.empty((n, N_LEGS))
    for s in range(0, n, _IK_CHUNK):
        e = min(s + _IK_CHUNK, n)
        tb = t_flat[s:e]
        if not np.all(np.isfinite(tb)):
            raise KinematicsError(f"translation contains NaN or inf at flat pose index {s}..{e - 1}")
        if euler is not None:
            if not np.all(np.isfinite(rot_flat[s:e])):
                raise KinematicsError(f"euler angles contain NaN or inf at flat pose index {s}..{e - 1}")
            rb = euler_zyx_to_matrix(rot_flat[s:e])
        else:
            rb = rot_flat[s:e]
            _check_rotation_block(rb, s)
        lin = rb.reshape(-1, 9) @ k_rot
        lin += tb @ k_t
        lin += k0
        a, b, legs = lin[:, :6], lin[:, 6:12], lin[:, 12:]
        sq = legs * legs
        c = sq[:, :6] + sq[:, 6:12] + sq[:, 12:] - c_const  # eq. 8
        rho2 = a * a + b * b
        d2 = rho2 - c * c
        solvable = d2 >= 0.0  # |C| / sqrt(A² + B²) <= 1
        d = np.sqrt(np.maximum(d2, 0.0))
        # eq. 5 as one atan2: with sin u = C/ρ, cos u = D/ρ, α = u − atan2(B, A), already in (−π, π].
        # Unsolvable legs get D = 0, i.e. the arcsine argument clipped to ±1: their closest approach.
        alpha = np.arctan2(c * a - d * b, d * a + c * b)
        angles[s:e] = alpha
        code = np.where(alpha < lo, np.uint8(LegStatus.BELOW_WINDOW), np.uint8(LegStatus.OK))
        code[alpha > hi] = LegStatus.ABOVE_WINDOW
        code[~solvable] = LegStatus.NO_SOLUTION
        status[s:e] = code
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio[s:e] = np.where(rho2 > 0.0, c / np.sqrt(rho2), np.where(c == 0.0, 0.0, np.inf))
    shape = lead + (N_LEGS,)
    status = status.reshape(shape)
    return StewartIK(angles.reshape(shape), np.all(status == 0, axis=-1), status, ratio.reshape(shape))
