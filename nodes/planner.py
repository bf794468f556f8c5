"""Planner: depth camera cloud -> preprocessing -> object cloud + viewpoint plan (Algorithm 1).

The camera cloud arrives with its pose in the arm base frame (foxglove PointCloud.pose), so
everything the planner publishes is in the arm base frame. Viewpoints are kept `clearance_m` clear
of everything the camera saw off the table (and of the table): see `occupancy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import ConfigError, KinematicsError, PlanningError
from prospect_flow.kinematics.chain import tool_rotation
from prospect_flow.kinematics.collision import EndEffectorBodies, ObjectOccupancy
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import cloud_points_in_frame, from_pose, point_cloud, to_pose
from prospect_flow.planning.motions import MotionConfig, Route, plan_route
from prospect_flow.planning.preprocess import PreprocessConfig, PreprocessResult, preprocess
from prospect_flow.planning.viewpoints import DropReason, PlanConfig, PlanMode, plan_viewpoints
from prospect_flow.rig.document import node_document
from prospect_flow.runtime.config import Bound, check_settings, setting
from prospect_flow.runtime.node import Node

ERRORS = topics.NODE_ERROR.key_for("planner")


MAX_CELLS_BEHIND = 100  # cells filled behind every point seen: memory grows with the camera's points × this
_REACH = "the UR3e reaches 0.5 m"  # so no distance the probe keeps or retreats is longer


@dataclass(frozen=True, slots=True)
class Params:
    mode: str = setting("arm-assisted", "arm-assisted: the arm tilts the Stewart base toward the normal, the "
                        "platform the rest (measured best on every scene); normal: Algorithm 1, arm vertical; "
                        "three-axis (normals up), no-rotation: the paper's ablations",
                        choices=tuple(m.value for m in PlanMode))
    voxel_m: float = setting(0.05, "one viewpoint per voxel of this size (paper's sparse scans: 5 cm)",
                             bound=Bound(1e-3, 1.0, positive=True,
                                         why="one viewpoint per voxel: the paper's are 1 and 5 cm"))
    scan_distance_m: float = setting(0.03, "probe tip to surface along its normal at every viewpoint",
                                     bound=Bound(hi=0.5, positive=True, why=_REACH))
    # finer than the depth camera's ~1 mm noise only multiplies the points
    cloud_voxel_m: float = setting(0.002, "resolution of the object cloud the 4D cloud is built on",
                                   bound=Bound(1e-4, 1.0, positive=True, why="a larger cell holds the whole scene"))
    crop_min_z_m: float = setting(-1.0, "camera points below this height (arm base frame) are discarded",
                                  bound=Bound(-10.0, 10.0, why="the scene is within metres of the arm base"))
    clearance_m: float = setting(0.005, "least distance of the end effector to what the camera saw",
                                 bound=Bound(0, 0.1, why="the probe stands 3 cm from the surface: a wider margin "
                                             "leaves no viewpoint"))
    occupancy_resolution_m: float = setting(0.005, "cell size of the occupancy of what the camera saw",
                                            bound=Bound(1e-3, 0.1, positive=True, why="the platform's radius is 65 mm"))
    occupancy_behind_m: float = setting(0.05, "counted occupied behind every point seen (its hidden side)",
                                        bound=Bound(0, 0.5, why="no object on the table is deeper"))
    order: str = setting("travel", "travel: nearest neighbour + 2-opt on the arm's transit time | plan: Algorithm "
                         "1's order", choices=("travel", "plan"))
    standoff_m: float = setting(0.05, "the arm retreats this far along the probe axis before a transit",
                                bound=Bound(hi=0.5, positive=True, why=_REACH))

    def __post_init__(self) -> None:
        check_settings(self)
        cells = self.occupancy_behind_m / self.occupancy_resolution_m
        if cells > MAX_CELLS_BEHIND:
            raise ConfigError(f"occupancy_behind_m: {self.occupancy_behind_m!r} m is {cells:.0f} cells of "
                              f"occupancy_resolution_m behind every point seen, at most {MAX_CELLS_BEHIND} "
                              "(memory): shorten it or coarsen the cells")


def probe_rotation(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z is `axis` (unit), x chosen deterministically orthogonal to it."""
    z = axis / np.linalg.norm(axis)
    seed = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = seed - (seed @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _voxel(points: np.ndarray, size: float) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pcd.voxel_down_sample(size).points)


def occupancy(points: np.ndarray, clean: PreprocessResult, camera: np.ndarray, params: Params) -> ObjectOccupancy:
    """What the end effector must keep clear of: every camera point (N, 3) that preprocessing kept
    before it chose the object's cluster (off the table plane, statistical outliers and flying pixels
    removed: the object and anything else in view), filled behind along the rays from `camera` (3,),
    and the table below that plane. A plane more than 10° from level is no table: then every finite
    point counts."""
    finite = np.all(np.isfinite(points), axis=1)
    table_z = None
    keep = finite
    if clean.plane_model is not None and abs(clean.plane_model[2]) >= _LEVEL_COS:
        n, d = clean.plane_model[:3], clean.plane_model[3]
        centre = clean.points.mean(axis=0)
        table_z = -float(n[0] * centre[0] + n[1] * centre[1] + d) / float(n[2])  # under the object
        if clean.denoised is not None:
            keep = np.zeros(len(points), dtype=bool)
            keep[clean.denoised] = True
        else:
            with np.errstate(invalid="ignore"):
                keep = finite & (np.sign(n[2]) * (points @ n + d) > PreprocessConfig().plane_distance_m)
    return ObjectOccupancy.from_cloud(points[keep], camera, resolution_m=params.occupancy_resolution_m,
                                      behind_m=params.occupancy_behind_m, table_z_m=table_z)


def _xyz(out, v: np.ndarray) -> None:
    out.x, out.y, out.z = (float(c) for c in v)


_LEVEL_COS = math.cos(math.radians(10.0))
_DROPS = {DropReason.UNREACHABLE: pb.DROP_STEWART_UNREACHABLE, DropReason.COLLISION: pb.DROP_COLLISION,
          DropReason.ARM_UNREACHABLE: pb.DROP_ARM_UNREACHABLE}


class Planner(Node):
    name = "planner"
    description = "depth camera cloud -> object cloud, occupancy and the viewpoint plan (Algorithm 1)"
    inputs = (topics.CAMERA_POINTS.key,)
    outputs = (topics.OBJECT_CLOUD.key, topics.OCCUPANCY.key, topics.PLAN.key, ERRORS)
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.geometry = node_document(ctx).rig.stewart  # reachability of every viewpoint
        self.bodies = EndEffectorBodies.from_geometry(self.geometry)

    def on_message(self, topic, msg):
        p = self.params
        stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
        header = pb.Header(stamp_ns=stamp, frame_id=msg.frame_id)
        try:
            points = cloud_points_in_frame(msg)
            points = points[points[:, 2] >= p.crop_min_z_m]
            clean = preprocess(points, config=PreprocessConfig())
            obj = _voxel(clean.points, p.cloud_voxel_m)
            seen = occupancy(points, clean, from_pose(msg.pose)[0], p)
            # the arm point sits the platform's home height above the tip (kinematics.chain), where
            # the paper's Algorithm 1 abstracts the Stewart platform as a 5 cm offset
            home = (0.0, 0.0, float(self.geometry.neutral_height))
            config = PlanConfig(voxel_size_m=p.voxel_m, scan_distance_m=p.scan_distance_m, mode=PlanMode(p.mode),
                                arm_offset_m=home, stewart_home_m=home, clearance_m=p.clearance_m)
            plan = plan_viewpoints(obj, config=config, geometry=self.geometry, occupancy=seen)
            # a transit over the object keeps the whole end effector above it: the tool (Stewart base)
            # stands the platform's height and the scan distance above the probe tip's
            trip = plan_route(plan, seen, self.bodies, self.geometry, travel=p.order == "travel",
                              config=MotionConfig(standoff_m=p.standoff_m, clearance_m=p.clearance_m),
                              top_z_m=float(obj[:, 2].max()) + p.scan_distance_m + home[2])
        except (PlanningError, KinematicsError, ValueError) as e:
            return [self.error(pb.ERROR_PLANNING_FAILED, f"planning failed: {e}", header)]
        return [
            (topics.OBJECT_CLOUD.key, point_cloud(obj, stamp_ns=stamp, frame_id=msg.frame_id)),
            (topics.OCCUPANCY.key, seen.to_message(header, p.clearance_m)),
            (topics.PLAN.key, self._plan_message(plan, trip, header)),
        ]

    def _plan_message(self, plan, trip: Route, header: pb.Header) -> pb.ViewpointPlan:
        out = pb.ViewpointPlan(mode=plan.mode.value, voxel_m=self.params.voxel_m,
                               scan_distance_m=self.params.scan_distance_m, coverage=float(plan.coverage))
        out.header.CopyFrom(header)
        for i, path in zip(trip.order, trip.paths, strict=True):  # in visiting order, the path into each
            vp = out.viewpoints.add(index=len(out.viewpoints), feasible=True)
            vp.header.CopyFrom(header)
            vp.header.viewpoint_index = vp.index
            for translation, rotation in path:
                to_pose(translation, rotation, out=vp.approach.add())
            _xyz(vp.surface_point, plan.downsampled[plan.indices[i]])
            _xyz(vp.normal, plan.normals[i])
            to_pose(plan.tips[i], probe_rotation(plan.probe_axes[i]), out=vp.probe_pose)
            to_pose(plan.arm_positions_m[i], tool_rotation(plan.arm_rotations[i]), out=vp.arm_pose)  # tool frame
            to_pose(plan.stewart_translations_m[i], plan.stewart_rotations[i], out=vp.stewart_pose)
        for i in trip.blocked:
            vp = out.viewpoints.add(index=len(out.viewpoints), feasible=False, drop=pb.DROP_PATH_BLOCKED,
                                    detail=f"no path from the viewpoint before clears the object by "
                                           f"{self.params.clearance_m * 1e3:g} mm (direct or over the top)")
            _xyz(vp.surface_point, plan.downsampled[plan.indices[i]])
        for d in plan.dropped:
            vp = out.viewpoints.add(index=len(out.viewpoints), feasible=False, drop=_DROPS[d.reason],
                                    detail=str(d.detail or d.reason.value))
            _xyz(vp.surface_point, plan.downsampled[d.index])
        return out
