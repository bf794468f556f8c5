"""The rig config: which backend drives each device, and its settings (config/rig.example.toml).

One TOML file describes a rig. ``[servo]``, ``[tof_lamp]``, ``[spectrometer]`` and ``[arm]`` each pick
a backend (``sim`` by default, so an empty file is the simulated rig) and its settings; ``[stewart]``
is the platform geometry and servo calibration (the tick window the servo driver enforces is the one
IK checks against); ``[sim]`` configures the simulated world behind every ``sim`` backend.

    rig = load_rig("rig.toml")
    with open_backend(rig, "servo") as backend:
        backend.device.write_goal_ticks(ticks)

Unknown keys and wrong types raise ConfigError naming the key path; the settings of each selected
hardware backend are checked by its driver's config at load time, before any port is opened.
Vendor SDKs are imported only when a backend is opened, inside its driver.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Generic, Self, TypeVar

from prospect_flow.errors import ConfigError
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.sim.config import SimRigConfig

if TYPE_CHECKING:
    from prospect_flow.sim import SimRig

__all__ = [
    "DEVICES",
    "ArmBackend",
    "ArmSection",
    "Backend",
    "RigConfig",
    "ServoBackend",
    "ServoSection",
    "SpectrometerBackend",
    "SpectrometerSection",
    "ToFLampBackend",
    "ToFLampSection",
    "load_rig",
    "open_backend",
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


def _positive(section: str, obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ConfigError(f"{section}.{name}: must be positive, got {value!r}")


@dataclass(frozen=True, slots=True)
class ServoSection:
    """Six XL330-M288-T on a U2D2 (Protocol 2.0). Profile velocity in 0.229 rev/min, profile acceleration
    in 214.577 rev/min² (0 = unlimited), gains in the servo's raw units; the tick window is [stewart.servos]."""

    backend: ServoBackend = ServoBackend.SIM
    port: str = "/dev/ttyUSB0"
    baudrate: int = 57600
    ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    profile_velocity: int = 100
    profile_acceleration: int = 20
    position_p_gain: int = 400
    position_i_gain: int = 0
    position_d_gain: int = 0
    latency_ms: float = 16.0  # USB-serial latency timer (U2D2/FTDI default 16 ms)
    reboot_on_error: bool = True
    boot_timeout_s: float = 2.0
    retries: int = 1
    # Settling (hardware): poll Present Position until every servo is within settle_tolerance_ticks of
    # its goal, or none moved more than that for settle_still_s; an error after settle_timeout_s.
    settle_timeout_s: float = 3.0
    settle_poll_s: float = 0.01
    settle_still_s: float = 0.1
    settle_tolerance_ticks: int = 3

    def __post_init__(self) -> None:
        if len(self.ids) != 6:
            raise ConfigError(f"servo.ids: the Stewart platform has 6 servos, got {list(self.ids)}")
        _positive("servo", self, "settle_timeout_s", "settle_still_s")
        if self.settle_poll_s < 0 or self.settle_tolerance_ticks < 0:
            raise ConfigError("servo.settle_poll_s and servo.settle_tolerance_ticks must not be negative")


@dataclass(frozen=True, slots=True)
class ToFLampSection:
    """The QtPy ToF + lamp board on USB serial (firmware/qtpy_tof_lamp); timeouts in seconds."""

    backend: ToFLampBackend = ToFLampBackend.SIM
    port: str = "/dev/ttyACM0"
    baudrate: int = 115200
    timeout_s: float = 0.5
    ack_timeout_s: float = 0.25
    hello_timeout_s: float = 2.0
    lamp_warmup_s: float = 1.0  # "lamps on" is acknowledged this long after switching (halogen filament)

    def __post_init__(self) -> None:
        if not self.lamp_warmup_s >= 0:
            raise ConfigError(f"tof_lamp.lamp_warmup_s: must not be negative, got {self.lamp_warmup_s!r}")


@dataclass(frozen=True, slots=True)
class SpectrometerSection:
    backend: SpectrometerBackend = SpectrometerBackend.SIM
    serial_number: str = ""  # seabreeze: empty = the first Ocean Insight device found
    integration_time_us: int = 10_000  # until a capture request asks for another
    correct_dark_counts: bool = False
    correct_nonlinearity: bool = False
    discard_after_change: bool = True

    def __post_init__(self) -> None:
        _positive("spectrometer", self, "integration_time_us")


@dataclass(frozen=True, slots=True)
class ArmSection:
    """A UR arm over RTDE. Tool speed m/s, acceleration and stop deceleration m/s², tcp_offset [x, y, z, rx,
    ry, rz] (m, rotation vector) from the flange to the Stewart base."""

    backend: ArmBackend = ArmBackend.SIM
    host: str = ""
    speed_m_s: float = 0.05
    acceleration_m_s2: float = 0.3
    stop_deceleration_m_s2: float = 1.2
    tcp_offset: tuple[float, float, float, float, float, float] | None = None
    position_tolerance_m: float = 1e-3
    rotation_tolerance_rad: float = 0.01
    poll_s: float = 0.008
    move_timeout_s: float = 60.0


DeviceSection = ServoSection | ToFLampSection | SpectrometerSection | ArmSection

# rig config section == device node name -> its section type
DEVICES: Mapping[str, type] = {
    "servo": ServoSection,
    "tof_lamp": ToFLampSection,
    "spectrometer": SpectrometerSection,
    "arm": ArmSection,
}


@dataclass(frozen=True, slots=True)
class RigConfig:
    """A whole rig. ``path`` is the file it came from ("" for the defaults: everything simulated)."""

    servo: ServoSection = field(default_factory=ServoSection)
    tof_lamp: ToFLampSection = field(default_factory=ToFLampSection)
    spectrometer: SpectrometerSection = field(default_factory=SpectrometerSection)
    arm: ArmSection = field(default_factory=ArmSection)
    stewart: StewartGeometry = field(default_factory=StewartGeometry.prospect)
    sim: SimRigConfig = field(default_factory=SimRigConfig)
    path: str = ""

    @classmethod
    def from_mapping(cls, doc: Mapping[str, object], *, path: str = "") -> RigConfig:
        """From a parsed rig TOML; unknown sections and keys, wrong types and bad values raise ConfigError."""
        from prospect_flow.config import config_from_mapping

        if not isinstance(doc, Mapping):
            raise ConfigError(f"rig config: expected a table, got {type(doc).__name__}")
        known = (*DEVICES, "stewart", "sim")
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
        rig = cls(**values, path=path)  # type: ignore[arg-type]
        for device in DEVICES:
            _check_driver_settings(rig, device)
        return rig

    def section(self, device: str) -> DeviceSection:
        if device not in DEVICES:
            raise ConfigError(f"no device {device!r} in the rig config (devices: {', '.join(DEVICES)})")
        return getattr(self, device)


def load_rig(path: str | Path) -> RigConfig:
    """Read and check a rig TOML file; errors name the file and the key path."""
    from prospect_flow.config import read_toml

    path = Path(path)
    doc = read_toml(path)
    try:
        return RigConfig.from_mapping(doc, path=str(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from e


# --- backends ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class Backend(Generic[T]):
    """An opened device backend, a context manager: ``device`` implements the device's protocol
    (drivers/protocols.py); ``sim`` is the simulated world behind a ``sim`` backend (None on hardware)."""

    device: T
    sim: SimRig | None = None

    def close(self) -> None:
        """Leave the device safe (torque off, lamps off, arm stopped) and release it; idempotent."""
        self.device.close()  # type: ignore[attr-defined]

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.device.__exit__(exc_type, exc, tb)  # type: ignore[attr-defined]


_SIM_DEVICES = {"servo": "servos", "tof_lamp": "tof_lamp", "spectrometer": "spectrometer", "arm": "arm"}


def _servo_config(rig: RigConfig):
    from prospect_flow.drivers.dynamixel import DynamixelConfig

    s, cal = rig.servo, rig.stewart.servos
    try:
        return DynamixelConfig(
            s.port, s.baudrate, s.ids, tuple(cal.tick_min.tolist()), tuple(cal.tick_max.tolist()),
            s.profile_velocity, s.profile_acceleration, s.position_p_gain, s.position_i_gain, s.position_d_gain,
            s.latency_ms, reboot_on_error=s.reboot_on_error, boot_timeout_s=s.boot_timeout_s, retries=s.retries,
        )
    except ConfigError as e:  # the driver names its keys "dynamixel.*": here they live in [servo]
        raise ConfigError(str(e).replace("dynamixel.", "servo.", 1)) from None


def _open_dynamixel(rig: RigConfig) -> Backend:
    from prospect_flow.drivers.dynamixel import DynamixelBus

    return Backend(DynamixelBus.from_config(_servo_config(rig)))


def _qtpy_options(rig: RigConfig) -> dict[str, object]:
    t = rig.tof_lamp
    return {"baudrate": t.baudrate, "timeout_s": t.timeout_s, "ack_timeout_s": t.ack_timeout_s,
            "hello_timeout_s": t.hello_timeout_s}


def _open_qtpy(rig: RigConfig) -> Backend:
    from prospect_flow.drivers.qtpy import QtPyToFLampBoard

    return Backend(QtPyToFLampBoard(rig.tof_lamp.port, **_qtpy_options(rig)))  # type: ignore[arg-type]


def _spectrometer_options(rig: RigConfig) -> dict[str, object]:
    s = rig.spectrometer
    return {"integration_time_us": s.integration_time_us, "correct_dark_counts": s.correct_dark_counts,
            "correct_nonlinearity": s.correct_nonlinearity, "discard_after_change": s.discard_after_change}


def _open_spectrometer(rig: RigConfig) -> Backend:
    from prospect_flow.drivers.spectrometers import BACKENDS

    s = rig.spectrometer
    return Backend(BACKENDS[s.backend.value](s.serial_number or None, **_spectrometer_options(rig)))


def _ur_options(rig: RigConfig) -> dict[str, object]:
    a = rig.arm
    return {"speed_m_s": a.speed_m_s, "acceleration_m_s2": a.acceleration_m_s2,
            "stop_deceleration_m_s2": a.stop_deceleration_m_s2, "tcp_offset": a.tcp_offset,
            "position_tolerance_m": a.position_tolerance_m, "rotation_tolerance_rad": a.rotation_tolerance_rad,
            "poll_s": a.poll_s, "move_timeout_s": a.move_timeout_s}


def _open_ur(rig: RigConfig) -> Backend:
    from prospect_flow.drivers.ur import URArm

    return Backend(URArm(rig.arm.host, **_ur_options(rig)))  # type: ignore[arg-type]


def _check_qtpy(rig: RigConfig) -> None:
    from prospect_flow.drivers.qtpy import QtPyConfig

    QtPyConfig(rig.tof_lamp.port, **_qtpy_options(rig))  # type: ignore[arg-type]


def _check_seabreeze(rig: RigConfig) -> None:
    from prospect_flow.drivers.spectrometers import SeabreezeConfig

    SeabreezeConfig(rig.spectrometer.serial_number or None, **_spectrometer_options(rig))  # type: ignore[arg-type]


def _check_ur(rig: RigConfig) -> None:
    from prospect_flow.drivers.ur import URConfig

    if not rig.arm.host:
        raise ConfigError("arm.host: required with backend 'ur' (the controller's address, e.g. 192.168.1.10)")
    URConfig(rig.arm.host, **_ur_options(rig))  # type: ignore[arg-type]


def _ignore(rig: RigConfig) -> None:
    pass


# (device, backend) -> (check the settings at load, open); the sim backends share _open_sim
_REGISTRY: Mapping[tuple[str, str], tuple[Callable[[RigConfig], None], Callable[[RigConfig], Backend] | None]] = {
    ("servo", "dynamixel"): (_servo_config, _open_dynamixel),
    ("tof_lamp", "qtpy"): (_check_qtpy, _open_qtpy),
    ("spectrometer", "seabreeze"): (_check_seabreeze, _open_spectrometer),
    ("spectrometer", "ibsen_pebble"): (_ignore, _open_spectrometer),  # opening says "not supported yet"
    ("arm", "ur"): (_check_ur, _open_ur),
    **{(device, "sim"): (_ignore, None) for device in DEVICES},
}


def _check_driver_settings(rig: RigConfig, device: str) -> None:
    check, _ = _REGISTRY[device, rig.section(device).backend.value]
    check(rig)


def _open_sim(rig: RigConfig, device: str) -> Backend:
    from prospect_flow.sim import SimRig

    world = SimRig(rig.sim)
    return Backend(getattr(world, _SIM_DEVICES[device]), world)


def open_backend(rig: RigConfig, device: str) -> Backend:
    """Open `device`'s backend ("servo", "tof_lamp", "spectrometer", "arm") as the rig config says.

    A ``sim`` backend gets a simulated world of its own (``[sim]``); hardware backends raise DriverError
    (or MissingSDKError naming the extra to install) when the device cannot be opened."""
    _, opener = _REGISTRY[device, rig.section(device).backend.value]
    return _open_sim(rig, device) if opener is None else opener(rig)


def section_keys(device: str) -> tuple[str, ...]:
    """The keys of a device section, in declaration order (the example config documents each)."""
    return tuple(f.name for f in dataclasses.fields(DEVICES[device]))
