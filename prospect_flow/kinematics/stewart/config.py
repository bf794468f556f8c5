"""The ``[stewart]`` table of a rig config and its ``[stewart.servos]`` sub-table, as typed, checked dataclasses.

Lengths in metres. Every ``*_deg`` angle may be given in radians as ``*_rad`` instead (not both). The
anchors are given either explicitly (``base_anchors_m``, ``platform_anchors_m``, ``beta_deg``) or as
the paper's parameters (``base_radius_m``, ``platform_radius_m``, ``theta_b_deg``, ``theta_p_deg``,
optionally ``base_anchor_z_m``, ``platform_anchor_z_m``). The physical limits: the rod ends'
misalignment at the horn and at the platform (``*_joint_max_misalignment_deg``), the platform pins'
axes (``platform_joint_axes``, platform frame), the rods' radius (``rod_radius_m``) and the platform
plate's (``platform_plate_radius_m``). A key left out is None here; :meth:`StewartGeometry.from_mapping`
fills it with the published PROSPECT value. Every number given is bounded (``_BOUNDS``): lengths to a
metre (the platform is a UR3e's end effector), angles to a turn.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from prospect_flow.errors import ConfigError, KinematicsError
from prospect_flow.kinematics.stewart.servos import (
    PROSPECT_DIRECTION,
    TICKS_CENTRE,
    TICKS_PER_REV,
    ServoCalibration,
)
from prospect_flow.runtime.config import Bound, config_from_mapping, config_to_mapping

__all__ = ["SECTION", "ServoTable", "StewartTable", "read_stewart_table"]

SECTION = "stewart"

Vec3 = tuple[float, float, float]
Rows6 = tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3]
Floats6 = tuple[float, float, float, float, float, float]
Ints = int | tuple[int, int, int, int, int, int]  # one value for every servo, or six

_EXPLICIT_KEYS = ("base_anchors_m", "platform_anchors_m", "beta_deg")
_PARAMETRIC_KEYS = ("base_radius_m", "platform_radius_m", "theta_b_deg", "theta_p_deg")
_ANCHOR_Z_KEYS = ("base_anchor_z_m", "platform_anchor_z_m")
_ANGLES = (
    "servo_min",
    "servo_max",
    "beta",
    "theta_b",
    "theta_p",
    "horn_joint_max_misalignment",
    "platform_joint_max_misalignment",
)
_MISALIGNMENTS = ("horn_joint_max_misalignment", "platform_joint_max_misalignment")

# The platform is a UR3e's end effector (0.5 m reach, 3 kg payload): published horn 40 mm, rod 100 mm,
# anchors on a 64 mm radius, so every length is bounded by a metre.
_LENGTH = Bound(-1.0, 1.0, why="the platform is a UR3e's end effector")
_BOUNDS = {
    "horn_length_m": Bound(hi=1.0, positive=True, why="the platform is a UR3e's end effector: the horn is 40 mm"),
    "rod_length_m": Bound(hi=1.0, positive=True, why="the platform is a UR3e's end effector: the rod is 100 mm"),
    "servo_min_deg": Bound(-180.0, 180.0, why="half a servo turn"),
    "servo_min_rad": Bound(-math.pi, math.pi, why="half a servo turn"),
    "servo_max_deg": Bound(-180.0, 180.0, why="half a servo turn"),
    "servo_max_rad": Bound(-math.pi, math.pi, why="half a servo turn"),
    # z of the platform above the servo axes (the base frame's z points towards the platform)
    "neutral_height_m": Bound(hi=2.0, positive=True, why="a horn and a rod of at most 1 m each"),
    "base_radius_m": Bound(hi=1.0, positive=True, why="the platform is a UR3e's end effector"),
    "platform_radius_m": Bound(hi=1.0, positive=True, why="the platform is a UR3e's end effector"),
    "theta_b_deg": Bound(0, 120.0, why="the three anchor pairs are 120° apart"),
    "theta_b_rad": Bound(0, 2.0 * math.pi / 3.0, why="the three anchor pairs are 2π/3 apart"),
    "theta_p_deg": Bound(0, 120.0, why="the three anchor pairs are 120° apart"),
    "theta_p_rad": Bound(0, 2.0 * math.pi / 3.0, why="the three anchor pairs are 2π/3 apart"),
    "base_anchor_z_m": _LENGTH,
    "platform_anchor_z_m": _LENGTH,
    "rod_radius_m": Bound(0, 0.1, why="the M3 rods are 2.5 mm"),
    "platform_plate_radius_m": Bound(0, 1.0, why="the platform is a UR3e's end effector"),
}
_ELEMENT_BOUNDS = {  # every value of these lists
    "base_anchors_m": _LENGTH,
    "platform_anchors_m": _LENGTH,
    "beta_deg": Bound(-360.0, 360.0, why="one turn"),
    "beta_rad": Bound(-2.0 * math.pi, 2.0 * math.pi, why="one turn"),
}


def _shown(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True, slots=True)
class ServoTable:
    """``[stewart.servos]``: ticks = zero_ticks + direction · α · 4096 / 2π, per servo.

    Without ``tick_min``/``tick_max`` the goal window is the servo angle window rounded to ticks.
    """

    direction: Ints = PROSPECT_DIRECTION
    zero_ticks: Ints = TICKS_CENTRE
    tick_min: Ints | None = None
    tick_max: Ints | None = None

    def __post_init__(self) -> None:
        if not np.all(np.isin(self.direction, (-1, 1))):
            raise ConfigError(f"direction: expected +1 or -1 per servo, got {_shown(self.direction)!r}")
        zero = np.asarray(self.zero_ticks)
        if np.any(zero < 0) or np.any(zero >= TICKS_PER_REV):
            raise ConfigError(
                f"zero_ticks: expected ticks in 0..{TICKS_PER_REV - 1}, got {_shown(self.zero_ticks)!r}"
            )

    def calibration(self, servo_min: float, servo_max: float) -> ServoCalibration:
        """The calibration for the servo window [servo_min, servo_max] rad; errors name the key."""
        path = f"{SECTION}.servos"
        try:
            base = ServoCalibration.for_window(
                servo_min, servo_max, direction=self.direction, zero_ticks=self.zero_ticks
            )
        except KinematicsError as e:
            raise ConfigError(
                f"{path}.zero_ticks: the servo window does not fit in 0..{TICKS_PER_REV - 1} ticks: {e}"
            ) from e
        try:
            return ServoCalibration(
                base.direction,
                base.zero_ticks,
                base.tick_min if self.tick_min is None else self.tick_min,
                base.tick_max if self.tick_max is None else self.tick_max,
            )
        except KinematicsError as e:
            key = "tick_min" if self.tick_min is not None else "tick_max"
            raise ConfigError(f"{path}.{key}: {e}") from e


@dataclass(frozen=True, slots=True)
class StewartTable:
    """``[stewart]`` as written in a rig config (module docstring); None: the key was left out."""

    horn_length_m: float | None = None
    rod_length_m: float | None = None
    servo_min_deg: float | None = None
    servo_min_rad: float | None = None
    servo_max_deg: float | None = None
    servo_max_rad: float | None = None
    base_anchors_m: Rows6 | None = None
    platform_anchors_m: Rows6 | None = None
    beta_deg: Floats6 | None = None
    beta_rad: Floats6 | None = None
    neutral_height_m: float | None = None  # None: computed, every horn horizontal
    base_radius_m: float | None = None
    platform_radius_m: float | None = None
    theta_b_deg: float | None = None
    theta_b_rad: float | None = None
    theta_p_deg: float | None = None
    theta_p_rad: float | None = None
    base_anchor_z_m: float | None = None
    platform_anchor_z_m: float | None = None
    horn_joint_max_misalignment_deg: float | None = None  # rod vs the horn pin's normal plane
    horn_joint_max_misalignment_rad: float | None = None
    platform_joint_max_misalignment_deg: float | None = None  # rod vs the platform pin's normal plane
    platform_joint_max_misalignment_rad: float | None = None
    platform_joint_axes: Rows6 | None = None  # platform frame; None: parallel to the servo shafts
    rod_radius_m: float | None = None
    platform_plate_radius_m: float | None = None  # None: computed from the platform anchors
    servos: ServoTable | None = None

    def __post_init__(self) -> None:
        for name in _ANGLES:
            if getattr(self, f"{name}_deg") is not None and getattr(self, f"{name}_rad") is not None:
                raise ConfigError(f"{name}_rad: give {name}_deg or {name}_rad, not both")
        for name in _MISALIGNMENTS:
            deg, rad = getattr(self, f"{name}_deg"), getattr(self, f"{name}_rad")
            if deg is not None and not 0.0 < deg <= 90.0:
                raise ConfigError(f"{name}_deg: expected 0 < angle <= 90 (degrees), got {deg!r}")
            if rad is not None and not 0.0 < rad <= math.pi / 2.0:
                raise ConfigError(f"{name}_rad: expected 0 < angle <= π/2 (radians), got {rad!r}")
        for name in ("rod_radius_m", "platform_plate_radius_m"):
            value = getattr(self, name)
            if value is not None and value < 0.0:
                raise ConfigError(f"{name}: expected a radius >= 0 m, got {value!r}")
        for i, axis in enumerate(self.platform_joint_axes or ()):
            if not any(axis):
                raise ConfigError(f"platform_joint_axes[{i}]: expected a non-zero direction, got {list(axis)!r}")
        for name, bound in _BOUNDS.items():
            value = getattr(self, name)
            if value is not None:
                bound.check(name, value)
        for name, bound in _ELEMENT_BOUNDS.items():
            for index, value in _elements(getattr(self, name)):
                bound.check(f"{name}{index}", value)
        explicit = self._given(_EXPLICIT_KEYS)
        parametric = self._given(_PARAMETRIC_KEYS)
        z_keys = self._given(_ANCHOR_Z_KEYS)
        if explicit and (parametric or z_keys):
            raise ConfigError(
                f"{(parametric + z_keys)[0]}: give the anchors either as {', '.join(_EXPLICIT_KEYS)} or as "
                f"{', '.join(_PARAMETRIC_KEYS)}, not both (found {', '.join(explicit + parametric + z_keys)})"
            )
        for group, keys in ((explicit, _EXPLICIT_KEYS), (parametric, _PARAMETRIC_KEYS)):
            missing = [k for k in keys if not self._given((k,))]
            if group and missing:
                raise ConfigError(f"{missing[0]}: required together with {', '.join(group)}")
        if z_keys and not parametric:
            raise ConfigError(f"{z_keys[0]}: only used with {', '.join(_PARAMETRIC_KEYS)}")

    def _given(self, keys: tuple[str, ...]) -> list[str]:
        """The keys given, an angle key under whichever of its ``_deg``/``_rad`` names was used."""
        out = []
        for key in keys:
            names = (key, key.removesuffix("_deg") + "_rad") if key.endswith("_deg") else (key,)
            out.extend(name for name in names if getattr(self, name) is not None)
        return out

    def anchors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(base (6, 3) m, platform (6, 3) m, β (6,) rad) if the anchors are given explicitly, else None."""
        if self.base_anchors_m is None or self.platform_anchors_m is None:
            return None
        beta = self.beta_rad if self.beta_rad is not None else np.radians(np.asarray(self.beta_deg, dtype=float))
        return np.asarray(self.base_anchors_m), np.asarray(self.platform_anchors_m), np.asarray(beta)

    def anchor_parameters(self) -> tuple[float, float, float, float] | None:
        """(base radius m, platform radius m, θ_b rad, θ_p rad) if given as the paper's parameters, else None."""
        if self.base_radius_m is None:
            return None
        theta_b = _radians(self.theta_b_deg, self.theta_b_rad)
        theta_p = _radians(self.theta_p_deg, self.theta_p_rad)
        # __post_init__ checked that the four come together
        parameters = (self.base_radius_m, self.platform_radius_m, theta_b, theta_p)
        return typing.cast(tuple[float, float, float, float], parameters)

    @property
    def servo_min(self) -> float | None:
        """The servo window's lower end in rad, None if not given."""
        return _radians(self.servo_min_deg, self.servo_min_rad)

    @property
    def servo_max(self) -> float | None:
        """The servo window's upper end in rad, None if not given."""
        return _radians(self.servo_max_deg, self.servo_max_rad)

    @property
    def horn_joint_max_misalignment(self) -> float | None:
        """The horn rod ends' misalignment limit in rad, None if not given."""
        return _radians(self.horn_joint_max_misalignment_deg, self.horn_joint_max_misalignment_rad)

    @property
    def platform_joint_max_misalignment(self) -> float | None:
        """The platform rod ends' misalignment limit in rad, None if not given."""
        return _radians(self.platform_joint_max_misalignment_deg, self.platform_joint_max_misalignment_rad)

    def to_mapping(self) -> dict:
        """The table as plain TOML-ready values (keys left out where None)."""
        return config_to_mapping(self)


def _elements(values: tuple | None, index: str = "") -> typing.Iterator[tuple[str, float]]:
    """("[i][j]", value) for every number of a (nested) tuple of numbers; none for None."""
    for i, value in enumerate(values or ()):
        if isinstance(value, tuple):
            yield from _elements(value, f"{index}[{i}]")
        else:
            yield f"{index}[{i}]", value


def _radians(deg: float | None, rad: float | None) -> float | None:
    if rad is not None:
        return rad
    return None if deg is None else math.radians(deg)


def read_stewart_table(doc: Mapping[str, object]) -> StewartTable:
    """The checked ``[stewart]`` table of a parsed rig config; errors name the key path."""
    if not isinstance(doc, Mapping) or SECTION not in doc:
        raise ConfigError(f"{SECTION}: missing table [{SECTION}] in the rig config")
    return config_from_mapping(StewartTable, doc[SECTION], section=SECTION)  # type: ignore[arg-type]
