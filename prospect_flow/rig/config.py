"""The rig config: which backend drives each device, and its settings (config/rig.example.toml).

One TOML file describes a rig. ``[servo]``, ``[tof_lamp]``, ``[spectrometer]`` and ``[arm]`` each pick
a backend (``sim`` by default, so an empty file is the simulated rig); a section embeds the config
dataclass of each hardware driver as a sub-table, defined, defaulted and checked by that driver alone:

    [servo]                      ServoSection: backend
    [servo.dynamixel]            DynamixelConfig (drivers/dynamixel.py)
    [servo.settle]               SettleConfig: how the servo node waits out a move on hardware
    [tof_lamp]                   ToFLampSection: backend, lamp_warmup_s
    [tof_lamp.qtpy]              QtPyConfig (drivers/qtpy.py)
    [spectrometer]               SpectrometerSection: backend
    [spectrometer.seabreeze]     SeabreezeConfig (drivers/spectrometers.py)
    [arm]                        ArmSection: backend
    [arm.ur]                     URConfig (drivers/ur.py)
    [camera]                     CameraSection: backend, to_base (the camera -> arm base transform)
    [camera.file]                FileCameraConfig (drivers/cameras.py), likewise azure_kinect, realsense
    [emulator]                   EmulatorSection: emulate the rig's hardware on the [sim] world (HIL)

``[stewart]`` is the platform geometry and servo calibration: its ``[stewart.servos]`` tick window is
the one IK checks against and the one the servo driver is given (it is no ``[servo.dynamixel]`` key).
``[sim]`` configures the simulated world behind every ``sim`` backend.

    rig = load_rig("rig.toml")
    with open_backend(rig, "servo", seed=0) as backend:
        backend.device.write_goal_ticks(ticks)

Unknown keys, wrong types and bad values raise ConfigError naming the key path as written
(``servo.dynamixel.baudrate: ...``): a driver config names its field, the loader prefixes the section
path. Every setting is checked at load time, before any port is opened. Vendor SDKs are imported
only when a backend is opened, inside its driver.
"""

from __future__ import annotations

import dataclasses
import enum
import os
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Generic, Self, TypeVar

import numpy as np

from prospect_flow.drivers.cameras import (
    AzureKinect,
    AzureKinectConfig,
    FileCamera,
    FileCameraConfig,
    RealSense,
    RealSenseConfig,
)
from prospect_flow.drivers.dynamixel import DynamixelBus, DynamixelConfig
from prospect_flow.drivers.qtpy import QtPyConfig, QtPyToFLampBoard
from prospect_flow.drivers.spectrometers import IbsenPebble, SeabreezeConfig, SeabreezeSpectrometer
from prospect_flow.drivers.ur import URArm, URConfig
from prospect_flow.errors import ConfigError
from prospect_flow.kinematics.stewart import N_LEGS, StewartGeometry
from prospect_flow.runtime.config import Bound, check_bounds
from prospect_flow.sim.config import SimRigConfig

if TYPE_CHECKING:
    from prospect_flow.drivers.emulators.remote import EmulatorClient
    from prospect_flow.runtime.clock import ManualClock
    from prospect_flow.sim import SimRig

__all__ = [
    "DEVICES",
    "EmulatorSection",
    "ArmBackend",
    "ArmSection",
    "Backend",
    "CameraBackend",
    "CameraSection",
    "RigConfig",
    "ServoBackend",
    "ServoSection",
    "SettleConfig",
    "SpectrometerBackend",
    "SpectrometerSection",
    "ToFLampBackend",
    "ToFLampSection",
    "load_rig",
    "open_backend",
    "check_rigid",
    "section_keys",
]

T = TypeVar("T")


class ServoBackend(enum.Enum):
    SIM = "sim"
    DYNAMIXEL = "dynamixel"


class ToFLampBackend(enum.Enum):
    SIM = "sim"
    QTPY = "qtpy"


class SpectrometerBackend(enum.Enum):
    SIM = "sim"
    SEABREEZE = "seabreeze"
    IBSEN_PEBBLE = "ibsen_pebble"


class ArmBackend(enum.Enum):
    SIM = "sim"
    UR = "ur"


class CameraBackend(enum.Enum):
    SIM = "sim"
    FILE = "file"
    AZURE_KINECT = "azure_kinect"
    REALSENSE = "realsense"


@dataclass(frozen=True, slots=True)
class SettleConfig:
    """How the servo node waits out a move on hardware (the ServoBus protocol has no "moving" read): it
    polls Present Position until every servo is within ``tolerance_ticks`` of its goal, or none moved
    more than that for ``still_s``; an error after ``timeout_s``. Times in seconds."""

    timeout_s: float = 3.0
    poll_s: float = 0.01
    still_s: float = 0.1  # unchanged this long = stopped (short of the goal: dead-band, backlash, load)
    tolerance_ticks: int = 3  # XL330: 4096 ticks/rev, 3 ticks ≈ 0.26°

    def __post_init__(self) -> None:
        check_bounds(self, _SETTLE_BOUNDS)


_SETTLE_BOUNDS = {
    "timeout_s": Bound(hi=600.0, positive=True, why="ten minutes"),
    "poll_s": Bound(0, 1.0),
    "still_s": Bound(hi=60.0, positive=True),
    "tolerance_ticks": Bound(0, 4095, why="XL330: one revolution"),
}


@dataclass(frozen=True, slots=True)
class ServoSection:
    """The six platform servos: XL330-M288-T on a U2D2 (``dynamixel``), or simulated. The goal tick
    window is ``[stewart.servos]``."""

    backend: ServoBackend = ServoBackend.SIM
    dynamixel: DynamixelConfig = field(default_factory=DynamixelConfig)
    settle: SettleConfig = field(default_factory=SettleConfig)

    def __post_init__(self) -> None:
        if len(self.dynamixel.ids) != N_LEGS:
            raise ConfigError(
                f"dynamixel.ids: the Stewart platform has {N_LEGS} servos, got {list(self.dynamixel.ids)}"
            )


@dataclass(frozen=True, slots=True)
class ToFLampSection:
    """The QtPy ToF + lamp board on USB serial (firmware/qtpy_tof_lamp), or simulated."""

    backend: ToFLampBackend = ToFLampBackend.SIM
    qtpy: QtPyConfig = field(default_factory=QtPyConfig)
    lamp_warmup_s: float = 1.0  # "lamps on" is acknowledged this long after switching (halogen filament)

    def __post_init__(self) -> None:
        Bound(0, 60.0, why="the filament's time constant is 0.15 s").check("lamp_warmup_s", self.lamp_warmup_s)


@dataclass(frozen=True, slots=True)
class SpectrometerSection:
    """An Ocean Insight spectrometer through seabreeze, the Ibsen Pebble (not supported yet), or simulated."""

    backend: SpectrometerBackend = SpectrometerBackend.SIM
    seabreeze: SeabreezeConfig = field(default_factory=SeabreezeConfig)


@dataclass(frozen=True, slots=True)
class ArmSection:
    """A UR arm over RTDE (``ur``: its ``host`` is then required), or simulated."""

    backend: ArmBackend = ArmBackend.SIM
    ur: URConfig = field(default_factory=URConfig)

    def __post_init__(self) -> None:
        if self.backend is ArmBackend.UR and not self.ur.host:
            raise ConfigError("ur.host: required with backend 'ur' (the controller's address, e.g. 192.168.1.10)")


Matrix4 = tuple[tuple[float, float, float, float], ...]


@dataclass(frozen=True, slots=True)
class CameraSection:
    """The depth camera whose cloud the planner starts from (the paper's Azure Kinect): simulated, a
    user's cloud file or directory of frames (``file``), an Azure Kinect (pyk4a) or a RealSense
    (pyrealsense2). ``to_base`` is the paper's Camera To Arm Base Transform: a 4 × 4 rigid transform
    (rows; metres) taking camera-frame points (x right, y down, z forward) to the arm base frame.
    Required with a hardware or file backend; with ``sim`` it places the simulated camera (default:
    the [sim.camera] look-at pose)."""

    backend: CameraBackend = CameraBackend.SIM
    to_base: Matrix4 | None = None
    file: FileCameraConfig = field(default_factory=FileCameraConfig)
    azure_kinect: AzureKinectConfig = field(default_factory=AzureKinectConfig)
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)

    def __post_init__(self) -> None:
        if self.to_base is None:
            if self.backend is not CameraBackend.SIM:
                raise ConfigError(f"to_base: required with backend {self.backend.value!r} (the camera -> arm base "
                                  "transform, 4 rows of 4 numbers)")
            return
        check_rigid(self.to_base, "to_base")

    def pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(translation (3,), rotation (3, 3)) of the camera in the arm base frame, or None (sim default)."""
        if self.to_base is None:
            return None
        m = np.asarray(self.to_base, dtype=float)
        return m[:3, 3].copy(), m[:3, :3].copy()


def check_rigid(matrix: object, name: str, *, tolerance: float = 1e-6) -> np.ndarray:
    """A 4 × 4 proper rigid transform (orthonormal rotation, det +1, last row 0 0 0 1), or ConfigError."""
    m = np.asarray(matrix, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ConfigError(f"{name}: expected 4 rows of 4 finite numbers, got shape {m.shape}")
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=tolerance):
        raise ConfigError(f"{name}: the last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    error = float(np.abs(r.T @ r - np.eye(3)).max())
    if error > tolerance:
        raise ConfigError(f"{name}: the rotation is not orthonormal (|RᵀR − I| = {error:.2g}); a scale or "
                          "shear is not a camera pose")
    if np.linalg.det(r) < 0:
        raise ConfigError(f"{name}: the rotation is a reflection (det < 0): check the axis order")
    return m


@dataclass(frozen=True, slots=True)
class EmulatorSection:
    """Hardware-in-the-loop (config/rig.emulated.toml): with ``socket`` set, the rig's hardware is
    emulated on one simulated world ([sim], the scan's seed) by prospect_flow.sim.emulated, and every
    device node runs its real driver against it: the servo chain and the QtPy board on pseudo-terminals
    linked at their drivers' ``port``, seabreeze and ur_rtde stand-ins (and every ``sim`` device) on
    the local Unix socket ``socket``. ``prospect scan`` starts the emulator itself; ``prospect emulate``
    runs it alone. ``wire_log``: a JSON line per goal set and lamp switch the emulators received."""

    socket: str = ""
    wire_log: str = ""

    def __post_init__(self) -> None:
        if len(os.fsencode(self.socket)) > MAX_SOCKET_PATH:
            raise ConfigError(f"socket: a Unix socket path holds at most {MAX_SOCKET_PATH} bytes, got "
                              f"{len(os.fsencode(self.socket))} ({self.socket[:40]!r}...): use a shorter path")

    @property
    def enabled(self) -> bool:
        return bool(self.socket)


MAX_SOCKET_PATH = 107  # sockaddr_un.sun_path on Linux: 108 bytes with the final NUL

DeviceSection = ServoSection | ToFLampSection | SpectrometerSection | ArmSection | CameraSection

# rig config section == device node name -> its section type
DEVICES: Mapping[str, type] = {
    "servo": ServoSection,
    "tof_lamp": ToFLampSection,
    "spectrometer": SpectrometerSection,
    "arm": ArmSection,
    "camera": CameraSection,
}


@dataclass(frozen=True, slots=True)
class RigConfig:
    """A whole rig. ``path`` is the file it came from ("" for the defaults: everything simulated)."""

    servo: ServoSection = field(default_factory=ServoSection)
    tof_lamp: ToFLampSection = field(default_factory=ToFLampSection)
    spectrometer: SpectrometerSection = field(default_factory=SpectrometerSection)
    arm: ArmSection = field(default_factory=ArmSection)
    camera: CameraSection = field(default_factory=CameraSection)
    stewart: StewartGeometry = field(default_factory=StewartGeometry.prospect)
    sim: SimRigConfig = field(default_factory=SimRigConfig)
    emulator: EmulatorSection = field(default_factory=EmulatorSection)
    path: str = ""

    def __post_init__(self) -> None:
        self._check_ports()
        if not self.emulator.enabled:
            return
        if self.camera.backend not in (CameraBackend.SIM, CameraBackend.FILE):
            raise ConfigError(f"camera.backend: {self.camera.backend.value!r} cannot be emulated (an emulated rig "
                              "takes its cloud from 'sim' or 'file')")
        if self.spectrometer.backend is SpectrometerBackend.IBSEN_PEBBLE:
            raise ConfigError("spectrometer.backend: 'ibsen_pebble' cannot be emulated (use 'seabreeze' or 'sim')")
        if self.arm.backend is ArmBackend.UR and self.arm.ur.tcp_offset is not None:
            raise ConfigError("arm.ur.tcp_offset: the emulated arm's TCP is the Stewart base; leave it unset")

    def _check_ports(self) -> None:
        """One port (or socket) per device: the serial devices in use and the emulator's socket."""
        used: list[tuple[str, str]] = []
        if self.servo.backend is ServoBackend.DYNAMIXEL:
            used.append(("servo.dynamixel.port", self.servo.dynamixel.port))
        if self.tof_lamp.backend is ToFLampBackend.QTPY:
            used.append(("tof_lamp.qtpy.port", self.tof_lamp.qtpy.port))
        if self.emulator.enabled:
            used.append(("emulator.socket", self.emulator.socket))
        seen: dict[str, str] = {}
        for key, port in used:
            if not port:
                raise ConfigError(f"{key}: required with this backend (the device's path, e.g. /dev/ttyUSB0)")
            # hardware: one device under two names (a udev symlink and its target) is one port; the
            # emulator makes its links itself, so its names are compared as written
            path = os.path.expanduser(port)
            where = os.path.abspath(path) if self.emulator.enabled else os.path.realpath(path)
            if where in seen:
                raise ConfigError(f"{key}: {port!r} is also {seen[where]}: two devices cannot share one port")
            seen[where] = key

    @classmethod
    def from_mapping(cls, doc: Mapping[str, object], *, path: str = "") -> RigConfig:
        """From a parsed rig TOML; unknown sections and keys, wrong types and bad values raise ConfigError."""
        from prospect_flow.runtime.config import config_from_mapping

        if not isinstance(doc, Mapping):
            raise ConfigError(f"rig config: expected a table, got {type(doc).__name__}")
        known = (*DEVICES, "stewart", "sim", "emulator")
        unknown = sorted(set(doc) - set(known))
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown section (known: {', '.join(known)})")
        values: dict[str, object] = {
            name: config_from_mapping(kind, doc[name], section=name) for name, kind in DEVICES.items() if name in doc
        }
        if "stewart" in doc:
            values["stewart"] = StewartGeometry.from_mapping(doc)
        if "sim" in doc:
            values["sim"] = SimRigConfig.from_mapping(doc["sim"], section="sim")  # type: ignore[arg-type]
        if "emulator" in doc:
            values["emulator"] = config_from_mapping(EmulatorSection, doc["emulator"], section="emulator")
        return cls(**values, path=path)  # type: ignore[arg-type]

    def to_mapping(self) -> dict:
        """Every section with every key (the resolved rig), as `from_mapping` reads it back."""
        from prospect_flow.runtime.config import config_to_mapping

        out = {name: config_to_mapping(getattr(self, name)) for name in DEVICES}
        out["stewart"] = self.stewart.to_mapping()
        out["sim"] = self.sim.to_mapping()
        if self.emulator.enabled:
            out["emulator"] = config_to_mapping(self.emulator)
        return out

    def section(self, device: str) -> DeviceSection:
        if device not in DEVICES:
            raise ConfigError(f"no device {device!r} in the rig config (devices: {', '.join(DEVICES)})")
        return getattr(self, device)


def load_rig(path: str | Path) -> RigConfig:
    """Read and check a rig TOML file; errors name the file and the key path."""
    from prospect_flow.runtime.config import read_toml

    path = Path(path)
    doc = read_toml(path, what="rig config")
    try:
        return RigConfig.from_mapping(doc, path=str(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from e


# --- backends ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class Backend(Generic[T]):
    """An opened device backend, a context manager: ``device`` implements the device's protocol
    (drivers/protocols.py); ``sim`` is the simulated world behind a ``sim`` backend (None on hardware,
    and on an emulated rig, whose world is the emulator's). On an emulated rig ``place_reference``
    has the emulator's operator cap the fiber ("dark") or show the white tile ("white"; None: clear it),
    ``camera_pose`` gives the emulated sim camera's pose, and ``client`` is the emulator connection."""

    device: T
    sim: SimRig | None = None
    place_reference: Callable[[str | None], None] | None = None
    camera_pose: Callable[[], tuple[np.ndarray, np.ndarray]] | None = None
    client: EmulatorClient | None = None

    def close(self) -> None:
        """Leave the device safe (torque off, lamps off, arm stopped) and release it; idempotent."""
        try:
            self.device.close()  # type: ignore[attr-defined]
        finally:
            if self.client is not None:
                self.client.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            self.device.__exit__(exc_type, exc, tb)  # type: ignore[attr-defined]
        finally:
            if self.client is not None:
                self.client.close()


_SIM_DEVICES = {"servo": "servos", "tof_lamp": "tof_lamp", "spectrometer": "spectrometer", "arm": "arm",
                "camera": "camera"}


def _dynamixel(rig: RigConfig) -> DynamixelBus:
    window = rig.stewart.servos  # the calibration IK checks goals against: the bus enforces the same window
    assert window is not None  # StewartGeometry fills it in
    return DynamixelBus(rig.servo.dynamixel, tick_min=window.tick_min, tick_max=window.tick_max)


# (device, hardware backend) -> its driver, opened on the rig's settings; every other backend is "sim"
_HARDWARE: Mapping[tuple[str, str], Callable[[RigConfig], object]] = {
    ("servo", "dynamixel"): _dynamixel,
    ("tof_lamp", "qtpy"): lambda rig: QtPyToFLampBoard(rig.tof_lamp.qtpy),
    ("spectrometer", "seabreeze"): lambda rig: SeabreezeSpectrometer(rig.spectrometer.seabreeze),
    ("spectrometer", "ibsen_pebble"): lambda rig: IbsenPebble(),  # says "not supported yet"
    ("arm", "ur"): lambda rig: URArm(rig.arm.ur),
    ("camera", "file"): lambda rig: FileCamera(rig.camera.file),
    ("camera", "azure_kinect"): lambda rig: AzureKinect(rig.camera.azure_kinect),
    ("camera", "realsense"): lambda rig: RealSense(rig.camera.realsense),
}


def sim_world(rig: RigConfig, *, seed: int, clock: ManualClock | None = None) -> SimRig:
    """The simulated world of this rig: its [sim] section, its Stewart geometry, the scan's seed
    (`clock`: the world's clock, default one from 0 ns)."""
    from dataclasses import replace

    from prospect_flow.kinematics.rotations import Pose
    from prospect_flow.sim import SimRig

    pose = rig.camera.pose()
    return SimRig(replace(rig.sim, seed=int(seed)), geometry=rig.stewart, clock=clock,
                  camera_pose=Pose(*pose) if pose is not None else None)


def open_backend(rig: RigConfig, device: str, *, seed: int) -> Backend:
    """Open `device`'s backend ("servo", "tof_lamp", "spectrometer", "arm") as the rig config says.

    A ``sim`` backend gets a simulated world of its own (``[sim]``, the rig's geometry, `seed`);
    hardware backends raise DriverError (or MissingSDKError naming the extra to install) when the
    device cannot be opened."""
    backend = rig.section(device).backend.value
    if rig.emulator.enabled:
        return _emulated(rig, device, backend)
    if backend != "sim":
        return Backend(_HARDWARE[device, backend](rig))
    world = sim_world(rig, seed=seed)
    return Backend(getattr(world, _SIM_DEVICES[device]), world)


def _emulated(rig: RigConfig, device: str, backend: str) -> Backend:
    """`device` on an emulated rig: its real driver against the emulator (serial devices on their
    ptys, the others through the API socket), or the emulator world's own device for ``sim``."""
    from prospect_flow.drivers.emulators.remote import EmulatorClient, RemoteObject, rtde_interfaces, seabreeze_api

    if (device, backend) in (("servo", "dynamixel"), ("tof_lamp", "qtpy"), ("camera", "file")):
        return Backend(_HARDWARE[device, backend](rig))  # the emulator serves their ports
    client = EmulatorClient(rig.emulator.socket)
    try:
        operator = RemoteObject(client, "operator")
        extras: dict[str, object] = {"client": client}
        if device == "spectrometer":
            extras["place_reference"] = operator.place_reference
        if backend == "sim":
            device_obj: object = RemoteObject(client, device)
            if device == "camera":
                extras["camera_pose"] = device_obj.pose  # type: ignore[attr-defined]
        elif backend == "seabreeze":
            device_obj = SeabreezeSpectrometer(rig.spectrometer.seabreeze, api=seabreeze_api(client))  # type: ignore[arg-type]
        elif backend == "ur":
            control, receive = rtde_interfaces(client)
            device_obj = URArm(rig.arm.ur, control=control, receive=receive)  # type: ignore[arg-type]
        else:  # pragma: no cover - RigConfig refuses the rest
            raise ConfigError(f"{device}.backend: {backend!r} cannot be emulated")
        return Backend(device_obj, **extras)  # type: ignore[arg-type]
    except BaseException:
        client.close()
        raise


def section_keys(device: str) -> tuple[str, ...]:
    """Every key of a device section in declaration order, sub-table keys dotted ("dynamixel.port"):
    the keys the example config documents."""

    def keys(cls: type, prefix: str) -> list[str]:
        hints = typing.get_type_hints(cls)
        out = []
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            if isinstance(hint, type) and dataclasses.is_dataclass(hint):
                out += keys(hint, f"{prefix}{f.name}.")
            else:
                out.append(prefix + f.name)
        return out

    return tuple(keys(DEVICES[device], ""))
