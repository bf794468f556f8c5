"""Continuity: whether the platform can move in a straight line from where it is to a pose, staying
inside the workspace (every check of the IK) and on one IK branch all the way."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import as_rotation_matrix, matrix_to_rotvec, rotvec_to_matrix
from prospect_flow.kinematics.stewart.failures import StewartUnreachableError
from prospect_flow.kinematics.stewart.fk import forward_kinematics
from prospect_flow.kinematics.stewart.geometry import StewartGeometry
from prospect_flow.kinematics.stewart.ik import StewartIK, inverse_kinematics
from prospect_flow.kinematics.stewart.servos import N_LEGS

__all__ = ["StewartPath", "path_reachable"]

_BRANCH_TOL = 1e-6  # rad: present angles this close to the IK of their FK pose are on the IK's branch
_REFINE = 30  # halvings of a step whose servo move is too large: a jump that survives them is a branch change


@dataclass(frozen=True, slots=True, eq=False)
class StewartPath:
    """A straight platform path checked step by step: poses ``translations`` (n, 3) m and ``rotations``
    (n, 3, 3) from the start (step 0) to the target (step n − 1), and ``ik`` of every step.

    ``first_failure`` is the first step that leaves the workspace or changes IK branch, None if none;
    ``reason`` says why ("" if reachable).
    """

    translations: np.ndarray
    rotations: np.ndarray
    ik: StewartIK
    first_failure: int | None
    reason: str

    @property
    def reachable(self) -> bool:
        """Every step inside the workspace, on one IK branch."""
        return self.first_failure is None

    @property
    def angles(self) -> np.ndarray:
        """Servo angles (n, 6) rad of every step."""
        return self.ik.angles

    def raise_if_unreachable(self) -> np.ndarray:
        """Angles (n, 6) rad of every step, or StewartUnreachableError naming the step and why."""
        if self.first_failure is None:
            return self.ik.angles
        step = self.first_failure
        failures = [f for f in self.ik.failures() if f.pose == (step,)] if step < len(self.ik.angles) else []
        raise StewartUnreachableError(
            f"Stewart path unreachable at step {step} of {len(self.translations) - 1}: {self.reason}", tuple(failures)
        )


def path_reachable(
    start: ArrayLike | tuple[ArrayLike, ArrayLike],
    target: tuple[ArrayLike, ArrayLike],
    geometry: StewartGeometry,
    *,
    step_m: float = 1e-3,
    step_rad: float = 0.01,
    max_servo_step_rad: float = 0.1,
) -> StewartPath:
    """Check the straight path from ``start`` to ``target`` = (translation (3,) m, rotation (3, 3)).

    ``start`` is the present servo angles (6,) rad (their pose by FK from the neutral pose, which must
    give these angles back: else they are on another IK branch) or a pose (translation, rotation).
    Translation moves linearly, rotation about one fixed axis; steps are at most ``step_m`` and
    ``step_rad`` apart. Every step must pass every IK check, and no servo may move more than
    ``max_servo_step_rad`` between steps unless halving the step shrinks that move (a continuous,
    fast move, not a jump between IK branches).
    """
    if not (step_m > 0.0 and step_rad > 0.0 and max_servo_step_rad > 0.0):
        raise KinematicsError(
            f"path steps must be positive, got step_m={step_m}, step_rad={step_rad}, "
            f"max_servo_step_rad={max_servo_step_rad}"
        )
    g = geometry
    present = None
    if isinstance(start, tuple) and len(start) == 2:
        t0, r0 = np.asarray(start[0], dtype=float), as_rotation_matrix(start[1], name="start rotation")
    else:
        present = np.asarray(start, dtype=float)
        if present.shape != (N_LEGS,):
            raise KinematicsError(
                f"start must be servo angles (6,) rad or a (translation, rotation) pose, got shape {present.shape}"
            )
        t0, r0 = forward_kinematics(present, g)
    t1, r1 = np.asarray(target[0], dtype=float), as_rotation_matrix(target[1], name="target rotation")
    if t0.shape != (3,) or t1.shape != (3,) or r0.shape != (3, 3) or r1.shape != (3, 3):
        raise KinematicsError("path_reachable() takes single poses: translation (3,) m, rotation (3, 3)")
    turn = matrix_to_rotvec(r0.T @ r1)
    distance, angle = float(np.linalg.norm(t1 - t0)), float(np.linalg.norm(turn))
    n = max(1, math.ceil(distance / step_m), math.ceil(angle / step_rad))
    s = np.linspace(0.0, 1.0, n + 1)
    translations, rotations = _along(t0, r0, t1, turn, s)
    ik = inverse_kinematics(translations, rotations, g)

    def result(step: int | None, reason: str) -> StewartPath:
        return StewartPath(translations, rotations, ik, step, reason)

    if present is not None:
        off = np.abs(ik.angles[0] - present)
        if ik.reachable[0] and np.max(off) > _BRANCH_TOL:
            leg = int(np.argmax(off))
            return result(0, f"the present servo angles are on another IK branch (leg {leg + 1} is "
                             f"{math.degrees(off[leg]):.2f}° from the IK of their pose)")
    failing = np.flatnonzero(~ik.reachable)
    last = int(failing[0]) if len(failing) else n + 1  # steps before this one are all reachable
    moves = np.max(np.abs(np.diff(ik.angles[:last], axis=0)), axis=-1) if last > 1 else np.empty(0)
    for k in np.flatnonzero(moves > max_servo_step_rad):
        jump = _jump(t0, r0, t1, turn, g, s[k], s[k + 1], max_servo_step_rad)
        if jump is not None:
            return result(int(k) + 1, jump)
    if len(failing):
        step = int(failing[0])
        reasons = "; ".join(f.describe().removeprefix(f"pose ({step},) ") for f in ik.failures() if f.pose == (step,))
        return result(step, reasons)
    return result(None, "")


def _along(
    t0: np.ndarray, r0: np.ndarray, t1: np.ndarray, turn: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Poses at fractions ``s`` (k,) of the straight path: translations (k, 3), rotations (k, 3, 3)."""
    return t0 + s[:, None] * (t1 - t0), r0 @ rotvec_to_matrix(s[:, None] * turn)


def _jump(
    t0: np.ndarray,
    r0: np.ndarray,
    t1: np.ndarray,
    turn: np.ndarray,
    g: StewartGeometry,
    lo: float,
    hi: float,
    limit: float,
) -> str | None:
    """Why the servos jump between fractions lo and hi of the path, or None if halving shrinks the move."""
    for _ in range(_REFINE):
        mid = (lo + hi) / 2.0
        t, r = _along(t0, r0, t1, turn, np.array([lo, mid, hi]))
        ik = inverse_kinematics(t, r, g)
        if not ik.reachable[1]:
            return "leaves the workspace between steps: " + "; ".join(
                f.describe().removeprefix("pose (1,) ") for f in ik.failures() if f.pose == (1,)
            )
        first, second = np.abs(ik.angles[1] - ik.angles[0]), np.abs(ik.angles[2] - ik.angles[1])
        move = max(float(np.max(first)), float(np.max(second)))
        if move <= limit / 2.0:
            return None
        lo, hi = (lo, mid) if np.max(first) >= np.max(second) else (mid, hi)
    angles = inverse_kinematics(*_along(t0, r0, t1, turn, np.array([lo, hi])), g).angles
    leg = int(np.argmax(np.abs(angles[1] - angles[0])))
    move = abs(angles[1, leg] - angles[0, leg])
    return f"servo {leg + 1} jumps between IK branches ({move:.3f} rad between poses {hi - lo:.1e} of the path apart)"
