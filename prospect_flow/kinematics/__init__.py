"""Kinematics: Stewart platform (IK, FK, workspace, servo ticks), ToF surface normal, pose metrics.

The arm model (pinocchio) lives in :mod:`prospect_flow.kinematics.arm` and is not imported here, so
importing this package stays light.
"""

from prospect_flow.kinematics.metrics import (
    PoseErrorStats,
    pose_error_stats,
    position_rmse,
    quaternion_error,
    rotation_error,
)
from prospect_flow.kinematics.rotations import Pose, euler_zyx_to_matrix, matrix_to_euler_zyx
from prospect_flow.kinematics.stewart import (
    LegStatus,
    PoseBox,
    ServoCalibration,
    StewartGeometry,
    StewartIK,
    StewartUnreachableError,
    forward_kinematics,
    goal_ticks,
    inverse_kinematics,
    neutral_pose,
    raise_if_unreachable,
    workspace,
)
from prospect_flow.kinematics.tof import (
    EstimateReason,
    SurfaceEstimate,
    SurfaceEstimateError,
    ToFLayout,
    VL53L4CDStatus,
    estimate_surface,
    match_surface,
)

__all__ = [
    "EstimateReason",
    "LegStatus",
    "Pose",
    "PoseBox",
    "PoseErrorStats",
    "ServoCalibration",
    "StewartGeometry",
    "StewartIK",
    "StewartUnreachableError",
    "SurfaceEstimate",
    "SurfaceEstimateError",
    "ToFLayout",
    "VL53L4CDStatus",
    "estimate_surface",
    "euler_zyx_to_matrix",
    "forward_kinematics",
    "goal_ticks",
    "inverse_kinematics",
    "match_surface",
    "matrix_to_euler_zyx",
    "neutral_pose",
    "pose_error_stats",
    "position_rmse",
    "quaternion_error",
    "raise_if_unreachable",
    "rotation_error",
    "workspace",
]
