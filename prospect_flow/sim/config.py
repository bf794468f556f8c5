"""Configuration of the simulated rig: one frozen dataclass per device, gathered in SimRigConfig.

Units are SI unless the name says otherwise; times that the clock advances by are integer ns.
Defaults describe the PROSPECT hardware (see each field's comment for the source or the tuning).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from prospect_flow.errors import ConfigError
from prospect_flow.sim.light import RoomSpectrum
from prospect_flow.sim.spectra import DEFAULT_WAVELENGTH_COEFFS

__all__ = [
    "ArmSimConfig",
    "CameraSimConfig",
    "LampSimConfig",
    "RoomLightSimConfig",
    "ServoSimConfig",
    "SimRigConfig",
    "SpectrometerSimConfig",
    "ToFSimConfig",
]


@dataclass(frozen=True, slots=True)
class ServoSimConfig:
    """XL330 servos: rate limit, position dead-band and gear play.

    Dead-band and play are tuned so that the paper's validation box gives its 3.73 mm mean position
    error (FK of the present ticks vs the commanded pose), not taken from a datasheet.
    """

    max_speed_rad_s: float = 4.0  # Profile Velocity; the XL330 no-load speed is ~10 rad/s
    deadband_rad: float = math.radians(4.0)  # output stops up to this far short of the goal, on the approach side
    backlash_rad: float = math.radians(6.5)  # gear + horn play, taken up in the direction of the load torque
    spread: float = 0.5  # each servo's dead-band and play are drawn in nominal × [1 − spread, 1 + spread]
    platform_mass_kg: float = 0.20  # platform, lamps, ToF board and fiber ferrule
    transaction_ns: int = 1_000_000  # one sync read/write on the bus at 57600 baud


@dataclass(frozen=True, slots=True)
class LampSimConfig:
    """Three miniature QTH lamps on the platform, 60° off the ToF sensors, aimed at the nominal spot."""

    filament_k: float = 3000.0
    ambient_k: float = 300.0
    warmup_s: float = 0.15  # filament heating time constant: wait ≥ 1 s after switching on
    cooldown_s: float = 0.008  # filament cooling time constant
    radius_m: float = 0.018
    angles_deg: tuple[float, float, float] = (-30.0, 90.0, 210.0)
    aim_distance_m: float = 0.03  # the three beams cross on the probe axis this far out
    beam_exponent: float = 4.0  # cos^m beam profile (half power at ~34°)
    # luminous flux of one hot lamp (its intensity on the beam axis is flux·(m + 1)/2π): the paper gives
    # 5 V miniature QTH lamps (Ocean Insight) without a rating; 15 lm is a 5 V ~1 W halogen bulb (assumed)
    luminous_flux_lm: float = 15.0
    switch_ns: int = 2_000_000  # MOSFET switch + board acknowledgement


@dataclass(frozen=True, slots=True)
class SpectrometerSimConfig:
    """VNIR grating spectrometer (Ibsen Pebble VIS-NIR class), 400 µm NA 0.50 fiber."""

    bands: int = 256
    wavelength_coeffs: tuple[float, ...] = DEFAULT_WAVELENGTH_COEFFS
    max_count: float = 65535.0  # 16-bit ADC
    integration_time_us: int = 10_000
    min_integration_time_us: int = 100
    max_integration_time_us: int = 10_000_000
    readout_us: int = 1_000
    bias_counts: float = 1000.0  # electronic offset, independent of the integration time
    dark_rate_counts_s: float = 20_000.0  # mean dark current; 200 counts at 10 ms
    dark_pattern: float = 0.2  # per-pixel dark current fixed pattern, relative spread
    read_noise_counts: float = 5.0
    electrons_per_count: float = 1.5  # shot noise is Poisson in electrons
    white_peak_fraction: float = 0.6  # a Lambertian white at the reference distance peaks at this × max_count
    na: float = 0.5
    tile_reflectance: float = 0.99  # Spectralon
    reference_distance_m: float = 0.03  # the white tile is held at the nominal scan distance
    max_cone_depth_m: float = 0.25  # farther surfaces contribute nothing measurable
    visibility_tolerance_m: float = 3e-4
    # surface elements integrated per footprint: a larger cone is thinned evenly (areas scaled up) so a
    # new pose costs the same on any scene density (1M points: ~0.25 mm² per element at 3 cm)
    max_elements: int = 4096
    specular: bool = True  # the surfaces' microfacet specular lobe (sim.brdf); False: Lambertian bodies only
    lamp_shadows: bool = True  # each element's ray toward each lamp (False: lamps light every element)

    def __post_init__(self) -> None:
        if self.max_elements < 64:
            raise ConfigError(f"max_elements: need at least 64 surface elements, got {self.max_elements}")


@dataclass(frozen=True, slots=True)
class RoomLightSimConfig:
    """Room light reaching the scene and so the fiber (sim.light): not removed by the dark reference.

    500 lx at the table: the maintained illuminance EN 12464-1:2021 asks for in laboratories.
    """

    spectrum: RoomSpectrum = RoomSpectrum.FLUORESCENT
    illuminance_lux: float = 500.0  # horizontal, at the table, unshaded; 0: a dark room
    shade_radius_m: float = 0.065  # the probe's top platform (r ≈ 65 mm) shades the surface under it
    directions: int = 48  # sky directions sampled per surface element

    def __post_init__(self) -> None:
        if not (math.isfinite(self.illuminance_lux) and self.illuminance_lux >= 0.0):
            raise ConfigError(f"illuminance_lux: must be a finite number >= 0, got {self.illuminance_lux!r}")
        if self.directions < 8:
            raise ConfigError(f"directions: need at least 8, got {self.directions}")


@dataclass(frozen=True, slots=True)
class ToFSimConfig:
    """Three VL53L4CD on the platform (positions from kinematics.tof.ToFLayout)."""

    timing_budget_ns: int = 20_000_000  # per sensor; the multiplexer reads them one after another
    half_angle_deg: float = 9.0  # 18° field of view
    range_noise_m: float = 0.001
    resolution_m: float = 0.001  # the sensor reports whole millimetres
    sigma_threshold_m: float = 0.015  # spread of the returns above this: SIGMA_ABOVE_THRESHOLD
    signal_threshold: float = 0.5  # albedo·cos/d² (m⁻²) below this: SIGNAL_BELOW_THRESHOLD (white to 1.4 m)
    interference_threshold: float = 1e-3  # lamp 940 nm emission (relative to hot) that corrupts ranging


@dataclass(frozen=True, slots=True)
class ArmSimConfig:
    """UR3-class arm moving the Stewart base; joint-space moves, measured pose = actual pose."""

    speed_m_s: float = 0.25
    angular_speed_rad_s: float = 1.0
    settle_s: float = 0.1
    repeatability_m: float = 1e-5  # σ per axis (UR3e: ±0.03 mm)
    repeatability_rad: float = 5e-5  # σ per axis
    home_joints_rad: tuple[float, ...] = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True, slots=True)
class CameraSimConfig:
    """Depth camera above the table (Azure Kinect NFOV class), looking at the scene."""

    width: int = 640
    height: int = 576
    fx: float = 504.0
    fy: float = 504.0
    scale: float = 1.0  # resolution relative to width × height (fx, fy scale alike); small recordings: 0.25
    eye_m: tuple[float, float, float] = (0.03, 0.0, 0.60)  # in the world (arm base) frame
    target_m: tuple[float, float, float] | None = None  # default: the scene centre, 3 cm up
    range_noise_m: float = 0.001
    range_noise_per_m2: float = 0.002  # σ = range_noise_m + this × range²
    dropout: float = 0.01  # random invalid pixels
    grazing_cos: float = 0.12  # surfaces seen more obliquely than this give no return
    min_range_m: float = 0.25
    max_range_m: float = 2.5
    flying_pixels: float = 0.5  # fraction of depth-edge pixels returning a mix of both sides
    edge_jump_m: float = 0.02
    frame_ns: int = 33_333_333

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0.0):
            raise ConfigError(f"scale: must be a finite number > 0, got {self.scale!r}")
        if round(self.width * self.scale) < 1 or round(self.height * self.scale) < 1:
            raise ConfigError(f"scale: {self.scale} leaves no pixel of the {self.width} × {self.height} image")


@dataclass(frozen=True, slots=True)
class SimRigConfig:
    """The whole simulated rig. Config section: "sim" (with sub-tables per device).

    ``seed`` seeds the scene and every device's noise; it is the scan's (``[scan].seed``), so the
    ``[sim]`` table never holds it: from_mapping refuses it and to_mapping leaves it out.
    """

    scene: str = "checker"
    n_points: int = 400_000
    seed: int = 0  # set by whoever builds the world from the scan document, not by the [sim] table
    scene_center_m: tuple[float, float] = (0.30, 0.0)
    servo: ServoSimConfig = field(default_factory=ServoSimConfig)
    lamps: LampSimConfig = field(default_factory=LampSimConfig)
    room_light: RoomLightSimConfig = field(default_factory=RoomLightSimConfig)
    spectrometer: SpectrometerSimConfig = field(default_factory=SpectrometerSimConfig)
    tof: ToFSimConfig = field(default_factory=ToFSimConfig)
    arm: ArmSimConfig = field(default_factory=ArmSimConfig)
    camera: CameraSimConfig = field(default_factory=CameraSimConfig)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, object], *, section: str = "sim") -> SimRigConfig:
        """From a config table; device sub-tables by field name; unknown keys (``seed`` too) raise
        ConfigError. The seed is left at 0: set it from the scan's with dataclasses.replace."""
        from prospect_flow.runtime.config import config_from_mapping

        if not isinstance(mapping, Mapping):
            raise ConfigError(f"{section}: expected a table of options, got {type(mapping).__name__}")
        if "seed" in mapping:
            raise ConfigError(
                f"{section}.seed: unknown option: the world's seed is [scan].seed (one seed per scan), "
                f"remove it from [{section}]"
            )
        values = {
            name: config_from_mapping(kind, mapping[name], section=f"{section}.{name}")
            for name, kind in _DEVICE_SECTIONS.items()
            if name in mapping
        }
        flat = {k: v for k, v in mapping.items() if k not in _DEVICE_SECTIONS}
        base = config_from_mapping(_FlatRig, flat, section=section)
        return cls(**{f.name: getattr(base, f.name) for f in dataclasses.fields(_FlatRig)}, **values)

    def to_mapping(self) -> dict:
        """The TOML-ready "sim" table (seed left out: it is the scan's); from_mapping reads it back."""
        from prospect_flow.runtime.config import config_to_mapping

        return config_to_mapping(self, exclude=("seed",))


_DEVICE_SECTIONS = {
    "servo": ServoSimConfig,
    "lamps": LampSimConfig,
    "room_light": RoomLightSimConfig,
    "spectrometer": SpectrometerSimConfig,
    "tof": ToFSimConfig,
    "arm": ArmSimConfig,
    "camera": CameraSimConfig,
}


# the top-level (non-device) options of a "sim" table, for config_from_mapping (the seed is the scan's)
_FlatRig = dataclasses.make_dataclass(
    "_FlatRig",
    [
        (f.name, f.type, field(default=f.default))
        for f in dataclasses.fields(SimRigConfig)
        if f.name not in _DEVICE_SECTIONS and f.name != "seed"
    ],
    frozen=True,
    namespace={"__module__": __name__},
)
