"""Contact in the sim: the end effector against the true scene surface (the mesh, not a camera's cloud).

The scene's triangles become a coal BVH; the end effector's bodies (prospect_flow.kinematics.collision)
are measured against it. A body that crossed the surface entirely lies inside the object, where the
distance to the triangles is positive again: its centre is then under the surface (the first face a
ray straight up from it meets faces up, i.e. is seen from behind), and that counts as contact too.
"""

from __future__ import annotations

import math

import coal
import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.kinematics.collision import Clearance, EndEffectorBodies
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.sim.scenes import Scene

__all__ = ["SceneContact"]

_IDENTITY = coal.Transform3s()
_REQUEST = coal.DistanceRequest()
_UP = np.array([[0.0, 0.0, 1.0]])


class SceneContact:
    """Clearance of the end effector to a scene's true surface (m; ≤ 0: contact)."""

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

    def _under_surface(self, centres: np.ndarray) -> np.ndarray:
        t, face, normal = self.scene.raycaster.cast(centres, np.repeat(_UP, len(centres), axis=0))
        return (face >= 0) & np.isfinite(t) & (normal[:, 2] > 0.0)

    def clearance(
        self, tool_pose: Pose, platform_pose: Pose, servo_angles: ArrayLike | None = None
    ) -> Clearance:
        """The smallest distance between an end-effector body and the scene, and which body."""
        placed = self.bodies.placed(tool_pose, platform_pose, servo_angles)
        inside = self._under_surface(np.array([centre for _, _, centre in placed]))
        best = Clearance(math.inf, "", "")
        for (name, rotation, centre), under in zip(placed, inside, strict=True):
            if under:
                return Clearance(-1e-3, name, "scene")  # the whole body went through the surface
            d = coal.distance(self._mesh, _IDENTITY, self.bodies.shape(name), coal.Transform3s(rotation, centre),
                              _REQUEST, coal.DistanceResult())
            if d < best.distance_m:
                best = Clearance(float(d), name, "scene")
        return best
