"""The one catalogue of key expressions and their message types.

The runtime's own topics (clock, health, node info, node errors) come from prospect_flow.runtime.topics;
every PROSPECT topic is defined and registered here, so any process that imports this module decodes
and records them by key.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

from prospect_flow.messages import prospect_pb2 as pb
from prospect_flow.runtime.topics import (
    ALL,
    CLOCK,
    CONTROL_PREFIX,
    HEALTH,
    NODE_ERROR,
    NODE_INFO,
    Topic,
    intersects,
    liveliness_key,
    lookup,
    register,
    sync_key,
)

__all__ = [
    "ALL", "CATALOGUE", "CLOCK", "CONTROL_PREFIX", "HEALTH", "NODE_ERROR", "NODE_INFO", "Topic", "intersects",
    "liveliness_key", "lookup", "sync_key",
]

SCAN_PROGRESS = Topic("prospect/scan/progress", pb.ScanProgress, "scan state changes and counts (the sequencer)")
SCAN_COMMAND = Topic("prospect/scan/command", pb.ScanCommand, "start or abort a scan")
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
OCCUPANCY = Topic("prospect/plan/occupancy", pb.Occupancy,
                  "what the end effector must keep clear of (the planner's, from the camera cloud)")
ARM_COMMAND = Topic("prospect/arm/command", pb.ArmCommand, "move the arm tool frame")
ARM_STATE = Topic("prospect/arm/state", pb.ArmState, "measured arm tool frame, reply to a command")
ARM_POSE = Topic("prospect/arm/pose", PoseInFrame, "arm tool frame for Foxglove")
TF = Topic("prospect/tf", FrameTransform, "frame transforms")
ASSOCIATION = Topic("prospect/association", pb.Association, "points inside the acceptance cone")
SPECTRAL_CLOUD = Topic("prospect/cloud/spectral", pb.SpectralCloud, "the 4D cloud")
SPECTRAL_POINTS = Topic("prospect/cloud/spectral/points", PointCloud,
                        "the 4D cloud for viewers: xyz, pseudo-colour, count, reflectance of chosen bands")
ACQUISITION = Topic("prospect/acquisition", pb.Acquisition, "probe pose and ToF of one acquisition")
ESTOP = Topic("prospect/estop", pb.EStop, "every actuator node stops within one cycle")
CONTACT = Topic("prospect/safety/contact", pb.Contact,
                "the end effector or the arm touched the scene (the sim, against the true surface)")

CATALOGUE: tuple[Topic, ...] = (
    CLOCK, HEALTH, NODE_INFO, NODE_ERROR, SCAN_COMMAND, SCAN_PROGRESS, ESTOP, SERVO_COMMAND, SERVO_STATE,
    STEWART_TARGET, STEWART_MEASURED, TOF_REQUEST, TOF_RANGES, LAMP_COMMAND, LAMP_STATE, SPECTRUM_REQUEST, SPECTRUM_RAW,
    SPECTRUM_REFERENCE, SPECTRUM_CALIBRATED, CAMERA_REQUEST, CAMERA_POINTS, OBJECT_CLOUD, PLAN, OCCUPANCY, ARM_COMMAND,
    ARM_STATE, ARM_POSE, TF, ACQUISITION, ASSOCIATION, SPECTRAL_CLOUD, SPECTRAL_POINTS, CONTACT,
)

register(*CATALOGUE)
