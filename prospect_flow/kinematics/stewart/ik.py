"""Stewart inverse kinematics (paper §IV-A, eqs. 3-8), vectorised, and the servo goals it leads to.

A pose is reachable when every leg has a solution inside the servo window, both rod ends of every leg
stay within their misalignment limit, no two rods touch and no rod touches the platform plate (the
geometry module docstring describes the joints; rods are cylinders, the plate a thin disk).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.stewart._rods import EXACT_BELOW as ROD_CLEARANCE_CAP
from prospect_flow.kinematics.stewart._rods import rod_checks, rod_constants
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

    Per leg, for the rod the angles give: the sines of the rod ends' misalignments (the rod's angle out
    of each pin's normal plane; :attr:`horn_misalignment`, :attr:`platform_misalignment` in rad),
    ``rod_clearance`` (m, surface gap to the nearest other rod, capped at 2 mm: exact below; a leg
    without a solution inside the servo window is not counted on either side), ``touching_rod`` (the
    leg 1..6 a rod touches, 0: none) and ``plate_clearance`` (m, to the platform plate, never more than
    the true gap). Negative clearances overlap. ``geometry`` is the geometry solved for.
    """

    angles: np.ndarray
    reachable: np.ndarray
    leg_status: np.ndarray
    ratio: np.ndarray
    horn_misalignment_sin: np.ndarray
    platform_misalignment_sin: np.ndarray
    rod_clearance: np.ndarray
    touching_rod: np.ndarray
    plate_clearance: np.ndarray
    geometry: StewartGeometry = field(repr=False)

    @property
    def horn_misalignment(self) -> np.ndarray:
        """Misalignment (..., 6) rad of each rod's horn end: its angle out of the horn pin's normal plane."""
        return np.arcsin(np.minimum(self.horn_misalignment_sin, 1.0))

    @property
    def platform_misalignment(self) -> np.ndarray:
        """Misalignment (..., 6) rad of each rod's platform end: its angle out of that pin's normal plane."""
        return np.arcsin(np.minimum(self.platform_misalignment_sin, 1.0))

    def failures(self) -> list[LegFailure]:
        """Every failing leg of every pose, in batch order, with the offending value and limit."""
        g = self.geometry
        out = []
        for idx in np.argwhere(self.leg_status != LegStatus.OK):
            *pose, leg = (int(i) for i in idx)
            at = tuple(idx)
            status = LegStatus(int(self.leg_status[at]))
            limit, other = np.nan, 0
            if status is LegStatus.NO_SOLUTION:
                value = abs(self.ratio[at])
            elif status is LegStatus.BALL_JOINT_HORN:
                value = np.arcsin(min(self.horn_misalignment_sin[at], 1.0))
                limit = g.horn_joint_max_misalignment
            elif status is LegStatus.BALL_JOINT_PLATFORM:
                value = np.arcsin(min(self.platform_misalignment_sin[at], 1.0))
                limit = g.platform_joint_max_misalignment
            elif status is LegStatus.ROD_INTERFERENCE:
                value, limit, other = self.rod_clearance[at], 2.0 * g.rod_radius, int(self.touching_rod[at])
            elif status is LegStatus.PLATFORM_INTERFERENCE:
                value = self.plate_clearance[at]
            else:
                value = self.angles[at]
            out.append(LegFailure(tuple(pose), leg + 1, status, float(value), float(limit), other))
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

    # l_i = T + R·p_i − b_i (eqs. 3-4), A_i = 2 l_h l_z and B_i = 2 l_h (cos β_i l_x + sin β_i l_y)
    # (eqs. 6-7), and what the rod checks need, are all linear in the pose entries: one matrix product
    # gives them for a block, legs along the first axis (long inner loops over the poses).
    consts = rod_constants(g)
    c_const = g.rod_length**2 - g.horn_length**2
    lo, hi = g.servo_min, g.servo_max
    angles = np.empty((n, N_LEGS))
    status = np.empty((n, N_LEGS), dtype=np.uint8)
    ratio = np.empty((n, N_LEGS))
    horn_sin = np.empty((N_LEGS, n))  # legs first like the blocks; returned transposed
    platform_sin = np.empty((N_LEGS, n))
    plate_clear = np.empty((N_LEGS, n))
    rod_clear = np.full((n, N_LEGS), ROD_CLEARANCE_CAP)
    touching = np.zeros((n, N_LEGS), dtype=np.int8)
    features = np.empty((12, min(n, _IK_CHUNK)))  # [vec(R) | T] per pose
    for s in range(0, n, _IK_CHUNK):
        e = min(s + _IK_CHUNK, n)
        tb = t_flat[s:e]
        if not np.all(np.isfinite(tb)):
            raise KinematicsError(f"translation contains NaN or inf at flat pose index {s}..{e - 1}")
        x = features[:, : e - s]
        if euler is not None:
            if not np.all(np.isfinite(rot_flat[s:e])):
                raise KinematicsError(f"euler angles contain NaN or inf at flat pose index {s}..{e - 1}")
            _euler_rows(rot_flat[s:e], x[:9])
        else:
            rb = rot_flat[s:e]
            _check_rotation_block(rb, s)
            x[:9] = rb.reshape(-1, 9).T
        x[9:] = tb.T
        lin = consts.k @ x
        lin += consts.k0
        a, b, lx, ly, lz = lin[:6], lin[6:12], lin[12:18], lin[18:24], lin[24:30]
        c = lx * lx + ly * ly + lz * lz - c_const  # eq. 8
        rho2 = a * a + b * b
        d2 = rho2 - c * c
        solvable = d2 >= 0.0  # |C| / sqrt(A² + B²) <= 1
        d = np.sqrt(np.maximum(d2, 0.0))
        # eq. 5 as one atan2: with sin u = C/ρ, cos u = D/ρ, α = u − atan2(B, A), already in (−π, π].
        # Unsolvable legs get D = 0, i.e. the arcsine argument clipped to ±1: their closest approach.
        sin_num, cos_num = c * a - d * b, d * a + c * b
        alpha = np.arctan2(sin_num, cos_num)
        above, below = alpha > hi, alpha < lo
        rods = rod_checks(g, consts, x[:9], lin, sin_num, cos_num, alpha, solvable)
        # the first failing check wins: assigned from the last to the first
        code = np.where(rods.plate_clearance < 0.0, np.uint8(LegStatus.PLATFORM_INTERFERENCE), np.uint8(0))
        legs, cols = rods.rod_legs, rods.rod_cols
        if len(legs):
            rod_clear[s + cols, legs] = rods.rod_clearance
            hit = rods.rod_clearance < 0.0
            touching[s + cols[hit], legs[hit]] = rods.rod_nearest[hit]
            code[legs[hit], cols[hit]] = LegStatus.ROD_INTERFERENCE
        code[rods.platform_sin > consts.sin_platform_limit] = LegStatus.BALL_JOINT_PLATFORM
        code[rods.horn_sin > consts.sin_horn_limit] = LegStatus.BALL_JOINT_HORN
        code[above] = LegStatus.ABOVE_WINDOW
        code[below] = LegStatus.BELOW_WINDOW
        code[~solvable] = LegStatus.NO_SOLUTION
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(rho2 > 0.0, c / np.sqrt(rho2), np.where(c == 0.0, 0.0, np.inf))
        angles[s:e], status[s:e], ratio[s:e] = alpha.T, code.T, r.T
        horn_sin[:, s:e], platform_sin[:, s:e] = rods.horn_sin, rods.platform_sin
        plate_clear[:, s:e] = rods.plate_clearance
    shape = lead + (N_LEGS,)
    status = status.reshape(shape)
    return StewartIK(
        angles.reshape(shape),
        np.all(status == 0, axis=-1),
        status,
        ratio.reshape(shape),
        horn_sin.T.reshape(shape),
        platform_sin.T.reshape(shape),
        rod_clear.reshape(shape),
        touching.reshape(shape),
        plate_clear.T.reshape(shape),
        g,
    )


def _euler_rows(euler: np.ndarray, out: np.ndarray) -> None:
    """vec(R) (9, m) of R = Rz(ψ) Ry(θ) Rx(φ) for Euler angles (m, 3), as ``euler_zyx_to_matrix``."""
    cz, cy, cx = np.cos(euler.T)
    sz, sy, sx = np.sin(euler.T)
    np.multiply(cz, cy, out=out[0])
    np.multiply(cz * sy, sx, out=out[1])
    out[1] -= sz * cx
    np.multiply(cz * sy, cx, out=out[2])
    out[2] += sz * sx
    np.multiply(sz, cy, out=out[3])
    np.multiply(sz * sy, sx, out=out[4])
    out[4] += cz * cx
    np.multiply(sz * sy, cx, out=out[5])
    out[5] -= cz * sx
    np.negative(sy, out=out[6])
    np.multiply(cy, sx, out=out[7])
    np.multiply(cy, cx, out=out[8])

