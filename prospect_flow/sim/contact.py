"""Contact in the sim: the end effector against the true scene surface (the mesh, not a camera's cloud).

The scene's triangles become a coal BVH; the end effector's bodies (prospect_flow.kinematics.collision)
are measured against it. A body that crossed the surface entirely lies inside the object, where the
distance to the triangles is positive again: its centre is then under the surface (the first face a
ray straight up from it meets faces up, i.e. is seen from behind), and that counts as contact too.

The sim checks every motion with it (World, SimArm): a :class:`Sweep` walks one motion pose by pose
(straight segments, :class:`Segment`, stepped at most ``STEP_M`` and ``STEP_RAD`` at a time)
and measures only the bodies that may have reached the surface since they were last measured;
:func:`first_contact` finds the first pose in contact along a segment and the last clear one before it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import coal
import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import DriverError
from prospect_flow.kinematics.arm import ArmLink
from prospect_flow.kinematics.collision import Clearance, EndEffectorBodies
from prospect_flow.kinematics.rotations import Pose, matrix_to_rotvec
from prospect_flow.sim.scenes import Scene

__all__ = [
    "STEP_M", "STEP_RAD", "ContactEvent", "ContactStopError", "Motion", "SceneContact", "Segment", "Sweep",
    "first_contact",
]

STEP_M, STEP_RAD = 0.005, 0.05  # a motion is checked at least every 5 mm of tool (or platform) travel and 0.05 rad
_IDENTITY = coal.Transform3s()
_AT_ORIGIN = Pose(np.zeros(3), np.eye(3))
_REQUEST = coal.DistanceRequest()
_UP = np.array([[0.0, 0.0, 1.0]])
_INSIDE_M = -1e-3  # the distance given to a body whose centre went under the surface (at least 1 mm in)
_HORIZON_M = 0.03  # a sweep measures distances up to this; a body farther is measured again once it moved that far
_DEEPER_M = 1e-4  # a body that starts a motion in contact may move on unless it goes this much deeper
_REFINE = 4  # bisections between the last clear pose and the first in contact: 5 mm -> 0.3 mm


class Motion(enum.Enum):
    """What was moving when a contact happened."""

    ARM = "arm"
    PLATFORM = "platform"


@dataclass(frozen=True, slots=True, eq=False)
class ContactEvent:
    """A motion touched the scene: when (sim ns), which body, which obstacle, how deep (m, ≥ 0) where it
    was found, the tool (world) and platform (Stewart base frame) poses there, and what was moving."""

    stamp_ns: int
    body: str
    obstacle: str
    depth_m: float
    tool_pose: Pose
    platform_pose: Pose
    during: Motion

    def describe(self) -> str:
        """E.g. "probe 0.3 mm into the scene during the arm motion"."""
        return f"{self.body} {self.depth_m * 1e3:.1f} mm into the {self.obstacle} during the {self.during.value} motion"


class ContactStopError(DriverError):
    """An arm move ended in a protective stop: it touched the scene (``event``) and stopped before it."""

    def __init__(self, message: str, event: ContactEvent) -> None:
        super().__init__(message)
        self.event = event


class Segment:
    """The straight motion from pose `a` to pose `b`: translation linear, rotation slerped; ``steps``
    (≥ 1) of at most `step_m` of translation and `step_rad` of rotation each."""

    __slots__ = ("a", "b", "steps", "_axis", "_angle", "_delta")

    def __init__(self, a: Pose, b: Pose, *, step_m: float = STEP_M, step_rad: float = STEP_RAD) -> None:
        self.a, self.b = a, b
        self._delta = b.translation - a.translation
        turn = matrix_to_rotvec(b.rotation @ a.rotation.T)
        self._angle = float(np.linalg.norm(turn))
        self._axis = turn / self._angle if self._angle > 0.0 else np.zeros(3)
        length = float(np.linalg.norm(self._delta))
        self.steps = max(1, math.ceil(length / step_m), math.ceil(self._angle / step_rad))

    @property
    def turn_rad(self) -> float:
        """How far the rotation turns along the segment (rad)."""
        return self._angle

    def at(self, f: float) -> Pose:
        """The pose a fraction `f` (0..1) of the way (0 and 1: `a` and `b` themselves)."""
        if f <= 0.0:
            return self.a
        if f >= 1.0:
            return self.b
        x, y, z = self._axis
        k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        angle = f * self._angle  # Rodrigues about the segment's one axis
        turn = np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)
        return Pose(self.a.translation + f * self._delta, turn @ self.a.rotation)


def first_contact(
    check: Callable[[float], Clearance | None], steps: int, *, refine: int = _REFINE
) -> tuple[float, float, Clearance] | None:
    """Walk one segment at f = 1/steps, 2/steps, ..., 1 (its start, f = 0, is the caller's: the motion's
    start or the end of the segment before) with `check(f)` (the contact there, or None); at the first
    pose in contact bisect `refine` times between it and the last clear one. Returns (last clear f,
    contact f, the contact there), or None when the whole segment is clear."""
    lo = 0.0
    for k in range(1, steps + 1):
        f = k / steps
        hit = check(f)
        if hit is None:
            lo = f
            continue
        for _ in range(refine):
            mid = 0.5 * (lo + f)
            touch = check(mid)
            if touch is None:
                lo = mid
            else:
                f, hit = mid, touch
        return lo, f, hit
    return None


class _OnTool:
    """The end effector's bodies in the tool frame for one platform pose and servo angles: ``names``,
    ``shapes``, ``rotations`` (n, 3, 3), ``centres`` (n, 3), and their rows in the _Memory (``rows``)."""

    __slots__ = ("platform", "angles", "names", "shapes", "rotations", "centres", "rows")

    def __init__(self, contact: SceneContact, platform: Pose, angles: np.ndarray | None) -> None:
        self.platform, self.angles = platform, angles
        placed = contact.bodies.placed(_AT_ORIGIN, platform, angles)
        self.names = [name for name, _, _ in placed]
        self.shapes = [contact.bodies.shape(name) for name in self.names]
        self.rotations = np.array([rotation for _, rotation, _ in placed])
        self.centres = np.array([centre for _, _, centre in placed])
        self.rows = contact._memory.rows(contact, self.names, self.shapes)

    def holds(self, platform: Pose, angles: np.ndarray | None) -> bool:
        """Whether these are the bodies for `platform` and `angles`."""
        same = platform is self.platform or (np.array_equal(platform.translation, self.platform.translation)
                                             and np.array_equal(platform.rotation, self.platform.rotation))
        return same and (angles is self.angles or (angles is not None and self.angles is not None
                                                   and np.array_equal(angles, self.angles)))


class _Memory:
    """Every body a sweep has seen, one row each (``rows``): its pivot (3,) in its own frame, the radii
    (m) of balls about it holding the body (``outer``) and inside it (``inner``, 0: unknown); as last
    measured (``seen``): its distance (m), rotation (3, 3) and pivot (3,) in the world. And the end
    effector on the tool (_OnTool) and as last placed: (its _OnTool, tool pose, least margin m, radius m)."""

    __slots__ = ("index", "pivot", "outer", "inner", "seen", "distance", "rotation", "at", "on_tool", "rigid")

    def __init__(self) -> None:
        self.index: dict[str, int] = {}
        self.pivot, self.outer, self.inner = np.zeros((0, 3)), np.zeros(0), np.zeros(0)
        self.seen, self.distance = np.zeros(0, dtype=bool), np.zeros(0)
        self.rotation, self.at = np.zeros((0, 3, 3)), np.zeros((0, 3))
        self.on_tool: _OnTool | None = None
        self.rigid: tuple[_OnTool, Pose, float, float] | None = None

    def rows(self, contact: SceneContact, names: Sequence[str], shapes: Sequence[coal.ShapeBase]) -> np.ndarray:
        """The rows (k,) of these bodies, added when new."""
        new = [(name, shape) for name, shape in zip(names, shapes, strict=True) if name not in self.index]
        if new:
            extents = [contact._extent(name, shape) for name, shape in new]
            for name, _ in new:
                self.index[name] = len(self.index)
            self.pivot = np.concatenate([self.pivot, [np.zeros(3) if p is None else p for p, _, _ in extents]])
            self.outer = np.concatenate([self.outer, [outer for _, outer, _ in extents]])
            self.inner = np.concatenate([self.inner, [inner for _, _, inner in extents]])
            self.seen = np.concatenate([self.seen, np.zeros(len(new), dtype=bool)])
            self.distance = np.concatenate([self.distance, np.zeros(len(new))])
            self.rotation = np.concatenate([self.rotation, np.zeros((len(new), 3, 3))])
            self.at = np.concatenate([self.at, np.zeros((len(new), 3))])
        return np.array([self.index[name] for name in names], dtype=np.int64)


class SceneContact:
    """Clearance of the end effector and the arm to a scene's true surface (m; ≤ 0: contact)."""

    def __init__(self, scene: Scene, bodies: EndEffectorBodies) -> None:
        self.scene, self.bodies = scene, bodies
        mesh = coal.BVHModelOBBRSS()
        vertices = np.asarray(scene.vertices, dtype=np.float64)
        triangles = np.asarray(scene.triangles, dtype=np.int64)
        mesh.beginModel(len(triangles), len(vertices))
        mesh.addVertices(vertices)
        mesh.addTriangles(triangles)
        mesh.endModel()
        self._mesh = mesh
        self._extents: dict[str, tuple[np.ndarray | None, float, float]] = {}  # body -> _extent()
        self._memory = _Memory()  # what the sweeps measured: the scene stands still, so it stays true

    def _under_surface(self, centres: np.ndarray) -> np.ndarray:
        t, face, normal = self.scene.raycaster.cast(centres, np.repeat(_UP, len(centres), axis=0))
        return (face >= 0) & np.isfinite(t) & (normal[:, 2] > 0.0)

    def _placed(
        self, tool_pose: Pose, platform_pose: Pose, servo_angles: ArrayLike | None, arm_links: Sequence[ArmLink]
    ) -> list[tuple[str, coal.ShapeBase, np.ndarray, np.ndarray]]:
        placed = [(name, self.bodies.shape(name), rotation, centre)
                  for name, rotation, centre in self.bodies.placed(tool_pose, platform_pose, servo_angles)]
        placed += [(link.name, link.shape, link.rotation, link.centre) for link in arm_links if link.meets_table]
        return placed

    def _distance(self, shape: coal.ShapeBase, rotation: np.ndarray, centre: np.ndarray, below_m: float) -> float:
        """Distance (m, < 0: penetration) of the placed shape to the mesh, exact below `below_m`, else
        `below_m` (coal keeps the smaller: the bound prunes the search, ~100 times faster for a far link)."""
        result = coal.DistanceResult()
        result.min_distance = below_m
        return float(coal.distance(self._mesh, _IDENTITY, shape, coal.Transform3s(rotation, centre), _REQUEST,
                                   result))

    def _extent(self, name: str, shape: coal.ShapeBase) -> tuple[np.ndarray | None, float, float]:
        """A body's pivot (3,) in its own frame (None: the frame's origin), the radius (m) of a ball about
        the pivot holding the body, and that of a ball about it inside the body (0: not known)."""
        extent = self._extents.get(name)
        if extent is not None:
            return extent
        if isinstance(shape, coal.Capsule):
            extent = (None, float(shape.halfLength + shape.radius), float(shape.radius))
        elif isinstance(shape, coal.Cylinder):
            extent = (None, math.hypot(shape.radius, shape.halfLength), float(min(shape.radius, shape.halfLength)))
        elif isinstance(shape, coal.ConvexBase):  # an arm link's hull: about its centre; faces n·x + offset ≤ 0
            pivot = np.array(shape.center, dtype=float)
            points = np.asarray(shape.points(), dtype=float)
            inner = -(np.asarray(shape.normals(), dtype=float) @ pivot) - np.asarray(shape.offsets()).ravel()
            extent = (pivot, float(np.max(np.linalg.norm(points - pivot, axis=1))), max(float(inner.min()), 0.0))
        else:
            shape.computeLocalAABB()
            extent = (np.array(shape.aabb_center, dtype=float), float(shape.aabb_radius), 0.0)
        self._extents[name] = extent
        return extent

    def sweep(self) -> Sweep:
        """A fresh check of one motion, pose by pose (see Sweep)."""
        return Sweep(self)

    def clearance(
        self, tool_pose: Pose, platform_pose: Pose, servo_angles: ArrayLike | None = None, *,
        arm_links: Sequence[ArmLink] = (),
    ) -> Clearance:
        """The smallest distance between an end-effector body (or an arm link: ArmModel.links at the
        arm's joints) and the scene, and which body. The links mounted on the table (base, shoulder)
        stand on the scene's table: they are left out."""
        placed = self._placed(tool_pose, platform_pose, servo_angles, arm_links)
        inside = self._under_surface(np.array([centre for *_, centre in placed]))
        best = Clearance(math.inf, "", "")
        for (name, shape, rotation, centre), under in zip(placed, inside, strict=True):
            if under:
                return Clearance(_INSIDE_M, name, "scene")  # the whole body went through the surface
            d = coal.distance(self._mesh, _IDENTITY, shape, coal.Transform3s(rotation, centre), _REQUEST,
                              coal.DistanceResult())
            if d < best.distance_m:
                best = Clearance(float(d), name, "scene")
        return best


class Sweep:
    """One motion checked against the scene, pose after pose (:meth:`check`, in the motion's order).

    A body is measured (its distance to the mesh, exact up to 3 cm) only when it may have reached the
    surface since it was last measured: its distance then less how far any of its points can have moved
    (its pivot's displacement + the rotation's change × the body's radius about the pivot) is ≤ 0; the
    others are skipped. While the platform stands still (an arm move) the end effector moves with the
    tool as one rigid body, and while the tool's motion since the end effector was last placed cannot
    have used up its least margin, its bodies are not even placed. A body measured after moving farther
    than its distance then plus its own thickness may have passed through the surface whole: a ray from
    its pivot says whether it is under it. The sweeps of one SceneContact share what they measured (the
    bounds hold between any two placements, whatever moved the body between them), so a body that has
    not moved since an earlier motion is not measured again. The first pose checked is the motion's
    start: a body already in contact there may move on unless it goes deeper (else nothing could back
    out of a contact). ``measured``/``skipped`` count the bodies.
    """

    def __init__(self, contact: SceneContact, *, horizon_m: float = _HORIZON_M) -> None:
        self._contact, self._horizon, self._memory = contact, float(horizon_m), contact._memory
        self._limit: dict[int, float] = {}  # row -> in contact at or below this distance (0 when not here)
        self._started = False
        self.measured = self.skipped = 0

    def check(
        self, tool_pose: Pose, platform_pose: Pose, servo_angles: ArrayLike | None = None, *,
        arm_links: Sequence[ArmLink] = (),
    ) -> Clearance | None:
        """The contact at this pose (the deepest body in contact: distance ≤ 0), or None when clear.
        Arguments as SceneContact.clearance."""
        memory, contact = self._memory, self._contact
        angles = None if servo_angles is None else np.asarray(servo_angles, dtype=float)
        on_tool = memory.on_tool
        if on_tool is None or not on_tool.holds(platform_pose, angles):
            on_tool = memory.on_tool = _OnTool(contact, platform_pose, angles)
        r, t = tool_pose.rotation, tool_pose.translation
        rigid = memory.rigid
        if rigid is not None and rigid[0] is on_tool and _moved(r, t, rigid[1].rotation, rigid[1].translation,
                                                                rigid[3]) < rigid[2]:
            self.skipped += len(on_tool.names)
            names, shapes, rotations, centres, rows = [], [], np.zeros((0, 3, 3)), np.zeros((0, 3)), on_tool.rows[:0]
        else:
            names, shapes, rows = list(on_tool.names), list(on_tool.shapes), on_tool.rows
            rotations, centres = r @ on_tool.rotations, on_tool.centres @ r.T + t
        n_ee = len(names)
        links = [link for link in arm_links if link.meets_table]
        if links:
            link_names, link_shapes = [link.name for link in links], [link.shape for link in links]
            names, shapes = names + link_names, shapes + link_shapes
            rows = np.concatenate([rows, memory.rows(contact, link_names, link_shapes)])
            rotations = np.concatenate([rotations, [link.rotation for link in links]])
            centres = np.concatenate([centres, [link.centre for link in links]])
        if not names:
            self._started = True
            return None
        worst, margins, at = self._measure(names, shapes, rows, rotations, centres)
        if n_ee:
            v = at[:n_ee] - t
            radius = float(np.max(np.sqrt(np.einsum("ij,ij->i", v, v)) + memory.outer[rows[:n_ee]]))
            memory.rigid = (on_tool, tool_pose, float(np.min(margins[:n_ee])), radius)
        self._started = True
        return worst

    def _measure(self, names, shapes, rows, rotations, centres) -> tuple[Clearance | None, np.ndarray, np.ndarray]:
        """The deepest contact among these bodies (rotations (k, 3, 3), centres (k, 3)), each one's margin
        (how far it may still move without touching: its distance less how far it can have moved since
        it was measured), and their pivots (k, 3) in the world."""
        m, contact = self._memory, self._contact
        at = centres + np.einsum("kij,kj->ki", rotations, m.pivot[rows])
        v = at - m.at[rows]
        turn = np.sqrt(np.maximum(3.0 - np.einsum("kij,kij->k", rotations, m.rotation[rows]), 0.0))
        reach = np.sqrt(np.einsum("ki,ki->k", v, v)) + turn * m.outer[rows]
        seen, distance = m.seen[rows], m.distance[rows]
        margins = np.where(seen, distance - reach, 0.0)
        todo = np.flatnonzero(~seen | (margins <= 0.0))
        self.skipped += len(rows) - len(todo)
        if not len(todo):
            return None, margins, at
        ray = ~seen[todo] | (reach[todo] >= distance[todo] + 2.0 * m.inner[rows[todo]])
        under = np.zeros(len(todo), dtype=bool)
        if np.any(ray):
            under[ray] = contact._under_surface(at[todo[ray]])
        worst: Clearance | None = None
        for k, inside in zip(todo.tolist(), under.tolist(), strict=True):
            self.measured += 1
            row = int(rows[k])
            d = _INSIDE_M if inside else contact._distance(shapes[k], rotations[k], centres[k], self._horizon)
            m.seen[row], m.distance[row], m.rotation[row], m.at[row] = True, d, rotations[k], at[k]
            margins[k] = d
            if self._started:  # clear at the start (else measured there): any contact counts
                limit = self._limit.get(row, 0.0)
            else:
                limit = self._limit[row] = min(d, 0.0) - _DEEPER_M if d <= 0.0 else 0.0
            if d <= limit and (worst is None or d < worst.distance_m):
                worst = Clearance(d, names[k], "scene")
        return worst, margins, at


def _moved(rotation: np.ndarray, at: np.ndarray, rotation0: np.ndarray, at0: np.ndarray, radius: float) -> float:
    """How far (m) any point within `radius` of a pivot can have moved when the pivot went from `at0` to
    `at` and the body turned from `rotation0` to `rotation`: |Δpivot| + ‖R − R0‖₂ · radius, with
    ‖R − R0‖₂ = 2 sin(θ/2) = √(3 − tr(R R0ᵀ))."""
    v = at - at0
    turn = math.sqrt(max(3.0 - float(np.vdot(rotation, rotation0)), 0.0))
    return math.sqrt(float(v @ v)) + turn * radius
