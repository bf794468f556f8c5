from foxglove_schemas_protobuf import Pose_pb2 as _Pose_pb2
from foxglove_schemas_protobuf import Point3_pb2 as _Point3_pb2
from foxglove_schemas_protobuf import Vector3_pb2 as _Vector3_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ToFStatus(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TOF_VALID: _ClassVar[ToFStatus]
    TOF_SIGMA_FAIL: _ClassVar[ToFStatus]
    TOF_SIGNAL_FAIL: _ClassVar[ToFStatus]
    TOF_OUT_OF_BOUNDS: _ClassVar[ToFStatus]
    TOF_PHASE_OUT_OF_LIMITS: _ClassVar[ToFStatus]
    TOF_HARDWARE_FAIL: _ClassVar[ToFStatus]
    TOF_NO_WRAP_CHECK: _ClassVar[ToFStatus]
    TOF_WRAP_TARGET_FAIL: _ClassVar[ToFStatus]
    TOF_PROCESSING_FAIL: _ClassVar[ToFStatus]
    TOF_CROSSTALK_FAIL: _ClassVar[ToFStatus]
    TOF_NO_SENSOR: _ClassVar[ToFStatus]

class SpectrumKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SPECTRUM_SAMPLE: _ClassVar[SpectrumKind]
    SPECTRUM_DARK: _ClassVar[SpectrumKind]
    SPECTRUM_WHITE: _ClassVar[SpectrumKind]

class Motion(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MOTION_UNSPECIFIED: _ClassVar[Motion]
    MOTION_ARM: _ClassVar[Motion]
    MOTION_PLATFORM: _ClassVar[Motion]

class DropReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    DROP_NONE: _ClassVar[DropReason]
    DROP_STEWART_UNREACHABLE: _ClassVar[DropReason]
    DROP_COLLISION: _ClassVar[DropReason]
    DROP_PATH_BLOCKED: _ClassVar[DropReason]
    DROP_ARM_UNREACHABLE: _ClassVar[DropReason]

class ScanState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SCAN_UNKNOWN: _ClassVar[ScanState]
    SCAN_STARTED: _ClassVar[ScanState]
    SCAN_REFERENCES: _ClassVar[ScanState]
    SCAN_PLANNING: _ClassVar[ScanState]
    SCAN_ACQUIRING: _ClassVar[ScanState]
    SCAN_VIEWPOINT_DONE: _ClassVar[ScanState]
    SCAN_VIEWPOINT_SKIPPED: _ClassVar[ScanState]
    SCAN_FINISHED: _ClassVar[ScanState]
    SCAN_ABORTED: _ClassVar[ScanState]
    SCAN_WAITING: _ClassVar[ScanState]

class ScanAction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SCAN_ACTION_UNSPECIFIED: _ClassVar[ScanAction]
    SCAN_START: _ClassVar[ScanAction]
    SCAN_ABORT: _ClassVar[ScanAction]

class SkipReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SKIP_NONE: _ClassVar[SkipReason]
    SKIP_ARM_NOT_REACHED: _ClassVar[SkipReason]
    SKIP_PLATFORM_REFUSED: _ClassVar[SkipReason]
    SKIP_NO_VALID_TOF: _ClassVar[SkipReason]
    SKIP_TOF_LAMPS_ON: _ClassVar[SkipReason]
    SKIP_TIMEOUT: _ClassVar[SkipReason]
    SKIP_NO_ANSWER: _ClassVar[SkipReason]
    SKIP_DEVICE_LOST: _ClassVar[SkipReason]
    SKIP_OPERATOR_ABORT: _ClassVar[SkipReason]
    SKIP_PLAN_FAILED: _ClassVar[SkipReason]
    SKIP_CONTACT: _ClassVar[SkipReason]
    SKIP_ESTOP: _ClassVar[SkipReason]
    SKIP_RECORDER: _ClassVar[SkipReason]
    SKIP_TOO_CLOSE: _ClassVar[SkipReason]

class Correction(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    CORRECTION_NONE: _ClassVar[Correction]
    CORRECTION_APPLIED: _ClassVar[Correction]
    CORRECTION_NO_SURFACE: _ClassVar[Correction]
    CORRECTION_REFUSED: _ClassVar[Correction]

class ErrorCode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ERROR_UNSPECIFIED: _ClassVar[ErrorCode]
    ERROR_UNREACHABLE_POSE: _ClassVar[ErrorCode]
    ERROR_NO_FK_SOLUTION: _ClassVar[ErrorCode]
    ERROR_PLANNING_FAILED: _ClassVar[ErrorCode]
    ERROR_REFERENCE_REFUSED: _ClassVar[ErrorCode]
    ERROR_CALIBRATION_FAILED: _ClassVar[ErrorCode]
    ERROR_NO_VALID_TOF: _ClassVar[ErrorCode]
    ERROR_NO_SPECTRAL_CLOUD: _ClassVar[ErrorCode]
    ERROR_DEVICE_FAULT: _ClassVar[ErrorCode]
    ERROR_ESTOP: _ClassVar[ErrorCode]
    ERROR_GOAL_REFUSED: _ClassVar[ErrorCode]
TOF_VALID: ToFStatus
TOF_SIGMA_FAIL: ToFStatus
TOF_SIGNAL_FAIL: ToFStatus
TOF_OUT_OF_BOUNDS: ToFStatus
TOF_PHASE_OUT_OF_LIMITS: ToFStatus
TOF_HARDWARE_FAIL: ToFStatus
TOF_NO_WRAP_CHECK: ToFStatus
TOF_WRAP_TARGET_FAIL: ToFStatus
TOF_PROCESSING_FAIL: ToFStatus
TOF_CROSSTALK_FAIL: ToFStatus
TOF_NO_SENSOR: ToFStatus
SPECTRUM_SAMPLE: SpectrumKind
SPECTRUM_DARK: SpectrumKind
SPECTRUM_WHITE: SpectrumKind
MOTION_UNSPECIFIED: Motion
MOTION_ARM: Motion
MOTION_PLATFORM: Motion
DROP_NONE: DropReason
DROP_STEWART_UNREACHABLE: DropReason
DROP_COLLISION: DropReason
DROP_PATH_BLOCKED: DropReason
DROP_ARM_UNREACHABLE: DropReason
SCAN_UNKNOWN: ScanState
SCAN_STARTED: ScanState
SCAN_REFERENCES: ScanState
SCAN_PLANNING: ScanState
SCAN_ACQUIRING: ScanState
SCAN_VIEWPOINT_DONE: ScanState
SCAN_VIEWPOINT_SKIPPED: ScanState
SCAN_FINISHED: ScanState
SCAN_ABORTED: ScanState
SCAN_WAITING: ScanState
SCAN_ACTION_UNSPECIFIED: ScanAction
SCAN_START: ScanAction
SCAN_ABORT: ScanAction
SKIP_NONE: SkipReason
SKIP_ARM_NOT_REACHED: SkipReason
SKIP_PLATFORM_REFUSED: SkipReason
SKIP_NO_VALID_TOF: SkipReason
SKIP_TOF_LAMPS_ON: SkipReason
SKIP_TIMEOUT: SkipReason
SKIP_NO_ANSWER: SkipReason
SKIP_DEVICE_LOST: SkipReason
SKIP_OPERATOR_ABORT: SkipReason
SKIP_PLAN_FAILED: SkipReason
SKIP_CONTACT: SkipReason
SKIP_ESTOP: SkipReason
SKIP_RECORDER: SkipReason
SKIP_TOO_CLOSE: SkipReason
CORRECTION_NONE: Correction
CORRECTION_APPLIED: Correction
CORRECTION_NO_SURFACE: Correction
CORRECTION_REFUSED: Correction
ERROR_UNSPECIFIED: ErrorCode
ERROR_UNREACHABLE_POSE: ErrorCode
ERROR_NO_FK_SOLUTION: ErrorCode
ERROR_PLANNING_FAILED: ErrorCode
ERROR_REFERENCE_REFUSED: ErrorCode
ERROR_CALIBRATION_FAILED: ErrorCode
ERROR_NO_VALID_TOF: ErrorCode
ERROR_NO_SPECTRAL_CLOUD: ErrorCode
ERROR_DEVICE_FAULT: ErrorCode
ERROR_ESTOP: ErrorCode
ERROR_GOAL_REFUSED: ErrorCode

class Header(_message.Message):
    __slots__ = ("stamp_ns", "scan_id", "viewpoint_index", "acquisition_id", "frame_id")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SCAN_ID_FIELD_NUMBER: _ClassVar[int]
    VIEWPOINT_INDEX_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_ID_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    scan_id: str
    viewpoint_index: int
    acquisition_id: int
    frame_id: str
    def __init__(self, stamp_ns: _Optional[int] = ..., scan_id: _Optional[str] = ..., viewpoint_index: _Optional[int] = ..., acquisition_id: _Optional[int] = ..., frame_id: _Optional[str] = ...) -> None: ...

class NdArray(_message.Message):
    __slots__ = ("dtype", "shape", "data")
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    dtype: str
    shape: _containers.RepeatedScalarFieldContainer[int]
    data: bytes
    def __init__(self, dtype: _Optional[str] = ..., shape: _Optional[_Iterable[int]] = ..., data: _Optional[bytes] = ...) -> None: ...

class Clock(_message.Message):
    __slots__ = ("stamp_ns", "rate")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    RATE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    rate: float
    def __init__(self, stamp_ns: _Optional[int] = ..., rate: _Optional[float] = ...) -> None: ...

class StewartPose(_message.Message):
    __slots__ = ("header", "pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    pose: _Pose_pb2.Pose
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ...) -> None: ...

class ServoCommand(_message.Message):
    __slots__ = ("header", "command_id", "goal_rad", "goal_ticks", "pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    GOAL_RAD_FIELD_NUMBER: _ClassVar[int]
    GOAL_TICKS_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    goal_rad: _containers.RepeatedScalarFieldContainer[float]
    goal_ticks: _containers.RepeatedScalarFieldContainer[int]
    pose: StewartPose
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., goal_rad: _Optional[_Iterable[float]] = ..., goal_ticks: _Optional[_Iterable[int]] = ..., pose: _Optional[_Union[StewartPose, _Mapping]] = ...) -> None: ...

class ServoState(_message.Message):
    __slots__ = ("header", "command_id", "present_rad", "present_ticks", "hardware_error", "torque_enabled")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    PRESENT_RAD_FIELD_NUMBER: _ClassVar[int]
    PRESENT_TICKS_FIELD_NUMBER: _ClassVar[int]
    HARDWARE_ERROR_FIELD_NUMBER: _ClassVar[int]
    TORQUE_ENABLED_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    present_rad: _containers.RepeatedScalarFieldContainer[float]
    present_ticks: _containers.RepeatedScalarFieldContainer[int]
    hardware_error: _containers.RepeatedScalarFieldContainer[int]
    torque_enabled: bool
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., present_rad: _Optional[_Iterable[float]] = ..., present_ticks: _Optional[_Iterable[int]] = ..., hardware_error: _Optional[_Iterable[int]] = ..., torque_enabled: _Optional[bool] = ...) -> None: ...

class ToFRanges(_message.Message):
    __slots__ = ("header", "sequence", "distance_m", "status", "lamps_on", "request_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    LAMPS_ON_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    sequence: int
    distance_m: _containers.RepeatedScalarFieldContainer[float]
    status: _containers.RepeatedScalarFieldContainer[ToFStatus]
    lamps_on: bool
    request_id: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., sequence: _Optional[int] = ..., distance_m: _Optional[_Iterable[float]] = ..., status: _Optional[_Iterable[_Union[ToFStatus, str]]] = ..., lamps_on: _Optional[bool] = ..., request_id: _Optional[int] = ...) -> None: ...

class ToFRequest(_message.Message):
    __slots__ = ("header", "request_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    request_id: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., request_id: _Optional[int] = ...) -> None: ...

class LampCommand(_message.Message):
    __slots__ = ("header", "command_id", "on")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    ON_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    on: bool
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., on: _Optional[bool] = ...) -> None: ...

class LampState(_message.Message):
    __slots__ = ("header", "command_id", "on", "output_fraction")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    ON_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_FRACTION_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    on: bool
    output_fraction: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., on: _Optional[bool] = ..., output_fraction: _Optional[float] = ...) -> None: ...

class RawSpectrum(_message.Message):
    __slots__ = ("header", "kind", "counts", "wavelengths_nm", "integration_time_us", "max_count", "capture_index", "request_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    WAVELENGTHS_NM_FIELD_NUMBER: _ClassVar[int]
    INTEGRATION_TIME_US_FIELD_NUMBER: _ClassVar[int]
    MAX_COUNT_FIELD_NUMBER: _ClassVar[int]
    CAPTURE_INDEX_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    kind: SpectrumKind
    counts: _containers.RepeatedScalarFieldContainer[float]
    wavelengths_nm: _containers.RepeatedScalarFieldContainer[float]
    integration_time_us: int
    max_count: float
    capture_index: int
    request_id: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., kind: _Optional[_Union[SpectrumKind, str]] = ..., counts: _Optional[_Iterable[float]] = ..., wavelengths_nm: _Optional[_Iterable[float]] = ..., integration_time_us: _Optional[int] = ..., max_count: _Optional[float] = ..., capture_index: _Optional[int] = ..., request_id: _Optional[int] = ...) -> None: ...

class CaptureRequest(_message.Message):
    __slots__ = ("header", "request_id", "kind", "integration_time_us", "count")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    INTEGRATION_TIME_US_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    header: Header
    request_id: int
    kind: SpectrumKind
    integration_time_us: int
    count: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., request_id: _Optional[int] = ..., kind: _Optional[_Union[SpectrumKind, str]] = ..., integration_time_us: _Optional[int] = ..., count: _Optional[int] = ...) -> None: ...

class CameraRequest(_message.Message):
    __slots__ = ("header", "request_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    request_id: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., request_id: _Optional[int] = ...) -> None: ...

class ArmCommand(_message.Message):
    __slots__ = ("header", "command_id", "target", "waypoints")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    target: _Pose_pb2.Pose
    waypoints: _containers.RepeatedCompositeFieldContainer[_Pose_pb2.Pose]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., target: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., waypoints: _Optional[_Iterable[_Union[_Pose_pb2.Pose, _Mapping]]] = ...) -> None: ...

class ArmState(_message.Message):
    __slots__ = ("header", "command_id", "pose", "reached", "error")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    COMMAND_ID_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    REACHED_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    header: Header
    command_id: int
    pose: _Pose_pb2.Pose
    reached: bool
    error: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., command_id: _Optional[int] = ..., pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., reached: _Optional[bool] = ..., error: _Optional[str] = ...) -> None: ...

class Acquisition(_message.Message):
    __slots__ = ("header", "probe_pose", "tof_distance_m", "tof_status", "depth_m", "arm_pose", "stewart_pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    PROBE_POSE_FIELD_NUMBER: _ClassVar[int]
    TOF_DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    TOF_STATUS_FIELD_NUMBER: _ClassVar[int]
    DEPTH_M_FIELD_NUMBER: _ClassVar[int]
    ARM_POSE_FIELD_NUMBER: _ClassVar[int]
    STEWART_POSE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    probe_pose: _Pose_pb2.Pose
    tof_distance_m: _containers.RepeatedScalarFieldContainer[float]
    tof_status: _containers.RepeatedScalarFieldContainer[ToFStatus]
    depth_m: float
    arm_pose: _Pose_pb2.Pose
    stewart_pose: _Pose_pb2.Pose
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., probe_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., tof_distance_m: _Optional[_Iterable[float]] = ..., tof_status: _Optional[_Iterable[_Union[ToFStatus, str]]] = ..., depth_m: _Optional[float] = ..., arm_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., stewart_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ...) -> None: ...

class EStop(_message.Message):
    __slots__ = ("header", "engaged", "reason")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ENGAGED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    header: Header
    engaged: bool
    reason: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., engaged: _Optional[bool] = ..., reason: _Optional[str] = ...) -> None: ...

class Contact(_message.Message):
    __slots__ = ("header", "body", "obstacle", "depth_m", "tool_pose", "platform_pose", "during")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    BODY_FIELD_NUMBER: _ClassVar[int]
    OBSTACLE_FIELD_NUMBER: _ClassVar[int]
    DEPTH_M_FIELD_NUMBER: _ClassVar[int]
    TOOL_POSE_FIELD_NUMBER: _ClassVar[int]
    PLATFORM_POSE_FIELD_NUMBER: _ClassVar[int]
    DURING_FIELD_NUMBER: _ClassVar[int]
    header: Header
    body: str
    obstacle: str
    depth_m: float
    tool_pose: _Pose_pb2.Pose
    platform_pose: _Pose_pb2.Pose
    during: Motion
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., body: _Optional[str] = ..., obstacle: _Optional[str] = ..., depth_m: _Optional[float] = ..., tool_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., platform_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., during: _Optional[_Union[Motion, str]] = ...) -> None: ...

class ReferenceSpectrum(_message.Message):
    __slots__ = ("header", "kind", "reference_id", "median_counts", "wavelengths_nm", "integration_time_us", "captures")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_ID_FIELD_NUMBER: _ClassVar[int]
    MEDIAN_COUNTS_FIELD_NUMBER: _ClassVar[int]
    WAVELENGTHS_NM_FIELD_NUMBER: _ClassVar[int]
    INTEGRATION_TIME_US_FIELD_NUMBER: _ClassVar[int]
    CAPTURES_FIELD_NUMBER: _ClassVar[int]
    header: Header
    kind: SpectrumKind
    reference_id: str
    median_counts: _containers.RepeatedScalarFieldContainer[float]
    wavelengths_nm: _containers.RepeatedScalarFieldContainer[float]
    integration_time_us: int
    captures: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., kind: _Optional[_Union[SpectrumKind, str]] = ..., reference_id: _Optional[str] = ..., median_counts: _Optional[_Iterable[float]] = ..., wavelengths_nm: _Optional[_Iterable[float]] = ..., integration_time_us: _Optional[int] = ..., captures: _Optional[int] = ...) -> None: ...

class CalibratedSpectrum(_message.Message):
    __slots__ = ("header", "reflectance", "wavelengths_nm", "integration_time_us", "dark_id", "white_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    REFLECTANCE_FIELD_NUMBER: _ClassVar[int]
    WAVELENGTHS_NM_FIELD_NUMBER: _ClassVar[int]
    INTEGRATION_TIME_US_FIELD_NUMBER: _ClassVar[int]
    DARK_ID_FIELD_NUMBER: _ClassVar[int]
    WHITE_ID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    reflectance: _containers.RepeatedScalarFieldContainer[float]
    wavelengths_nm: _containers.RepeatedScalarFieldContainer[float]
    integration_time_us: int
    dark_id: str
    white_id: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., reflectance: _Optional[_Iterable[float]] = ..., wavelengths_nm: _Optional[_Iterable[float]] = ..., integration_time_us: _Optional[int] = ..., dark_id: _Optional[str] = ..., white_id: _Optional[str] = ...) -> None: ...

class Viewpoint(_message.Message):
    __slots__ = ("header", "index", "surface_point", "normal", "probe_pose", "arm_pose", "stewart_pose", "feasible", "detail", "drop", "approach")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    SURFACE_POINT_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FIELD_NUMBER: _ClassVar[int]
    PROBE_POSE_FIELD_NUMBER: _ClassVar[int]
    ARM_POSE_FIELD_NUMBER: _ClassVar[int]
    STEWART_POSE_FIELD_NUMBER: _ClassVar[int]
    FEASIBLE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    DROP_FIELD_NUMBER: _ClassVar[int]
    APPROACH_FIELD_NUMBER: _ClassVar[int]
    header: Header
    index: int
    surface_point: _Point3_pb2.Point3
    normal: _Vector3_pb2.Vector3
    probe_pose: _Pose_pb2.Pose
    arm_pose: _Pose_pb2.Pose
    stewart_pose: _Pose_pb2.Pose
    feasible: bool
    detail: str
    drop: DropReason
    approach: _containers.RepeatedCompositeFieldContainer[_Pose_pb2.Pose]
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., index: _Optional[int] = ..., surface_point: _Optional[_Union[_Point3_pb2.Point3, _Mapping]] = ..., normal: _Optional[_Union[_Vector3_pb2.Vector3, _Mapping]] = ..., probe_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., arm_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., stewart_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ..., feasible: _Optional[bool] = ..., detail: _Optional[str] = ..., drop: _Optional[_Union[DropReason, str]] = ..., approach: _Optional[_Iterable[_Union[_Pose_pb2.Pose, _Mapping]]] = ...) -> None: ...

class Occupancy(_message.Message):
    __slots__ = ("header", "resolution_m", "cells", "has_table", "table_z_m", "margin_m", "clearance_m")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_M_FIELD_NUMBER: _ClassVar[int]
    CELLS_FIELD_NUMBER: _ClassVar[int]
    HAS_TABLE_FIELD_NUMBER: _ClassVar[int]
    TABLE_Z_M_FIELD_NUMBER: _ClassVar[int]
    MARGIN_M_FIELD_NUMBER: _ClassVar[int]
    CLEARANCE_M_FIELD_NUMBER: _ClassVar[int]
    header: Header
    resolution_m: float
    cells: NdArray
    has_table: bool
    table_z_m: float
    margin_m: float
    clearance_m: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., resolution_m: _Optional[float] = ..., cells: _Optional[_Union[NdArray, _Mapping]] = ..., has_table: _Optional[bool] = ..., table_z_m: _Optional[float] = ..., margin_m: _Optional[float] = ..., clearance_m: _Optional[float] = ...) -> None: ...

class ViewpointPlan(_message.Message):
    __slots__ = ("header", "mode", "voxel_m", "scan_distance_m", "viewpoints", "coverage")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    VOXEL_M_FIELD_NUMBER: _ClassVar[int]
    SCAN_DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    VIEWPOINTS_FIELD_NUMBER: _ClassVar[int]
    COVERAGE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    mode: str
    voxel_m: float
    scan_distance_m: float
    viewpoints: _containers.RepeatedCompositeFieldContainer[Viewpoint]
    coverage: float
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., mode: _Optional[str] = ..., voxel_m: _Optional[float] = ..., scan_distance_m: _Optional[float] = ..., viewpoints: _Optional[_Iterable[_Union[Viewpoint, _Mapping]]] = ..., coverage: _Optional[float] = ...) -> None: ...

class Association(_message.Message):
    __slots__ = ("header", "cloud_id", "point_indices", "depth_m", "probe_pose")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CLOUD_ID_FIELD_NUMBER: _ClassVar[int]
    POINT_INDICES_FIELD_NUMBER: _ClassVar[int]
    DEPTH_M_FIELD_NUMBER: _ClassVar[int]
    PROBE_POSE_FIELD_NUMBER: _ClassVar[int]
    header: Header
    cloud_id: str
    point_indices: NdArray
    depth_m: float
    probe_pose: _Pose_pb2.Pose
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., cloud_id: _Optional[str] = ..., point_indices: _Optional[_Union[NdArray, _Mapping]] = ..., depth_m: _Optional[float] = ..., probe_pose: _Optional[_Union[_Pose_pb2.Pose, _Mapping]] = ...) -> None: ...

class SpectralCloud(_message.Message):
    __slots__ = ("header", "cloud_id", "points", "reflectance", "observation_count", "wavelengths_nm", "acquisition_ids", "acquisition_time_ns", "acquisition_reflectance", "acquisition_offsets", "acquisition_indices")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    CLOUD_ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    REFLECTANCE_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_COUNT_FIELD_NUMBER: _ClassVar[int]
    WAVELENGTHS_NM_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_IDS_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_TIME_NS_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_REFLECTANCE_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_OFFSETS_FIELD_NUMBER: _ClassVar[int]
    ACQUISITION_INDICES_FIELD_NUMBER: _ClassVar[int]
    header: Header
    cloud_id: str
    points: NdArray
    reflectance: NdArray
    observation_count: NdArray
    wavelengths_nm: _containers.RepeatedScalarFieldContainer[float]
    acquisition_ids: NdArray
    acquisition_time_ns: NdArray
    acquisition_reflectance: NdArray
    acquisition_offsets: NdArray
    acquisition_indices: NdArray
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., cloud_id: _Optional[str] = ..., points: _Optional[_Union[NdArray, _Mapping]] = ..., reflectance: _Optional[_Union[NdArray, _Mapping]] = ..., observation_count: _Optional[_Union[NdArray, _Mapping]] = ..., wavelengths_nm: _Optional[_Iterable[float]] = ..., acquisition_ids: _Optional[_Union[NdArray, _Mapping]] = ..., acquisition_time_ns: _Optional[_Union[NdArray, _Mapping]] = ..., acquisition_reflectance: _Optional[_Union[NdArray, _Mapping]] = ..., acquisition_offsets: _Optional[_Union[NdArray, _Mapping]] = ..., acquisition_indices: _Optional[_Union[NdArray, _Mapping]] = ...) -> None: ...

class ScanCommand(_message.Message):
    __slots__ = ("header", "action", "source", "detail")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: Header
    action: ScanAction
    source: str
    detail: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., action: _Optional[_Union[ScanAction, str]] = ..., source: _Optional[str] = ..., detail: _Optional[str] = ...) -> None: ...

class SkipCount(_message.Message):
    __slots__ = ("reason", "count")
    REASON_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    reason: SkipReason
    count: int
    def __init__(self, reason: _Optional[_Union[SkipReason, str]] = ..., count: _Optional[int] = ...) -> None: ...

class ScanProgress(_message.Message):
    __slots__ = ("header", "state", "planned", "done", "skipped", "skip", "skips", "correction", "node", "detail")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    PLANNED_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_FIELD_NUMBER: _ClassVar[int]
    SKIP_FIELD_NUMBER: _ClassVar[int]
    SKIPS_FIELD_NUMBER: _ClassVar[int]
    CORRECTION_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: Header
    state: ScanState
    planned: int
    done: int
    skipped: int
    skip: SkipReason
    skips: _containers.RepeatedCompositeFieldContainer[SkipCount]
    correction: Correction
    node: str
    detail: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., state: _Optional[_Union[ScanState, str]] = ..., planned: _Optional[int] = ..., done: _Optional[int] = ..., skipped: _Optional[int] = ..., skip: _Optional[_Union[SkipReason, str]] = ..., skips: _Optional[_Iterable[_Union[SkipCount, _Mapping]]] = ..., correction: _Optional[_Union[Correction, str]] = ..., node: _Optional[str] = ..., detail: _Optional[str] = ...) -> None: ...

class NodeError(_message.Message):
    __slots__ = ("header", "node", "code", "detail")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    CODE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    header: Header
    node: str
    code: ErrorCode
    detail: str
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., node: _Optional[str] = ..., code: _Optional[_Union[ErrorCode, str]] = ..., detail: _Optional[str] = ...) -> None: ...

class NodeInfo(_message.Message):
    __slots__ = ("header", "name", "seed", "params", "inputs", "outputs", "host", "pid")
    class ParamsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    PARAMS_FIELD_NUMBER: _ClassVar[int]
    INPUTS_FIELD_NUMBER: _ClassVar[int]
    OUTPUTS_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    header: Header
    name: str
    seed: int
    params: _containers.ScalarMap[str, str]
    inputs: _containers.RepeatedScalarFieldContainer[str]
    outputs: _containers.RepeatedScalarFieldContainer[str]
    host: str
    pid: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., name: _Optional[str] = ..., seed: _Optional[int] = ..., params: _Optional[_Mapping[str, str]] = ..., inputs: _Optional[_Iterable[str]] = ..., outputs: _Optional[_Iterable[str]] = ..., host: _Optional[str] = ..., pid: _Optional[int] = ...) -> None: ...

class Health(_message.Message):
    __slots__ = ("header", "source", "received", "processed", "dropped", "decode_errors", "handler_errors", "queue_depth", "topic_counts", "source_counts", "gaps", "quarantined", "disk_free_bytes", "error", "segment", "refused")
    class TopicCountsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    class SourceCountsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    RECEIVED_FIELD_NUMBER: _ClassVar[int]
    PROCESSED_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    DECODE_ERRORS_FIELD_NUMBER: _ClassVar[int]
    HANDLER_ERRORS_FIELD_NUMBER: _ClassVar[int]
    QUEUE_DEPTH_FIELD_NUMBER: _ClassVar[int]
    TOPIC_COUNTS_FIELD_NUMBER: _ClassVar[int]
    SOURCE_COUNTS_FIELD_NUMBER: _ClassVar[int]
    GAPS_FIELD_NUMBER: _ClassVar[int]
    QUARANTINED_FIELD_NUMBER: _ClassVar[int]
    DISK_FREE_BYTES_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SEGMENT_FIELD_NUMBER: _ClassVar[int]
    REFUSED_FIELD_NUMBER: _ClassVar[int]
    header: Header
    source: str
    received: int
    processed: int
    dropped: int
    decode_errors: int
    handler_errors: int
    queue_depth: int
    topic_counts: _containers.ScalarMap[str, int]
    source_counts: _containers.ScalarMap[str, int]
    gaps: int
    quarantined: int
    disk_free_bytes: int
    error: str
    segment: str
    refused: int
    def __init__(self, header: _Optional[_Union[Header, _Mapping]] = ..., source: _Optional[str] = ..., received: _Optional[int] = ..., processed: _Optional[int] = ..., dropped: _Optional[int] = ..., decode_errors: _Optional[int] = ..., handler_errors: _Optional[int] = ..., queue_depth: _Optional[int] = ..., topic_counts: _Optional[_Mapping[str, int]] = ..., source_counts: _Optional[_Mapping[str, int]] = ..., gaps: _Optional[int] = ..., quarantined: _Optional[int] = ..., disk_free_bytes: _Optional[int] = ..., error: _Optional[str] = ..., segment: _Optional[str] = ..., refused: _Optional[int] = ...) -> None: ...
