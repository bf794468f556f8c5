"""Arm kinematics with pinocchio: UR3 model, FK, damped least-squares IK with joint limits, reachability,
and a coal collision check of the arm links against an object's convex hull.

The only module of the package that imports pinocchio (coal: here and in kinematics.collision). The
tool frame is the Stewart base, a fixed offset from the arm flange (``tool0``). The end effector's own
collision geometry is kinematics.collision's.
"""

from __future__ import annotations

import importlib.metadata
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from prospect_flow.errors import ConfigError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.rotations import Pose, as_rotation_matrix

__all__ = ["UR3_HOME_RAD", "ArmIKResult", "ArmLink", "ArmLinks", "ArmModel", "Feasibility", "convex_hull",
           "ur3_urdf_path"]

# the UR3's usual start: shoulder and elbow at right angles, the flange pointing down (the sim's home)
UR3_HOME_RAD = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

_UR3_URDF = Path("ur_description") / "urdf" / "ur3_robot.urdf"
_TWO_PI = 2.0 * math.pi
_RZ_PI = np.diag([-1.0, -1.0, 1.0])  # the URDF's base_link -> the UR controller's base frame


def ur3_urdf_path() -> Path:
    """Path of the UR3 URDF shipped by example-robot-data (its cmeel wheel, a conda or robotpkg install)."""
    roots = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        roots.append(Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))))
    except importlib.metadata.PackageNotFoundError:
        pass
    roots += [
        Path(sys.prefix) / "share" / "example-robot-data" / "robots",
        Path("/opt/openrobots/share/example-robot-data/robots"),
    ]
    for root in roots:
        if (root / _UR3_URDF).is_file():
            return root / _UR3_URDF
    raise ConfigError(
        f"arm.urdf: UR3 URDF not found under {[str(r) for r in roots]}; "
        "install example-robot-data or pass urdf_path="
    )


def convex_hull(points: ArrayLike) -> coal.ConvexBase:
    """Convex hull (coal) of an object's points (n, 3) m in the arm base frame, for collision checks."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 4 or not np.all(np.isfinite(pts)):
        raise KinematicsError(f"a convex hull needs at least 4 finite points (n, 3), got shape {pts.shape}")
    vec = coal.StdVec_Vec3s()
    vec.extend(list(pts))
    try:
        return coal.Convex.convexHull(vec, False, "")
    except (RuntimeError, ValueError) as e:
        raise KinematicsError(f"convex hull failed (points coplanar or degenerate?): {e}") from e


def _link_hulls(geom: pin.GeometryModel) -> list[tuple[str, coal.ShapeBase | None, int]]:
    """(link name, convex hull of its mesh or None for a primitive, parent joint) per geometry object."""
    hulls = []
    for obj in geom.geometryObjects:
        name = obj.name.removesuffix("_0")
        shape = None
        if isinstance(obj.geometry, coal.BVHModelBase):
            shape = convex_hull(np.asarray(obj.geometry.vertices(), dtype=float))
        hulls.append((name, shape, int(obj.parentJoint)))
    return hulls


@dataclass(frozen=True, slots=True, eq=False)
class ArmLink:
    """One arm link's collision body placed at a joint vector: ``name`` ("arm forearm_link"), ``shape``
    (the convex hull of its collision mesh: a superset of the mesh, so distances err on the safe
    side), ``rotation`` (3, 3) and ``centre`` (3,) of the shape's frame in the arm base frame, and
    whether the table counts as an obstacle for it (not for the links mounted on it: base, shoulder)."""

    name: str
    shape: coal.ShapeBase
    rotation: np.ndarray
    centre: np.ndarray
    meets_table: bool


@dataclass(frozen=True, slots=True, eq=False)
class ArmLinks:
    """The links of :class:`ArmLink` at n joint vectors at once: ``names``, ``shapes``, ``meets_table``
    (L,) and ``rotations`` (n, L, 3, 3), ``centres`` (n, L, 3) (ArmModel.links_many)."""

    names: tuple[str, ...]
    shapes: tuple[coal.ShapeBase, ...]
    meets_table: tuple[bool, ...]
    rotations: np.ndarray
    centres: np.ndarray

    @classmethod
    def of(cls, links: list[ArmLink]) -> ArmLinks:
        """One pose's links (ArmModel.links) as a batch of one."""
        return cls(tuple(k.name for k in links), tuple(k.shape for k in links), tuple(k.meets_table for k in links),
                   np.array([[k.rotation for k in links]]).reshape(1, -1, 3, 3),
                   np.array([[k.centre for k in links]]).reshape(1, -1, 3))


@dataclass(frozen=True, slots=True, eq=False)
class Feasibility:
    """Whether an arm tool pose is usable: ``q`` (6,) rad when feasible, else the reason."""

    feasible: bool
    q: np.ndarray | None
    reason: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class ArmIKResult:
    """Arm IK outcome: joints ``q`` (6,) rad, final errors (m, rad), iterations used, reason if failed."""

    q: np.ndarray
    success: bool
    position_error: float
    rotation_error: float
    iterations: int
    reason: str = ""

    def raise_if_failed(self) -> np.ndarray:
        """The joint vector if IK succeeded, else UnreachablePoseError with the reason."""
        if not self.success:
            raise UnreachablePoseError(f"arm pose unreachable: {self.reason}")
        return self.q


class ArmModel:
    """A pinocchio arm model with a tool frame (the Stewart base) rigidly attached to its flange."""

    __slots__ = ("_analytic", "_data", "_flange_offset", "_geom", "_geom_data", "_hulls", "_model", "lower",
                 "tool_frame", "upper")

    def __init__(
        self,
        model: pin.Model,
        *,
        flange_frame: str = "tool0",
        tool_offset: Pose | None = None,
        collision_model: pin.GeometryModel | None = None,
        analytic: object | None = None,
    ):
        """`analytic`: a closed-form solver of the arm's flange pose (ur_analytic_ik's ``ur3`` module:
        ``inverse_kinematics(T (4, 4)) -> [q (6,)]``, in the UR controller's base frame, π about z from
        the URDF's base_link); None: damped least squares only."""
        if not model.existFrame(flange_frame):
            raise ConfigError(f"arm.flange_frame: no frame {flange_frame!r} in the model")
        offset = tool_offset or Pose(np.zeros(3), np.eye(3))
        model = pin.Model(model)
        flange_id = model.getFrameId(flange_frame)
        flange = model.frames[flange_id]
        placement = flange.placement * pin.SE3(offset.rotation, offset.translation)
        self.tool_frame = model.addFrame(
            pin.Frame("stewart_base", flange.parentJoint, flange_id, placement, pin.FrameType.OP_FRAME)
        )
        self._model = model
        self._data = model.createData()
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self._flange_offset = pin.SE3(offset.rotation, offset.translation).inverse()  # tool -> flange
        self._analytic = analytic
        self._geom = collision_model
        self._geom_data = None if collision_model is None else collision_model.createData()
        self._hulls = None if collision_model is None else _link_hulls(collision_model)

    @classmethod
    def ur3(
        cls,
        *,
        tool_offset: Pose | None = None,
        urdf_path: str | Path | None = None,
        collision: bool = False,
    ) -> ArmModel:
        """The UR3 of example-robot-data (a UR3, not the paper's UR3e: link lengths differ by < 2 cm).

        ``collision`` also loads the links' collision meshes for :meth:`collisions`.
        """
        path = Path(urdf_path) if urdf_path is not None else ur3_urdf_path()
        try:
            model = pin.buildModelFromUrdf(str(path))
            geom = None
            if collision:
                # URDF meshes are package://example-robot-data/...: the package dir is above the robots dir.
                share = next((p.parent for p in path.parents if p.name == "example-robot-data"), path.parent)
                geom = pin.buildGeomFromUrdf(model, str(path), pin.COLLISION, package_dirs=[str(share)])
        except (ValueError, RuntimeError) as e:
            raise ConfigError(f"arm.urdf: cannot load {path}: {e}") from e
        import ur_analytic_ik

        return cls(model, tool_offset=tool_offset, collision_model=geom, analytic=ur_analytic_ik.ur3)

    @property
    def nq(self) -> int:
        """Number of joints."""
        return int(self._model.nq)

    def _tool(self, q: np.ndarray) -> pin.SE3:
        pin.forwardKinematics(self._model, self._data, q)
        return pin.updateFramePlacement(self._model, self._data, self.tool_frame)

    def forward(self, q: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Tool frame pose (translation (..., 3) m, rotation (..., 3, 3)) for joints q (..., 6) rad."""
        qs = np.asarray(q, dtype=float)
        if qs.shape[-1:] != (self.nq,):
            raise KinematicsError(f"joint vector must have shape (..., {self.nq}), got {qs.shape}")
        flat = qs.reshape(-1, self.nq)
        t = np.empty((flat.shape[0], 3))
        r = np.empty((flat.shape[0], 3, 3))
        for i, qi in enumerate(flat):
            m = self._tool(qi)
            t[i], r[i] = m.translation, m.rotation
        return t.reshape(qs.shape[:-1] + (3,)), r.reshape(qs.shape[:-1] + (3, 3))

    def joint_positions(self, q: ArrayLike) -> np.ndarray:
        """Origins (6, 3) m of the joints in the arm base frame at joints q (6,) rad."""
        pin.forwardKinematics(self._model, self._data, np.asarray(q, dtype=float))
        return np.array([m.translation for m in self._data.oMi[1:]])

    def within_limits(self, q: ArrayLike) -> np.ndarray:
        """Whether joint vectors (..., 6) rad lie inside the model's joint limits."""
        qs = np.asarray(q, dtype=float)
        return np.all((qs >= self.lower) & (qs <= self.upper), axis=-1)

    def inverse(
        self,
        translation: ArrayLike,
        rotation: ArrayLike,
        *,
        q0: ArrayLike | None = None,
        position_tol: float = 1e-5,
        rotation_tol: float = 1e-4,
        damping: float = 1e-6,
        max_iter: int = 100,
        restarts: int = 8,
        seed: int = 0,
    ) -> ArmIKResult:
        """Joints (6,) rad putting the tool frame at translation (3,) m, rotation (3, 3), by damped LSQ.

        With a closed-form solver (the UR3's): its solutions within the joint limits, the one
        closest to ``q0`` (default the model's neutral configuration) first, each checked by this
        model's forward kinematics (refined by least squares from there if it is off by more than
        the tolerances); none: unreachable (the closed form finds every solution). Without one:
        from ``q0``, then from ``restarts`` seeded random configurations, joints clamped to their
        limits at every step. Success means within ``position_tol`` m and ``rotation_tol`` rad
        (geodesic).
        """
        t_des = np.asarray(translation, dtype=float)
        r_des = as_rotation_matrix(rotation, name="arm target rotation")
        if t_des.shape != (3,) or r_des.shape != (3, 3) or not np.all(np.isfinite(t_des)):
            raise KinematicsError("arm IK takes one finite target: translation (3,), rotation (3, 3)")
        target = pin.SE3(r_des, t_des)
        start = pin.neutral(self._model) if q0 is None else np.asarray(q0, dtype=float)
        if start.shape != (self.nq,):
            raise KinematicsError(f"q0 must have shape ({self.nq},), got {start.shape}")
        if self._analytic is not None:
            return self._closed_form(target, start, position_tol, rotation_tol, damping, max_iter)
        rng = np.random.default_rng(seed)
        # Random restarts within ±π: the UR joints' ±2π range only adds equivalent configurations.
        lo, hi = np.maximum(self.lower, -math.pi), np.minimum(self.upper, math.pi)
        best = None
        total = 0
        for attempt in range(restarts + 1):
            q = np.clip(start, self.lower, self.upper) if attempt == 0 else rng.uniform(lo, hi)
            q, pos_err, rot_err, iters = self._solve(q, target, position_tol, rotation_tol, damping, max_iter)
            total += iters
            if best is None or pos_err + 0.1 * rot_err < best[1] + 0.1 * best[2]:
                best = (q, pos_err, rot_err)
            if pos_err < position_tol and rot_err < rotation_tol:
                return ArmIKResult(q, True, pos_err, rot_err, total)
        q, pos_err, rot_err = best
        return ArmIKResult(
            q,
            False,
            pos_err,
            rot_err,
            total,
            f"no joint solution within limits after {restarts + 1} starts "
            f"(best {pos_err * 1e3:.2f} mm, {rot_err:.4f} rad)",
        )

    def _closed_form(self, target: pin.SE3, start: np.ndarray, pos_tol: float, rot_tol: float, damping: float,
                     max_iter: int) -> ArmIKResult:
        flange = target * self._flange_offset
        ur_base = np.eye(4)
        ur_base[:3, :3] = _RZ_PI @ flange.rotation
        ur_base[:3, 3] = _RZ_PI @ flange.translation
        solutions = self._analytic.inverse_kinematics(ur_base)
        candidates: list[np.ndarray] = []
        if solutions:
            # joints are periodic: each solution (in ±π) at its 2π-equivalent nearest the start, within limits
            qs = np.array(solutions, dtype=float)
            qs = qs[np.isfinite(qs).all(axis=1)]
            qs = qs + _TWO_PI * np.round((start - qs) / _TWO_PI)
            qs = np.where(qs > self.upper, qs - _TWO_PI, np.where(qs < self.lower, qs + _TWO_PI, qs))
            qs = qs[((qs >= self.lower) & (qs <= self.upper)).all(axis=1)]
            candidates = list(qs[np.argsort(((qs - start) ** 2).sum(axis=1), kind="stable")])
        total, best = 0, None
        for q in candidates:
            q, pos_err, rot_err, iters = self._solve(q, target, pos_tol, rot_tol, damping, max_iter)
            total += iters
            if pos_err < pos_tol and rot_err < rot_tol:
                return ArmIKResult(q, True, pos_err, rot_err, total)
            if best is None or pos_err < best[1]:
                best = (q, pos_err, rot_err)
        if best is None:
            return ArmIKResult(start.copy(), False, math.inf, math.inf, total,
                               f"no closed-form solution within the joint limits ({len(solutions)} outside them)"
                               if solutions else "out of the arm's reach (no closed-form solution)")
        q, pos_err, rot_err = best
        return ArmIKResult(q, False, pos_err, rot_err, total, f"closed-form solutions off by {pos_err * 1e3:.2f} mm, "
                           f"{rot_err:.4f} rad")

    def _solve(
        self, q: np.ndarray, target: pin.SE3, pos_tol: float, rot_tol: float, damping: float, max_iter: int
    ) -> tuple[np.ndarray, float, float, int]:
        model, data = self._model, self._data
        pos_err = rot_err = math.inf
        for it in range(1, max_iter + 1):
            current = self._tool(q)
            err_m = current.actInv(target)
            pos_err = float(np.linalg.norm(target.translation - current.translation))
            rot_err = float(np.linalg.norm(pin.log3(err_m.rotation)))
            if pos_err < pos_tol and rot_err < rot_tol:
                return q, pos_err, rot_err, it
            err = pin.log6(err_m).vector
            jac = pin.computeFrameJacobian(model, data, q, self.tool_frame, pin.LOCAL)
            jac = pin.Jlog6(err_m.inverse()) @ jac
            # Levenberg-Marquardt damping λ = λ0 + |e|² (Sugihara 2011): robust far, fast near the goal.
            lam = damping + float(err @ err)
            step = jac.T @ np.linalg.solve(jac @ jac.T + lam * np.eye(6), err)
            # At most 0.5 rad per joint per iteration keeps the linearisation honest far from the goal.
            step *= min(1.0, 0.5 / max(np.max(np.abs(step)), 1e-300))
            q = np.clip(pin.integrate(model, q, step), self.lower, self.upper)
        return q, pos_err, rot_err, max_iter

    def reachable(self, translation: ArrayLike, rotation: ArrayLike, **ik_options: object) -> np.ndarray:
        """Whether each tool pose (translations (..., 3) m, rotations (..., 3, 3)) has an IK solution."""
        t = np.asarray(translation, dtype=float)
        r = np.asarray(rotation, dtype=float)
        lead = np.broadcast_shapes(t.shape[:-1], r.shape[:-2])
        t = np.broadcast_to(t, lead + (3,)).reshape(-1, 3)
        r = np.broadcast_to(r, lead + (3, 3)).reshape(-1, 3, 3)
        ok = np.array([self.inverse(ti, ri, **ik_options).success for ti, ri in zip(t, r, strict=True)])
        return ok.reshape(lead)

    def solve_along(
        self, translations: ArrayLike, rotations: ArrayLike, q0: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Joints (n, 6) rad of tool poses (translations (n, 3) m, rotations (n, 3, 3)) taken in order, as
        a Cartesian move takes them: each the closed-form solution nearest the one before (`q0` before
        the first), and whether one exists (n,) (where none does the previous joints stand in). Needs
        the closed-form solver (ArmModel.ur3)."""
        if self._analytic is None:
            raise ConfigError("arm: solve_along needs a closed-form solver (ArmModel.ur3)")
        t = np.asarray(translations, dtype=float).reshape(-1, 3)
        r = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
        off_r, off_t = self._flange_offset.rotation, self._flange_offset.translation
        ur = np.zeros((len(t), 4, 4))
        ur[:, :3, :3] = _RZ_PI @ r @ off_r  # tool -> flange, in the UR base frame
        ur[:, :3, 3] = (t + r @ off_t) @ _RZ_PI.T
        ur[:, 3, 3] = 1.0
        qs, ok = np.empty((len(t), self.nq)), np.zeros(len(t), dtype=bool)
        q = np.asarray(q0, dtype=float)
        for i in range(len(t)):
            found = self._analytic.inverse_kinematics(ur[i])
            if found:
                cand = np.array(found, dtype=float)
                cand = cand + _TWO_PI * np.round((q - cand) / _TWO_PI)
                inside = ((cand >= self.lower) & (cand <= self.upper)).all(axis=1) & np.isfinite(cand).all(axis=1)
                if inside.any():
                    cand = cand[inside]
                    q, ok[i] = cand[int(np.argmin(((cand - q) ** 2).sum(axis=1)))], True
            qs[i] = q
        return qs, ok

    def links(self, q: ArrayLike) -> list[ArmLink]:
        """The links' collision bodies (convex hulls of their meshes) at joints q (6,) rad, base first.

        The flange's placeholder box (``ee_link``, 1 cm) is left out: the end effector's own bodies
        (kinematics.collision) stand there."""
        qv = np.asarray(q, dtype=float)
        if qv.shape != (self.nq,):
            raise KinematicsError(f"joint vector must be {self.nq} finite numbers (rad), got {qv.tolist()}")
        batch = self.links_many(qv[None])
        return [ArmLink(name, shape, rot, centre, table) for name, shape, table, rot, centre in
                zip(batch.names, batch.shapes, batch.meets_table, batch.rotations[0], batch.centres[0], strict=True)]

    def links_many(self, qs: ArrayLike) -> ArmLinks:
        """:meth:`links` at joint vectors qs (n, 6) rad, as arrays (joints 0 and 1, the base and the
        shoulder, stand on the table: every other link meets it)."""
        if self._hulls is None:
            raise ConfigError("arm.collision: model loaded without collision meshes; use ArmModel.ur3(collision=True)")
        q = np.asarray(qs, dtype=float).reshape(-1, self.nq)
        if not np.all(np.isfinite(q)):
            raise KinematicsError("joint vectors must be finite (rad)")
        kept = [k for k, (_, shape, _) in enumerate(self._hulls) if shape is not None]
        rot, centre = np.empty((len(q), len(kept), 3, 3)), np.empty((len(q), len(kept), 3))
        placements = self._geom_data.oMg
        for i, qi in enumerate(q):
            pin.updateGeometryPlacements(self._model, self._data, self._geom, self._geom_data, qi)
            for j, k in enumerate(kept):  # copied: pinocchio's placements are views, overwritten at the next q
                m = placements[k]
                rot[i, j], centre[i, j] = m.rotation, m.translation
        names = tuple(f"arm {self._hulls[k][0]}" for k in kept)
        return ArmLinks(names, tuple(self._hulls[k][1] for k in kept), tuple(self._hulls[k][2] > 1 for k in kept),
                        rot, centre)

    def collisions(self, q: ArrayLike, hull: coal.ConvexBase, *, margin: float = 0.0) -> list[str]:
        """Names of the arm links (collision objects) within ``margin`` m of ``hull`` at joints q (6,)."""
        if self._geom is None:
            raise ConfigError(
                "arm.collision: model loaded without collision meshes; use ArmModel.ur3(collision=True)"
            )
        qv = np.asarray(q, dtype=float)
        pin.updateGeometryPlacements(self._model, self._data, self._geom, self._geom_data, qv)
        request = coal.CollisionRequest()
        request.security_margin = margin
        identity = coal.Transform3s()
        hits = []
        for obj, placement in zip(self._geom.geometryObjects, self._geom_data.oMg, strict=True):
            result = coal.CollisionResult()
            tf = coal.Transform3s(placement.rotation, placement.translation)
            if coal.collide(obj.geometry, tf, hull, identity, request, result) > 0:
                hits.append(obj.name)
        return hits

    def feasibility(
        self,
        translation: ArrayLike,
        rotation: ArrayLike,
        *,
        hull: coal.ConvexBase | None = None,
        margin: float = 0.0,
        **ik_options: object,
    ) -> Feasibility:
        """IK for one tool pose, then (if ``hull`` is given) a collision check; infeasible with a reason."""
        res = self.inverse(translation, rotation, **ik_options)
        if not res.success:
            return Feasibility(False, None, f"unreachable: {res.reason}")
        if hull is not None:
            hits = self.collisions(res.q, hull, margin=margin)
            if hits:
                return Feasibility(False, None, f"arm collides with the object hull: {', '.join(hits)}")
        return Feasibility(True, res.q)
