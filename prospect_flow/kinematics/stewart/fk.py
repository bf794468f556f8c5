"""Stewart forward kinematics: damped Newton on the six rod-length equations, vectorised."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import as_rotation_matrix, rotvec_to_matrix
from prospect_flow.kinematics.stewart.geometry import StewartGeometry, neutral_pose
from prospect_flow.kinematics.stewart.servos import N_LEGS

__all__ = ["forward_kinematics"]


def forward_kinematics(
    angles: ArrayLike,
    geometry: StewartGeometry,
    guess: tuple[ArrayLike, ArrayLike] | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """Platform pose (translation (..., 3) m, rotation (..., 3, 3)) of ``geometry`` for servo angles (..., 6) rad.

    Damped Newton on the six rod-length equations |T + R·p_i − h_i(α_i)| = l_a, from ``guess``
    (translation, rotation; default the neutral pose), vectorised over leading dimensions. Angles
    outside the servo window are accepted (backlash simulation). Raises KinematicsError if a pose
    does not converge to ``tol`` m.
    """
    g = geometry
    a = np.asarray(angles, dtype=float)
    if a.shape[-1:] != (N_LEGS,) or not np.all(np.isfinite(a)):
        raise KinematicsError(f"servo angles must be finite with shape (..., 6), got shape {a.shape}")
    lead = a.shape[:-1]
    tips = g.horn_tips(a)
    t0, r0 = neutral_pose(g) if guess is None else guess
    t = np.array(np.broadcast_to(np.asarray(t0, dtype=float), lead + (3,)))
    r = np.array(np.broadcast_to(as_rotation_matrix(r0, name="guess rotation"), lead + (3, 3)))
    p = g.platform_anchors
    rod2 = g.rod_length**2
    err = np.full(lead, np.inf)
    for _ in range(max_iter):
        rp = np.swapaxes(r @ p.T, -1, -2)  # (..., 6, 3)
        d = t[..., None, :] + rp - tips
        dist2 = np.sum(d * d, axis=-1)
        err = np.max(np.abs(np.sqrt(dist2) - g.rod_length), axis=-1)
        if np.all(err < tol):
            break
        # d|d|²/dT = 2d; for R ← exp([ω]) R, d|d|²/dω = 2 (R·p) × d.
        jac = 2.0 * np.concatenate([d, np.cross(rp, d)], axis=-1)
        res = dist2 - rod2
        try:
            step = np.linalg.solve(jac, -res[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = (np.linalg.pinv(jac) @ -res[..., None])[..., 0]
        # Trust region: at most 10 mm and 0.2 rad per iteration keeps Newton on the guessed branch.
        scale = np.minimum(
            1.0,
            np.minimum(
                0.01 / np.maximum(np.linalg.norm(step[..., :3], axis=-1), 1e-300),
                0.2 / np.maximum(np.linalg.norm(step[..., 3:], axis=-1), 1e-300),
            ),
        )
        step = step * scale[..., None]
        t = t + step[..., :3]
        r = rotvec_to_matrix(step[..., 3:]) @ r
    bad = ~(err < tol)
    if np.any(bad):
        where = np.argwhere(np.atleast_1d(bad))[:5].tolist()
        raise KinematicsError(
            f"Stewart FK did not converge to {tol:g} m at poses {where} (worst rod error "
            f"{np.nanmax(np.atleast_1d(err)):.3g} m); try a guess closer to the expected pose"
        )
    # Re-orthonormalise the accumulated product of small rotations.
    u, _, vt = np.linalg.svd(r)
    return t, u @ vt
