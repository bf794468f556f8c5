"""Arm node: the robot arm of the scan document's [arm] backend (a UR arm over RTDE, or sim).

ArmCommand -> the tool frame moved (speed and acceleration limits from the config), ArmState with
the measured pose, or the reason it was refused. An e-stop calls stop() at once and refuses every
command until released; any fault stops the arm too. Closing stops it and the RTDE script.

    prospect node arm --config scan.toml
"""

from __future__ import annotations

from prospect_flow import topics
from prospect_flow.nodes.devices import ArmHandler, DeviceNode, Handlers


class ArmNode(DeviceNode):
    name = "arm"
    description = "the robot arm of the document's [arm] backend (a UR arm over RTDE, or sim)"
    inputs = (topics.ARM_COMMAND.key, topics.ESTOP.key)
    urgent_inputs = (topics.ESTOP.key,)  # stops a move in progress (URArm.stop() is thread-safe)
    outputs = (topics.ARM_STATE.key, topics.TF.key, topics.ARM_POSE.key, topics.NODE_ERROR.key_for("arm"))

    def bind(self) -> Handlers:
        self.handler = ArmHandler(self.backend.device, self.clock, self.estop)
        return {topics.ARM_COMMAND.key: self.handler.on_command}

    def make_safe(self, request):
        self.backend.device.stop()
        return []
