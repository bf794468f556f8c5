"""Kinematics: platform pose -> servo goals by IK (refusing unreachable poses), and present servo
angles -> measured platform pose by FK.

Nothing unreachable and nothing outside the tick window is ever published as a servo command: the
refusal goes to `prospect/node/kinematics/error` (ERROR_UNREACHABLE_POSE) with every failing leg named.
Nor is a pose whose straight path from the measured one leaves the workspace or jumps between IK
branches (kinematics.stewart.path_reachable): the servos would swing through it on the way. The
platform's play and dead-band can leave it standing up to ~1 cm off the pose commanded, and so just
outside the modelled workspace (a ball joint at 30.9° of 30°, after a tilted correction): from there
every path would fail at its first step and the platform could never be moved again. Its servos go
from the goals last commanded, a pose checked when it was commanded: the path is then checked from it.
"""

from __future__ import annotations

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.stewart import forward_kinematics, goal_ticks, inverse_kinematics
from prospect_flow.kinematics.stewart.path import path_reachable
from prospect_flow.messages import pb, set_repeated
from prospect_flow.messages.geometry import frame_transform, from_pose, to_pose
from prospect_flow.rig.document import node_document
from prospect_flow.runtime.node import Node, NoParams

ERRORS = topics.NODE_ERROR.key_for("kinematics")


class Kinematics(Node):
    name = "kinematics"
    description = "platform pose -> servo goals by IK (unreachable poses refused); servo angles -> measured pose by FK"
    inputs = (topics.STEWART_TARGET.key, topics.SERVO_STATE.key)
    outputs = (topics.SERVO_COMMAND.key, topics.STEWART_MEASURED.key, topics.TF.key, ERRORS)
    Params = NoParams  # the geometry and servo calibration are the scan document's [stewart]

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.geometry = node_document(ctx).rig.stewart
        self.commands = 0
        self.last_pose: tuple[np.ndarray, np.ndarray] | None = None
        self.measured: tuple[np.ndarray, np.ndarray] | None = None  # the platform now (FK of the present angles)

    def on_message(self, topic, msg):
        if topic == topics.STEWART_TARGET.key:
            return [self._command(msg)]
        out = self._measured(msg)
        if out[0] != topics.STEWART_MEASURED.key:
            return [out]
        # the measured platform for Foxglove: tool -> platform
        tf = frame_transform("tool", "platform", *from_pose(out[1].pose), stamp_ns=out[1].header.stamp_ns)
        return [out, (topics.TF.key, tf)]

    def _command(self, target: pb.StewartPose):
        translation, rotation = from_pose(target.pose)
        try:
            result = inverse_kinematics(translation, rotation, self.geometry)
            ticks = goal_ticks(result, self.geometry)
            if self.measured is not None:
                path, start = path_reachable(self.measured, (translation, rotation), self.geometry), "measured"
                if path.first_failure == 0 and self.last_pose is not None:  # it stands outside (module docstring)
                    path, start = path_reachable(self.last_pose, (translation, rotation), self.geometry), "commanded"
                if not path.reachable:
                    raise KinematicsError(f"the path from the {start} pose leaves the workspace: {path.reason}")
        except KinematicsError as e:
            return self.error(pb.ERROR_UNREACHABLE_POSE, f"refused platform pose: {e}", target.header)
        self.commands += 1
        cmd = pb.ServoCommand(command_id=self.commands)
        cmd.header.CopyFrom(target.header)
        set_repeated(cmd.goal_rad, result.angles)
        set_repeated(cmd.goal_ticks, ticks)
        cmd.pose.CopyFrom(target)
        self.last_pose = (translation, rotation)
        return topics.SERVO_COMMAND.key, cmd

    def _measured(self, state: pb.ServoState):
        angles = self.geometry.servos.to_angles(np.asarray(state.present_ticks, dtype=np.int64))
        try:
            translation, rotation = forward_kinematics(angles, self.geometry, guess=self.last_pose)
        except KinematicsError as e:
            return self.error(pb.ERROR_NO_FK_SOLUTION, f"no platform pose for the present angles: {e}", state.header)
        self.measured = (translation, rotation)
        out = pb.StewartPose()
        out.header.CopyFrom(state.header)
        to_pose(translation, rotation, out=out.pose)
        return topics.STEWART_MEASURED.key, out
