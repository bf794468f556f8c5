"""Device handlers: bind one backend (a driver or a sim device, see drivers/protocols.py) to its
request and reply topics. Device nodes compose them; the sim node composes all five on one rig.

Every reply copies the request's header (scan, viewpoint, acquisition ids) and is stamped with the
device's clock (sim time in the sim, wall time on hardware) when the sample was taken. A device
fault becomes a reply that says so, or an event; an e-stop refuses every actuator command.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from google.protobuf.message import Message

from prospect_flow import topics
from prospect_flow.drivers.protocols import Arm, DepthCamera, ServoBus, Spectrometer, ToFLampBoard
from prospect_flow.errors import DriverError, GoalRefusedError, KinematicsError, ProspectError
from prospect_flow.messages import pb, set_repeated
from prospect_flow.messages.geometry import from_pose, point_cloud, to_pose
from prospect_flow.runtime.clock import Clock, WallClock
from prospect_flow.runtime.node import Node, NoParams

log = logging.getLogger(__name__)

Reply = tuple[str, object]
Handlers = dict[str, Callable[[Message], list[Reply]]]


def _stamped(msg, request_header: pb.Header, clock: Clock):
    msg.header.CopyFrom(request_header)
    msg.header.stamp_ns = clock.now_ns()
    return msg


class EStop:
    """Shared e-stop state: engaged by any EStop(engaged=True) until released.

    Handlers register what must happen at once when it engages (lamps off, arm stop); every action
    runs even if an earlier one failed, and the replies they return are published."""

    def __init__(self) -> None:
        self.engaged = False
        self.reason = ""
        self._actions: list[Callable[[pb.EStop], list[Reply]]] = []

    def on_engage(self, action: Callable[[pb.EStop], list[Reply]]) -> None:
        self._actions.append(action)

    def on_estop(self, msg: pb.EStop) -> list[Reply]:
        self.engaged, self.reason = msg.engaged, msg.reason
        if not msg.engaged:
            return []
        out, errors = [], []
        for action in self._actions:
            try:
                out.extend(action(msg))
            except DriverError as e:
                errors.append(str(e))
        if errors:
            raise DriverError("e-stop: " + "; ".join(errors))
        return out


class ServoHandler:
    def __init__(
        self,
        backend: ServoBus,
        clock: Clock,
        estop: EStop,
        *,
        to_angles: Callable | None = None,
        settle: Callable[[], None] | None = None,
    ) -> None:
        self.backend, self.clock, self.estop = backend, clock, estop
        self.to_angles = to_angles
        self.settle = settle  # waits until the move is over; the state reply is the settled one

    def on_command(self, cmd: pb.ServoCommand) -> list[Reply]:
        if self.estop.engaged:
            return [self._event(cmd.header, f"servo command {cmd.command_id} refused: e-stop ({self.estop.reason})",
                                pb.ERROR_ESTOP)]
        try:
            self.backend.write_goal_ticks(np.asarray(cmd.goal_ticks, dtype=np.int64))
            if self.settle is not None:
                self.settle()
            return [self._state(cmd.header, cmd.command_id)]
        except GoalRefusedError as e:
            return [self._event(cmd.header, f"servo command {cmd.command_id} refused: {e}", pb.ERROR_GOAL_REFUSED)]
        except (DriverError, KinematicsError) as e:
            return [self._event(cmd.header, f"servo command {cmd.command_id} failed: {e}")]

    def _state(self, header: pb.Header, command_id: int) -> Reply:
        ticks = self.backend.read_present_ticks()
        state = _stamped(pb.ServoState(command_id=command_id, torque_enabled=True), header, self.clock)
        set_repeated(state.present_ticks, ticks)
        if self.to_angles is not None:
            set_repeated(state.present_rad, self.to_angles(ticks))
        set_repeated(state.hardware_error, self.backend.read_hardware_errors())
        return topics.SERVO_STATE.key, state

    def _event(self, header: pb.Header, reason: str, code: int = pb.ERROR_DEVICE_FAULT) -> Reply:
        error = _stamped(pb.NodeError(node="servo", code=code, detail=reason), header, self.clock)
        return topics.NODE_ERROR.key_for("servo"), error


class ToFLampHandler:
    """Lamps and ToF. "Lamps on" is acknowledged only after `warmup_s` (halogen filament: spectra are
    dim and red-shifted before), through `wait` (sim time in the sim, a sleep on hardware)."""

    def __init__(
        self, backend: ToFLampBoard, clock: Clock, estop: EStop, *, warmup_s: float,
        wait: Callable[[int], object] | None = None,
    ) -> None:
        self.backend, self.clock, self.estop = backend, clock, estop
        self.warmup_ns = int(warmup_s * 1e9)
        self.wait = wait
        self.last_lamp_command = 0
        estop.on_engage(self.lamps_off)

    def lamps_off(self, msg: Message | None = None) -> list[Reply]:
        """Lamps off now (e-stop `msg`, or the request that failed); an unsolicited LampState (command_id 0)
        says what the board did."""
        self.backend.set_lamps(False)
        header = msg.header if msg is not None else pb.Header()
        state = _stamped(pb.LampState(command_id=0, on=self.backend.lamps_on), header, self.clock)
        state.output_fraction = 1.0 if state.on else 0.0
        return [(topics.LAMP_STATE.key, state)]

    def on_lamp(self, cmd: pb.LampCommand) -> list[Reply]:
        on = cmd.on and not self.estop.engaged  # an e-stop only ever turns the lamps off
        was_on = self.backend.lamps_on
        self.backend.set_lamps(on)
        if on and not was_on and self.wait is not None:
            self.wait(self.warmup_ns)
        self.last_lamp_command = cmd.command_id
        state = _stamped(pb.LampState(command_id=cmd.command_id, on=self.backend.lamps_on), cmd.header, self.clock)
        state.output_fraction = 1.0 if state.on else 0.0
        return [(topics.LAMP_STATE.key, state)]

    def on_request(self, req: pb.ToFRequest) -> list[Reply]:
        reading = self.backend.read_ranges()
        msg = pb.ToFRanges(sequence=reading.sequence, lamps_on=reading.lamps_on, request_id=req.request_id)
        msg.header.CopyFrom(req.header)
        msg.header.stamp_ns = reading.stamp_ns
        set_repeated(msg.distance_m, reading.distance_m)
        msg.status.extend(int(s) for s in reading.status)
        return [(topics.TOF_RANGES.key, msg)]


class SpectrometerHandler:
    def __init__(self, backend: Spectrometer, clock: Clock, *, place_reference: Callable[[int], None] | None = None):
        self.backend, self.clock = backend, clock
        self.place_reference = place_reference  # the sim caps the fiber / shows the Spectralon tile

    def on_request(self, req: pb.CaptureRequest) -> list[Reply]:
        if req.integration_time_us and req.integration_time_us != self.backend.integration_time_us:
            self.backend.set_integration_time_us(req.integration_time_us)
        if self.place_reference is not None:
            self.place_reference(req.kind)
        wavelengths = self.backend.wavelengths_nm
        out = []
        for i, counts in enumerate(self.backend.capture(max(int(req.count), 1))):
            raw = pb.RawSpectrum(kind=req.kind, integration_time_us=self.backend.integration_time_us,
                                 max_count=float(self.backend.max_count), capture_index=i,
                                 request_id=req.request_id)
            _stamped(raw, req.header, self.clock)
            set_repeated(raw.counts, counts)
            set_repeated(raw.wavelengths_nm, wavelengths)
            out.append((topics.SPECTRUM_RAW.key, raw))
        if self.place_reference is not None:
            self.place_reference(pb.SPECTRUM_SAMPLE)
        return out


# what is put in front of the fiber for each kind of capture (the sim's and the emulated operator's hands)
REFERENCE_COVERS = {pb.SPECTRUM_DARK: "dark", pb.SPECTRUM_WHITE: "white", pb.SPECTRUM_SAMPLE: None}

# what is put in front of the fiber for each kind of capture (the sim's and the emulated operator's hands)
REFERENCE_COVERS = {pb.SPECTRUM_DARK: "dark", pb.SPECTRUM_WHITE: "white", pb.SPECTRUM_SAMPLE: None}

BASE_FRAME, TOOL_FRAME, PLATFORM_FRAME, CAMERA_FRAME = "base", "tool", "platform", "camera"


def tool_frames(translation, rotation, stamp_ns: int) -> list[Reply]:
    """The measured tool frame for Foxglove: a base -> tool transform and a PoseInFrame."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    from prospect_flow.messages.geometry import frame_transform, set_stamp

    pose = PoseInFrame(frame_id=BASE_FRAME)
    set_stamp(pose.timestamp, stamp_ns)
    to_pose(translation, rotation, out=pose.pose)
    tf = frame_transform(BASE_FRAME, TOOL_FRAME, translation, rotation, stamp_ns=stamp_ns)
    return [(topics.TF.key, tf), (topics.ARM_POSE.key, pose)]


class ArmHandler:
    def __init__(self, backend: Arm, clock: Clock, estop: EStop) -> None:
        self.backend, self.clock, self.estop = backend, clock, estop
        estop.on_engage(self.stop)

    def stop(self, msg: pb.EStop | None = None) -> list[Reply]:
        """Stop the arm now (safe from another thread while a move runs); an unsolicited ArmState says so."""
        self.backend.stop()
        state = pb.ArmState(command_id=0, error=f"e-stop ({msg.reason})" if msg else "stopped")
        to_pose(*self.backend.tool_pose(), out=state.pose)
        return [(topics.ARM_STATE.key, _stamped(state, msg.header if msg else pb.Header(), self.clock))]

    def on_command(self, cmd: pb.ArmCommand) -> list[Reply]:
        state = pb.ArmState(command_id=cmd.command_id)
        if self.estop.engaged:
            state.error = f"e-stop ({self.estop.reason})"
        else:
            try:
                if cmd.waypoints:  # the planner's checked path: via poses, then the target
                    self.backend.move_path([*(from_pose(w) for w in cmd.waypoints), from_pose(cmd.target)])
                else:
                    self.backend.move_tool(*from_pose(cmd.target))
                state.reached = True
            except (DriverError, KinematicsError) as e:
                state.error = str(e)
        translation, rotation = self.backend.tool_pose()
        to_pose(translation, rotation, out=state.pose)
        state = _stamped(state, cmd.header, self.clock)
        return [(topics.ARM_STATE.key, state), *tool_frames(translation, rotation, state.header.stamp_ns)]


class CameraHandler:
    """Depth frames -> PointCloud (camera frame, the camera's pose in the arm base frame as its pose,
    RGB fields when `colored`: the backend is then a ColoredDepthCamera) + a base -> camera transform."""

    def __init__(self, backend: DepthCamera, clock: Clock, *, pose: Callable[[], tuple[np.ndarray, np.ndarray]],
                 frame_id: str = "base", colored: bool = False) -> None:
        self.backend, self.clock, self.pose, self.frame_id, self.colored = backend, clock, pose, frame_id, colored

    def on_request(self, req: pb.CameraRequest) -> list[Reply]:
        from prospect_flow.messages.geometry import frame_transform

        points, colors = self.backend.capture_colored() if self.colored else (self.backend.capture(), None)
        stamp = self.clock.now_ns()
        msg = point_cloud(points, stamp_ns=stamp, frame_id=self.frame_id, colors=colors)
        translation, rotation = self.pose()
        to_pose(translation, rotation, out=msg.pose)  # the camera in the arm base frame: the cloud's origin
        tf = frame_transform(BASE_FRAME, CAMERA_FRAME, translation, rotation, stamp_ns=stamp)
        return [(topics.CAMERA_POINTS.key, msg), (topics.TF.key, tf)]


class DeviceNode(Node):
    """Base of the one-device nodes (nodes/servo.py, tof_lamp.py, spectrometer.py, arm.py).

    Opens the backend the scan document's rig section names for the device ``name``, binds its
    handler (``bind``), stamps with the wall clock (a sim backend's own clock), obeys the e-stop,
    turns a device fault into a NodeError (ERROR_DEVICE_FAULT) on ``prospect/node/NAME/error`` after
    ``make_safe``, and leaves the device safe in ``close()``.
    """

    Params = NoParams  # the device's settings are the scan document's [servo], [tof_lamp], ... section

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        from prospect_flow.rig import open_backend
        from prospect_flow.rig.document import node_document

        self.rig = node_document(ctx).rig
        self.backend = open_backend(self.rig, self.name, seed=ctx.seed)
        self.clock: Clock = self.backend.sim.clock if self.backend.sim is not None else WallClock()
        self.estop = EStop()
        try:
            self.handlers: Handlers = {topics.ESTOP.key: self.estop.on_estop, **self.bind()}
        except BaseException:
            self.backend.close()
            raise

    def bind(self) -> Handlers:
        """Make the handler for ``self.backend``; returns the callable per input topic."""
        raise NotImplementedError

    def make_safe(self, request: Message) -> list[Reply]:
        """After any fault while handling `request`: put the device in its safe state (lamps off, arm stopped)."""
        return []

    def on_message(self, topic, msg):
        try:
            return self.handlers[topic](msg)
        except Exception as e:
            out = self._safe_after(msg, e)
            if not isinstance(e, ProspectError):
                raise  # a bug: loud, after the device is safe
            return [*out, self.fault(msg.header, f"{topic} failed: {e}")]

    def _safe_after(self, request: Message, error: Exception) -> list[Reply]:
        try:
            return self.make_safe(request)
        except ProspectError as e:
            log.error("%s: could not make the device safe after %s: %s", self.name, type(error).__name__, e)
            return [self.fault(request.header, f"could not make the device safe after the fault: {e}")]

    def fault(self, header: pb.Header, detail: str) -> Reply:
        topic, msg = self.error(pb.ERROR_DEVICE_FAULT, detail, header)
        msg.header.stamp_ns = self.clock.now_ns()
        return topic, msg

    def close(self) -> None:
        """Leave the device safe and release it (idempotent). The host calls this when the node exits."""
        self.backend.close()
