"""The one catalogue of key expressions and their message types.

Keys with a `*` chunk are families (one key per node or source). Control keys (liveliness, sync
queries) live under the verbatim chunk `@prospect`, so `prospect/**` never matches them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.message import Message

from prospect_flow.errors import MessageError
from prospect_flow.messages import prospect_pb2 as pb


@dataclass(frozen=True, slots=True)
class Topic:
    key: str
    type: type[Message]
    doc: str
    wall_clock: bool = False  # stamped by the host's wall clock: never advances a node's (sim) clock

    @property
    def schema(self) -> str:
        return self.type.DESCRIPTOR.full_name

    def key_for(self, name: str) -> str:
        """The concrete key of a family topic (`prospect/health/*` -> `prospect/health/NAME`)."""
        if "*" not in self.key:
            return self.key
        return self.key.replace("*", name, 1)


CLOCK = Topic("prospect/clock", pb.Clock, "sim (or replayed) time")
HEALTH = Topic("prospect/health/*", pb.Health, "per node/recorder counters, once a second", wall_clock=True)
NODE_INFO = Topic("prospect/node/*/info", pb.NodeInfo, "node name, seed and params, once a second", wall_clock=True)
SCAN_EVENT = Topic("prospect/scan/event", pb.ScanEvent, "scan state changes and errors (the sequencer)")
SCAN_COMMAND = Topic("prospect/scan/command", pb.ScanEvent, "start (SCAN_STARTED) or abort (SCAN_ABORTED) a scan")
NODE_EVENT = Topic("prospect/node/*/event", pb.ScanEvent, "errors a node reports about its inputs")
SERVO_COMMAND = Topic("prospect/servo/command", pb.ServoCommand, "IK goals for the six servos")
SERVO_STATE = Topic("prospect/servo/state", pb.ServoState, "present servo positions and errors")
STEWART_TARGET = Topic("prospect/stewart/target", pb.StewartPose, "platform pose requested")
STEWART_MEASURED = Topic("prospect/stewart/measured", pb.StewartPose, "platform pose from FK of present angles")
TOF_REQUEST = Topic("prospect/tof/request", pb.ToFRequest, "read the three ToF sensors")
TOF_RANGES = Topic("prospect/tof/ranges", pb.ToFRanges, "three VL53L4CD ranges")
LAMP_COMMAND = Topic("prospect/lamp/command", pb.LampCommand, "lamps on/off")
LAMP_STATE = Topic("prospect/lamp/state", pb.LampState, "lamp state as acknowledged by the board")
SPECTRUM_REQUEST = Topic("prospect/spectrometer/request", pb.CaptureRequest, "integrate N spectra")
SPECTRUM_RAW = Topic("prospect/spectrometer/raw", pb.RawSpectrum, "raw captures (sample, dark, white)")
SPECTRUM_REFERENCE = Topic("prospect/spectrometer/reference", pb.ReferenceSpectrum, "dark/white medians")
SPECTRUM_CALIBRATED = Topic("prospect/spectrum/calibrated", pb.CalibratedSpectrum, "reflectance")
CAMERA_REQUEST = Topic("prospect/camera/request", pb.CameraRequest, "take one depth frame")
CAMERA_POINTS = Topic("prospect/camera/points", PointCloud, "depth camera cloud, camera frame")
OBJECT_CLOUD = Topic("prospect/cloud/object", PointCloud, "preprocessed object cloud, arm base frame")
PLAN = Topic("prospect/plan", pb.ViewpointPlan, "planned viewpoints")
ARM_COMMAND = Topic("prospect/arm/command", pb.ArmCommand, "move the arm tool frame")
ARM_STATE = Topic("prospect/arm/state", pb.ArmState, "measured arm tool frame, reply to a command")
ARM_POSE = Topic("prospect/arm/pose", PoseInFrame, "arm tool frame for Foxglove")
TF = Topic("prospect/tf", FrameTransform, "frame transforms")
ASSOCIATION = Topic("prospect/association", pb.Association, "points inside the acceptance cone")
SPECTRAL_CLOUD = Topic("prospect/cloud/spectral", pb.SpectralCloud, "the 4D cloud")
ACQUISITION = Topic("prospect/acquisition", pb.Acquisition, "probe pose and ToF of one acquisition")
ESTOP = Topic("prospect/estop", pb.EStop, "every actuator node stops within one cycle")

CATALOGUE: tuple[Topic, ...] = (
    CLOCK, HEALTH, NODE_INFO, NODE_EVENT, SCAN_COMMAND, SCAN_EVENT, ESTOP, SERVO_COMMAND, SERVO_STATE, STEWART_TARGET,
    STEWART_MEASURED, TOF_REQUEST, TOF_RANGES, LAMP_COMMAND, LAMP_STATE, SPECTRUM_REQUEST, SPECTRUM_RAW,
    SPECTRUM_REFERENCE, SPECTRUM_CALIBRATED, CAMERA_REQUEST, CAMERA_POINTS, OBJECT_CLOUD, PLAN, ARM_COMMAND,
    ARM_STATE, ARM_POSE, TF, ACQUISITION, ASSOCIATION, SPECTRAL_CLOUD,
)

ALL = "prospect/**"
CONTROL_PREFIX = "@prospect"


def liveliness_key(role: str, name: str) -> str:
    return f"{CONTROL_PREFIX}/alive/{role}/{name}"


def sync_key(name: str) -> str:
    return f"{CONTROL_PREFIX}/sync/{name}"


def _chunks(key: str) -> list[str]:
    if not key or key.startswith("/") or key.endswith("/") or "//" in key:
        raise MessageError(f"invalid key expression {key!r}")
    return key.split("/")


@functools.lru_cache(maxsize=4096)
def intersects(pattern: str, key: str) -> bool:
    """Zenoh key-expression intersection for `*` (one chunk) and `**` (any chunks)."""
    return _match(tuple(_chunks(pattern)), tuple(_chunks(key)))


def _match(p: tuple[str, ...], k: tuple[str, ...]) -> bool:
    if not p:
        return not k or all(c == "**" for c in k)
    if p[0] == "**":
        return _match(p[1:], k) or (bool(k) and not k[0].startswith("@") and _match(p, k[1:]))
    if not k:
        return all(c == "**" for c in p)
    if k[0] == "**":
        return _match(k, p)
    if p[0] == "*" and not k[0].startswith("@") or k[0] == "*" and not p[0].startswith("@"):
        return _match(p[1:], k[1:])
    return p[0] == k[0] and _match(p[1:], k[1:])


@functools.lru_cache(maxsize=4096)
def lookup(key: str) -> Topic:
    """The catalogue entry for a concrete key; MessageError when the key is not catalogued."""
    for topic in CATALOGUE:
        if intersects(topic.key, key):
            return topic
    raise MessageError(f"{key!r} is not a catalogued topic (see prospect_flow/topics.py)")
