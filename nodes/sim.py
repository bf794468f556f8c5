"""The simulated rig as one node: one world (prospect_flow.sim.SimRig) behind every device topic.

On hardware each device is its own node; in simulation the devices share one world (the arm pose
changes what the ToF sensors and the spectrometer see), so one process hosts them all, with the
same topics and the same handlers (nodes/devices.py) as the hardware nodes. The rig owns the sim
clock: every device call advances it, and the node publishes it after every reply.

The world checks every motion against the scene's true surface (prospect_flow.sim.world): a motion
that would touch stops short, the lamps go off, and the node publishes a Contact (prospect/safety/contact,
with the ids of the command whose motion it was) right after that command's reply, and the lamps'
state (an unsolicited LampState) when it simulates them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import ConfigError
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.stewart import N_LEGS
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose, to_pose
from prospect_flow.nodes.devices import (
    REFERENCE_COVERS,
    ArmHandler,
    CameraHandler,
    EStop,
    ServoHandler,
    SpectrometerHandler,
    ToFLampHandler,
)
from prospect_flow.runtime.clock import ManualClock
from prospect_flow.runtime.config import Bound, check_settings, setting
from prospect_flow.runtime.node import Node
from prospect_flow.sim.contact import Motion

MIN_REALTIME = 0.01  # 100 wall seconds per sim second: slower, a scan takes days (and time.sleep overflows)


@dataclass(frozen=True, slots=True)
class Params:
    realtime: float = setting(0.0, "pace of the sim clock, like a hardware rig at 1.0; 0: as fast as possible, "
                              f"else at least {MIN_REALTIME}", unit="sim s / wall s",
                              bound=Bound(0, 1000.0, why="faster than that is no pacing: 0 runs as fast as possible"))

    def __post_init__(self) -> None:
        check_settings(self)
        if 0 < self.realtime < MIN_REALTIME:
            raise ConfigError(f"realtime: 0 (as fast as possible) or at least {MIN_REALTIME} (sim seconds per wall "
                              f"second), got {self.realtime!r}")


# device -> what it publishes (its inputs are the keys of its handlers); the moving ones, their contacts
_DEVICE_OUTPUTS = {
    "servo": (topics.SERVO_STATE.key, topics.NODE_ERROR.key_for("servo"), topics.CONTACT.key),
    "tof_lamp": (topics.LAMP_STATE.key, topics.TOF_RANGES.key),
    "spectrometer": (topics.SPECTRUM_RAW.key,),
    "arm": (topics.ARM_STATE.key, topics.TF.key, topics.ARM_POSE.key, topics.CONTACT.key),
    "camera": (topics.CAMERA_POINTS.key, topics.TF.key),
}
_MOTIONS = {Motion.ARM: pb.MOTION_ARM, Motion.PLATFORM: pb.MOTION_PLATFORM}


def _outputs(devices) -> tuple[str, ...]:
    return (*dict.fromkeys(t for d in devices for t in _DEVICE_OUTPUTS[d]), topics.CLOCK.key)


class Sim(Node):
    """Every device of the document whose backend is `sim`, on one world; the other devices run as
    their own nodes (servo, tof_lamp, ...), so the inputs and outputs are those of the simulated ones.
    On such a mixed rig the world follows the hardware: it runs on the wall clock, and the servos and
    the tool stand where the hardware's ServoState and ArmState say (the sim spectrometer then sees
    what the real servos point it at)."""

    name = "sim"
    description = "every device of the document whose backend is sim, on one simulated world with its clock"
    inputs = (
        topics.SERVO_COMMAND.key, topics.LAMP_COMMAND.key, topics.TOF_REQUEST.key, topics.SPECTRUM_REQUEST.key,
        topics.ARM_COMMAND.key, topics.CAMERA_REQUEST.key, topics.ESTOP.key,
    )
    outputs = _outputs(_DEVICE_OUTPUTS)  # every device simulated; narrowed to the simulated ones per rig
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        from prospect_flow.rig.config import sim_world
        from prospect_flow.rig.document import node_document

        rig = node_document(ctx).rig  # the world is [sim]; the platform is [stewart]; the seed is the scan's
        if rig.emulator.enabled:
            raise ConfigError("nodes.sim: this rig is emulated ([emulator]): the emulator holds the world and "
                              "each device node serves its device; remove the sim node")
        simulated = [d for d in _DEVICE_OUTPUTS if rig.section(d).backend.value == "sim"]
        # a mixed rig: the world runs on the wall clock, as the hardware does, and follows its measured state
        self.mixed = len(simulated) < len(_DEVICE_OUTPUTS)
        self.rig = sim_world(rig, seed=ctx.seed, clock=ManualClock(time.time_ns()) if self.mixed else None)
        clock, estop = self.rig.clock, EStop()
        self.estop = estop
        servos = ServoHandler(self.rig.servos, clock, estop, to_angles=self.rig.geometry.servos.to_angles,
                              settle=self.rig.wait_until_settled)
        lamps = ToFLampHandler(self.rig.tof_lamp, clock, estop, warmup_s=rig.tof_lamp.lamp_warmup_s, wait=self.rig.wait)
        covers = REFERENCE_COVERS
        spectrometer = SpectrometerHandler(self.rig.spectrometer, clock,
                                           place_reference=lambda kind: self.rig.place_reference(covers[kind]))
        arm = ArmHandler(self.rig.arm, clock, estop)
        camera = CameraHandler(self.rig.camera, clock, pose=lambda: (self.rig.camera_pose.translation,
                                                                     self.rig.camera_pose.rotation))
        self._origin: tuple[float, int] | None = None
        handlers = {
            "servo": {topics.SERVO_COMMAND.key: servos.on_command},
            "tof_lamp": {topics.LAMP_COMMAND.key: lamps.on_lamp, topics.TOF_REQUEST.key: lamps.on_request},
            "spectrometer": {topics.SPECTRUM_REQUEST.key: spectrometer.on_request},
            "arm": {topics.ARM_COMMAND.key: arm.on_command},
            "camera": {topics.CAMERA_REQUEST.key: camera.on_request},
        }
        if not simulated:
            raise ConfigError("nodes.sim: no device of this rig is simulated (every backend is hardware): "
                              "remove the sim node")
        self.handlers = {topics.ESTOP.key: estop.on_estop}
        for device in simulated:
            self.handlers.update(handlers[device])
        self.following = {}  # what the hardware measured: the world's servos and tool stand there too
        if "servo" not in simulated:
            self.following[topics.SERVO_STATE.key] = self._follow_servos
        if "arm" not in simulated:
            self.following[topics.ARM_STATE.key] = self._follow_arm
        self.inputs, self.outputs = (*self.handlers, *self.following), _outputs(simulated)
        self.lamps_simulated = "tof_lamp" in simulated

    def close(self) -> None:
        self.rig.close()

    def _follow_servos(self, state: pb.ServoState) -> None:
        if len(state.present_rad) == N_LEGS:
            self.rig.world.follow_servos(np.asarray(state.present_rad))

    def _follow_arm(self, state: pb.ArmState) -> None:
        if state.HasField("pose"):
            translation, rotation = from_pose(state.pose)
            self.rig.world.place_tool(Pose(translation, rotation), self.rig.world.arm_joints_rad)

    def on_message(self, topic, msg):
        if self.mixed:
            self.rig.clock.advance_to(time.time_ns())
        follow = self.following.get(topic)
        if follow is not None:
            follow(msg)
            return []
        out = self.handlers[topic](msg)
        out += self._contacts(msg.header)
        now = self.rig.clock.now_ns()
        if self.params.realtime > 0:
            self._pace(now)
        return [*out, (topics.CLOCK.key, pb.Clock(stamp_ns=now, rate=self.params.realtime))]

    def _contacts(self, header: pb.Header) -> list:
        """The contacts the last request's motion made (with its ids, stamped when they happened), then
        the lamps' state: the world switched them off."""
        world = self.rig.world
        out = []
        for event in world.drain_contacts():
            contact = pb.Contact(body=event.body, obstacle=event.obstacle, depth_m=event.depth_m,
                                 during=_MOTIONS[event.during])
            contact.header.CopyFrom(header)
            contact.header.stamp_ns = event.stamp_ns
            to_pose(event.tool_pose.translation, event.tool_pose.rotation, out=contact.tool_pose)
            to_pose(event.platform_pose.translation, event.platform_pose.rotation, out=contact.platform_pose)
            out.append((topics.CONTACT.key, contact))
        if out and self.lamps_simulated:
            lamps = pb.LampState(command_id=0, on=world.lamps_on, output_fraction=1.0 if world.lamps_on else 0.0)
            lamps.header.CopyFrom(header)
            lamps.header.stamp_ns = self.rig.clock.now_ns()
            out.append((topics.LAMP_STATE.key, lamps))
        return out

    def _pace(self, sim_now_ns: int) -> None:
        """Hold the reply until wall time catches up with sim time / realtime (wall pacing only: no
        effect on any sample, so a paced run records the same data as an unpaced one)."""
        if self._origin is None:
            self._origin = (time.monotonic(), sim_now_ns)
        wall0, sim0 = self._origin
        delay = wall0 + (sim_now_ns - sim0) / 1e9 / self.params.realtime - time.monotonic()
        if delay > 0:
            time.sleep(delay)
