"""Planner: depth camera cloud -> preprocessing -> object cloud + viewpoint plan (Algorithm 1).

The camera cloud arrives with its pose in the arm base frame (foxglove PointCloud.pose), so
everything the planner publishes is in the arm base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import PlanningError
from prospect_flow.kinematics.chain import tool_rotation
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import cloud_points_in_frame, point_cloud, to_pose
from prospect_flow.planning.preprocess import PreprocessConfig, preprocess
from prospect_flow.planning.viewpoints import DropReason, PlanConfig, PlanMode, plan_viewpoints
from prospect_flow.rig.document import node_document
from prospect_flow.runtime.node import Node

ERRORS = topics.NODE_ERROR.key_for("planner")


@dataclass(frozen=True, slots=True)
class Params:
    mode: str = "normal"  # normal | three-axis | no-rotation
    voxel_m: float = 0.05  # paper's sparse scans: 5 cm
    scan_distance_m: float = 0.03
    cloud_voxel_m: float = 0.002  # resolution of the object cloud the 4D cloud is built on
    crop_min_z_m: float = -1.0  # camera points below this (arm base frame) are discarded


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


_DROPS = {DropReason.UNREACHABLE: pb.DROP_STEWART_UNREACHABLE}


class Planner(Node):
    name = "planner"
    inputs = (topics.CAMERA_POINTS.key,)
    outputs = (topics.OBJECT_CLOUD.key, topics.PLAN.key, ERRORS)
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.geometry = node_document(ctx).rig.stewart  # reachability of every viewpoint

    def on_message(self, topic, msg):
        p = self.params
        stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
        header = pb.Header(stamp_ns=stamp, frame_id=msg.frame_id)
        try:
            points = cloud_points_in_frame(msg)
            points = points[points[:, 2] >= p.crop_min_z_m]
            clean = preprocess(points, config=PreprocessConfig())
            obj = _voxel(clean.points, p.cloud_voxel_m)
            # the arm point sits the platform's home height above the tip (kinematics.chain), where
            # the paper's Algorithm 1 abstracts the Stewart platform as a 5 cm offset
            home = (0.0, 0.0, float(self.geometry.neutral_height))
            config = PlanConfig(voxel_size_m=p.voxel_m, scan_distance_m=p.scan_distance_m, mode=PlanMode(p.mode),
                                arm_offset_m=home, stewart_home_m=home)
            plan = plan_viewpoints(obj, config=config, geometry=self.geometry)
        except (PlanningError, ValueError) as e:
            return [self.error(pb.ERROR_PLANNING_FAILED, f"planning failed: {e}", header)]
        return [
            (topics.OBJECT_CLOUD.key, point_cloud(obj, stamp_ns=stamp, frame_id=msg.frame_id)),
            (topics.PLAN.key, self._plan_message(plan, header)),
        ]

    def _plan_message(self, plan, header: pb.Header) -> pb.ViewpointPlan:
        out = pb.ViewpointPlan(mode=plan.mode.value, voxel_m=self.params.voxel_m,
                               scan_distance_m=self.params.scan_distance_m, coverage=float(plan.coverage))
        out.header.CopyFrom(header)
        for i in range(len(plan)):
            vp = out.viewpoints.add(index=i, feasible=True)
            vp.header.CopyFrom(header)
            vp.header.viewpoint_index = i
            s = plan.downsampled[plan.indices[i]]
            vp.surface_point.x, vp.surface_point.y, vp.surface_point.z = (float(v) for v in s)
            n = plan.normals[i]
            vp.normal.x, vp.normal.y, vp.normal.z = (float(v) for v in n)
            to_pose(plan.tips[i], probe_rotation(plan.probe_axes[i]), out=vp.probe_pose)
            to_pose(plan.arm_positions_m[i], tool_rotation(plan.arm_rotations[i]), out=vp.arm_pose)  # tool frame
            to_pose(plan.stewart_translations_m[i], plan.stewart_rotations[i], out=vp.stewart_pose)
        for d in plan.dropped:
            vp = out.viewpoints.add(index=len(out.viewpoints), feasible=False, drop=_DROPS[d.reason],
                                    detail=str(d.detail or d.reason.value))
            s = plan.downsampled[d.index]
            vp.surface_point.x, vp.surface_point.y, vp.surface_point.z = (float(v) for v in s)
        return out
