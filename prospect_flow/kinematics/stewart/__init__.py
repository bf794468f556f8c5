"""Rotary-servo Stewart platform: geometry, IK (paper §IV-A), numerical FK, workspace, servo ticks, config.

Modules, each importing only those above it: ``failures`` (why a leg fails), ``servos`` (angle ⇄
tick mapping), ``config`` (the ``[stewart]`` table), ``geometry`` (StewartGeometry, the published
one), ``_rods`` (the rod-end, rod–rod and rod–plate checks), ``ik``, ``fk``, ``reach`` (the
workspace), ``path`` (continuity of a straight move). Every function takes the geometry explicitly:
``StewartGeometry.prospect()`` is the published PROSPECT one.
"""

from prospect_flow._lazy import lazy_exports

# name -> submodule; loaded on first use (PEP 562), so the geometry a scan document needs comes
# without IK/FK and their scipy rotations
_EXPORTS = {
    "ServoTable": "prospect_flow.kinematics.stewart.config",
    "StewartTable": "prospect_flow.kinematics.stewart.config",
    "LegFailure": "prospect_flow.kinematics.stewart.failures",
    "LegStatus": "prospect_flow.kinematics.stewart.failures",
    "StewartUnreachableError": "prospect_flow.kinematics.stewart.failures",
    "forward_kinematics": "prospect_flow.kinematics.stewart.fk",
    "StewartGeometry": "prospect_flow.kinematics.stewart.geometry",
    "neutral_pose": "prospect_flow.kinematics.stewart.geometry",
    "StewartIK": "prospect_flow.kinematics.stewart.ik",
    "goal_ticks": "prospect_flow.kinematics.stewart.ik",
    "inverse_kinematics": "prospect_flow.kinematics.stewart.ik",
    "raise_if_unreachable": "prospect_flow.kinematics.stewart.ik",
    "N_LEGS": "prospect_flow.kinematics.stewart.servos",
    "PROSPECT_DIRECTION": "prospect_flow.kinematics.stewart.servos",
    "RAD_PER_TICK": "prospect_flow.kinematics.stewart.servos",
    "TICKS_CENTRE": "prospect_flow.kinematics.stewart.servos",
    "TICKS_PER_REV": "prospect_flow.kinematics.stewart.servos",
    "ServoCalibration": "prospect_flow.kinematics.stewart.servos",
    "StewartPath": "prospect_flow.kinematics.stewart.path",
    "path_reachable": "prospect_flow.kinematics.stewart.path",
    "PoseBox": "prospect_flow.kinematics.stewart.reach",
    "WorkspaceReport": "prospect_flow.kinematics.stewart.reach",
    "workspace": "prospect_flow.kinematics.stewart.reach",
}

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)

