"""Kinematics: Stewart platform (IK, FK, workspace, servo ticks), ToF surface normal, pose metrics,
end-effector clearance to the object (coal).

The names below are re-exported lazily (PEP 562): importing one submodule, such as the Stewart
geometry a scan document needs, does not import the others (scipy's metrics, the ToF fits). The arm
model (pinocchio) lives in :mod:`prospect_flow.kinematics.arm`.
"""

from prospect_flow._lazy import lazy_exports

_EXPORTS = {
    "Clearance": "prospect_flow.kinematics.collision",
    "EndEffectorBodies": "prospect_flow.kinematics.collision",
    "ObjectOccupancy": "prospect_flow.kinematics.collision",
    "clearance": "prospect_flow.kinematics.collision",
    "PoseErrorStats": "prospect_flow.kinematics.metrics",
    "pose_error_stats": "prospect_flow.kinematics.metrics",
    "position_rmse": "prospect_flow.kinematics.metrics",
    "quaternion_error": "prospect_flow.kinematics.metrics",
    "rotation_error": "prospect_flow.kinematics.metrics",
    "Pose": "prospect_flow.kinematics.rotations",
    "euler_zyx_to_matrix": "prospect_flow.kinematics.rotations",
    "matrix_to_euler_zyx": "prospect_flow.kinematics.rotations",
    "LegStatus": "prospect_flow.kinematics.stewart",
    "PoseBox": "prospect_flow.kinematics.stewart",
    "ServoCalibration": "prospect_flow.kinematics.stewart",
    "StewartGeometry": "prospect_flow.kinematics.stewart",
    "StewartIK": "prospect_flow.kinematics.stewart",
    "StewartUnreachableError": "prospect_flow.kinematics.stewart",
    "forward_kinematics": "prospect_flow.kinematics.stewart",
    "goal_ticks": "prospect_flow.kinematics.stewart",
    "inverse_kinematics": "prospect_flow.kinematics.stewart",
    "neutral_pose": "prospect_flow.kinematics.stewart",
    "raise_if_unreachable": "prospect_flow.kinematics.stewart",
    "workspace": "prospect_flow.kinematics.stewart",
    "EstimateReason": "prospect_flow.kinematics.tof",
    "SurfaceEstimate": "prospect_flow.kinematics.tof",
    "SurfaceEstimateError": "prospect_flow.kinematics.tof",
    "ToFLayout": "prospect_flow.kinematics.tof",
    "VL53L4CDStatus": "prospect_flow.kinematics.tof",
    "estimate_surface": "prospect_flow.kinematics.tof",
    "match_surface": "prospect_flow.kinematics.tof",
}

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)

