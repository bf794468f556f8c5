"""Rotary-servo Stewart platform: geometry, IK (paper §IV-A), numerical FK, workspace, servo ticks, config.

Modules, each importing only those above it: ``failures`` (why a leg fails), ``servos`` (angle ⇄
tick mapping), ``config`` (the ``[stewart]`` table), ``geometry`` (StewartGeometry, the published
one), ``ik``, ``fk``, ``workspace``. Every function takes the geometry explicitly:
``StewartGeometry.prospect()`` is the published PROSPECT one.
"""

from prospect_flow.kinematics.stewart.config import ServoTable, StewartTable
from prospect_flow.kinematics.stewart.failures import LegFailure, LegStatus, StewartUnreachableError
from prospect_flow.kinematics.stewart.fk import forward_kinematics
from prospect_flow.kinematics.stewart.geometry import StewartGeometry, neutral_pose
from prospect_flow.kinematics.stewart.ik import StewartIK, goal_ticks, inverse_kinematics, raise_if_unreachable
from prospect_flow.kinematics.stewart.servos import (
    N_LEGS,
    PROSPECT_DIRECTION,
    RAD_PER_TICK,
    TICKS_CENTRE,
    TICKS_PER_REV,
    ServoCalibration,
)
from prospect_flow.kinematics.stewart.workspace import PoseBox, WorkspaceReport, workspace

__all__ = [
    "N_LEGS",
    "PROSPECT_DIRECTION",
    "RAD_PER_TICK",
    "TICKS_CENTRE",
    "TICKS_PER_REV",
    "LegFailure",
    "LegStatus",
    "PoseBox",
    "ServoCalibration",
    "ServoTable",
    "StewartGeometry",
    "StewartIK",
    "StewartTable",
    "StewartUnreachableError",
    "WorkspaceReport",
    "forward_kinematics",
    "goal_ticks",
    "inverse_kinematics",
    "neutral_pose",
    "raise_if_unreachable",
    "workspace",
]
