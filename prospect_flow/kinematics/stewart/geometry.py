"""Stewart platform geometry (anchors, horn directions, lengths, servo window, joint and interference
limits), the published one, its config.

Frames: the base frame has its origin at the servo-axis plane centre, z towards the platform; the
platform frame has its origin at the platform centre, z along the probe. A pose is the platform frame
in the base frame: translation T (absolute z, metres) and rotation R = Rz(ψ) Ry(θ) Rx(φ).

Each rod ends in a rod-end ball joint on a pin at both ends: at the horn the pin is parallel to the
servo shaft (the axis the horn turns about, (−sin β, cos β, 0) in the base frame), at the platform it
is ``platform_joint_axes`` (platform frame). Turning about its pin is free; the misalignment — the
angle between the rod and the pin's normal plane — is bounded by the rod end.
"""

from __future__ import annotations

import functools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import ConfigError, KinematicsError
from prospect_flow.kinematics.stewart.config import (
    SECTION,
    Floats6,
    Ints,
    Rows6,
    ServoTable,
    StewartTable,
    read_stewart_table,
)
from prospect_flow.kinematics.stewart.servos import N_LEGS, ServoCalibration, frozen_array
from prospect_flow.runtime.config import read_toml

__all__ = ["StewartGeometry", "neutral_pose"]

# Published PROSPECT geometry (mm): leg 1 anchors; legs 2-6 by mirroring x, then rotating 120°, 240°.
_PROSPECT_BASE_ANCHOR_MM = (-10.5, -63.96, 0.0)
_PROSPECT_PLATFORM_ANCHOR_MM = (-7.5, -62.96, 3.0)
_PROSPECT_BETA_DEG = (180.0, 0.0, 300.0, 120.0, 60.0, 240.0)
_PROSPECT_HORN_MM = 40.0
_PROSPECT_ROD_MM = 100.0
_PROSPECT_WINDOW_DEG = (-50.0, 90.0)  # servo window used on the hardware
# M3 rod ends, igus igubal KBRM-03: pivot angle α = 30° either way, ball eye ⌀13 mm
# (igus catalogue, igus.eu/product/160); the same part at both ends of every rod.
_PROSPECT_MISALIGNMENT_DEG = 30.0
_ROD_END_EYE_RADIUS_MM = 6.5  # the default plate stops short of the anchors' eyes by this
_PROSPECT_ROD_RADIUS_MM = 2.5  # M3 turnbuckle rod, 4 mm across, + 0.5 mm clearance


def _mirror_and_rotate(first: ArrayLike) -> np.ndarray:
    p = np.asarray(first, dtype=float)
    pair = np.stack([p, p * (-1.0, 1.0, 1.0)])
    legs = []
    for turn_deg in (0.0, 120.0, 240.0):
        c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        legs.extend(pair @ rz.T)
    return np.stack(legs)


@dataclass(frozen=True, slots=True, eq=False)
class StewartGeometry:
    """Anchors (m), horn directions β (rad), horn and rod lengths (m), servo window (rad), physical limits.

    ``base_anchors`` (6, 3) are the servo-axis points B_i in the base frame; ``platform_anchors``
    (6, 3) the rod ball joints P_i in the platform frame; β_i the angle of servo i's plane of
    rotation with the x axis. ``neutral_height`` (m) is the platform z with every horn horizontal,
    computed when not given.

    Limits (module docstring): ``horn_joint_max_misalignment`` and ``platform_joint_max_misalignment``
    (rad) bound the rod ends' misalignment; ``platform_joint_axes`` (6, 3) are the platform pins'
    directions in the platform frame (any length; default parallel to the servo shafts, so every
    rod end sits centred in the neutral pose). Each rod is a cylinder of ``rod_radius`` (m) from horn
    tip to P_i; the platform plate a disk of ``plate_radius`` (m) in the platform frame's z = 0 plane,
    by default reaching to the KBRM-03 eyes at the anchors (their smallest radius less 6.5 mm).
    """

    base_anchors: np.ndarray
    platform_anchors: np.ndarray
    beta: np.ndarray
    horn_length: float
    rod_length: float
    servo_min: float = math.radians(_PROSPECT_WINDOW_DEG[0])
    servo_max: float = math.radians(_PROSPECT_WINDOW_DEG[1])
    neutral_height: float | None = None
    servos: ServoCalibration | None = None
    horn_joint_max_misalignment: float = math.radians(_PROSPECT_MISALIGNMENT_DEG)
    platform_joint_max_misalignment: float = math.radians(_PROSPECT_MISALIGNMENT_DEG)
    platform_joint_axes: np.ndarray | None = None
    rod_radius: float = _PROSPECT_ROD_RADIUS_MM * 1e-3
    plate_radius: float | None = None

    def __post_init__(self) -> None:
        b = frozen_array(self.base_anchors)
        p = frozen_array(self.platform_anchors)
        beta = frozen_array(self.beta)
        if b.shape != (N_LEGS, 3) or p.shape != (N_LEGS, 3) or beta.shape != (N_LEGS,):
            raise KinematicsError(
                f"anchors must be (6, 3) and beta (6,), got {b.shape}, {p.shape}, {beta.shape}"
            )
        scalars = (self.horn_length, self.rod_length, self.servo_min, self.servo_max)
        if not (
            np.all(np.isfinite(b))
            and np.all(np.isfinite(p))
            and np.all(np.isfinite(beta))
            and all(math.isfinite(x) for x in scalars)
        ):
            raise KinematicsError("Stewart geometry contains NaN or inf")
        if self.horn_length <= 0 or self.rod_length <= 0:
            raise KinematicsError(
                f"horn and rod lengths must be positive, got {self.horn_length} m, {self.rod_length} m"
            )
        if not -math.pi < self.servo_min < self.servo_max <= math.pi:
            raise KinematicsError(
                f"servo window must satisfy -π < min < max <= π, got {self.servo_min}..{self.servo_max} rad"
            )
        object.__setattr__(self, "base_anchors", b)
        object.__setattr__(self, "platform_anchors", p)
        object.__setattr__(self, "beta", beta)
        object.__setattr__(self, "horn_length", float(self.horn_length))
        object.__setattr__(self, "rod_length", float(self.rod_length))
        object.__setattr__(self, "servo_min", float(self.servo_min))
        object.__setattr__(self, "servo_max", float(self.servo_max))
        if self.neutral_height is None:
            object.__setattr__(self, "neutral_height", self._horns_horizontal_height())
        elif not math.isfinite(self.neutral_height):
            raise KinematicsError(f"neutral height must be finite, got {self.neutral_height}")
        else:
            object.__setattr__(self, "neutral_height", float(self.neutral_height))
            self._check_neutral_reach()
        if self.servos is None:
            object.__setattr__(self, "servos", ServoCalibration.for_window(self.servo_min, self.servo_max))
        self._check_limits()

    def _check_limits(self) -> None:
        for name in ("horn_joint_max_misalignment", "platform_joint_max_misalignment"):
            limit = float(getattr(self, name))
            if not 0.0 < limit <= math.pi / 2.0:
                raise KinematicsError(f"{name} must satisfy 0 < limit <= π/2 rad, got {limit}")
            object.__setattr__(self, name, limit)
        if self.platform_joint_axes is None:
            axes = np.stack([-np.sin(self.beta), np.cos(self.beta), np.zeros(N_LEGS)], axis=-1)
        else:
            axes = np.asarray(self.platform_joint_axes, dtype=float)
        if axes.shape != (N_LEGS, 3) or not np.all(np.isfinite(axes)) or np.any(~np.any(axes, axis=-1)):
            raise KinematicsError(f"platform joint axes must be 6 finite non-zero 3-vectors, got {axes.tolist()}")
        object.__setattr__(self, "platform_joint_axes", frozen_array(axes))
        if self.plate_radius is None:
            anchor_radius = float(np.min(np.hypot(self.platform_anchors[:, 0], self.platform_anchors[:, 1])))
            object.__setattr__(self, "plate_radius", max(0.0, anchor_radius - _ROD_END_EYE_RADIUS_MM * 1e-3))
        for name in ("rod_radius", "plate_radius"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise KinematicsError(f"{name} must be a finite radius >= 0 m, got {value}")
            object.__setattr__(self, name, value)

    def _check_neutral_reach(self) -> None:
        """A given neutral height: above the servo axes, and within reach of every leg (a leg's anchors
        can be no farther apart than horn + rod, no nearer than |rod - horn|); all failing legs named."""
        h = self.neutral_height
        if not h > 0:
            raise KinematicsError(f"neutral height must be above the servo axes (> 0 m), got {h}")
        spans = np.linalg.norm(self.platform_anchors + (0.0, 0.0, h) - self.base_anchors, axis=-1)
        lo, hi = abs(self.rod_length - self.horn_length), self.rod_length + self.horn_length
        out = np.flatnonzero((spans < lo) | (spans > hi))
        if out.size:
            raise KinematicsError(
                f"neutral height {h:g} m is out of reach of legs {(out + 1).tolist()}: their anchors would be "
                f"{', '.join(f'{d * 1e3:.1f}' for d in spans[out])} mm apart, a horn and rod span "
                f"{lo * 1e3:.1f}..{hi * 1e3:.1f} mm"
            )

    def _horns_horizontal_height(self) -> float:
        tips = self.base_anchors + self.horn_length * np.stack(
            [np.cos(self.beta), np.sin(self.beta), np.zeros(N_LEGS)], axis=-1
        )
        horizontal = self.platform_anchors[:, :2] - tips[:, :2]
        radicand = self.rod_length**2 - np.sum(horizontal**2, axis=-1)
        if np.any(radicand <= 0):
            raise KinematicsError(
                "impossible geometry: rods shorter than the horizontal anchor offset at legs "
                f"{(np.flatnonzero(radicand <= 0) + 1).tolist()}"
            )
        heights = np.sqrt(radicand) + self.base_anchors[:, 2] - self.platform_anchors[:, 2]
        return float(np.mean(heights))

    @classmethod
    def prospect(cls) -> StewartGeometry:
        """The published PROSPECT geometry (l_a = 100 mm, l_h = 40 mm, window -50°..90°)."""
        return _prospect_geometry()

    @classmethod
    def from_parameters(
        cls,
        base_radius: float,
        platform_radius: float,
        theta_b: float,
        theta_p: float,
        horn_length: float,
        rod_length: float,
        *,
        base_anchor_z: float = 0.0,
        platform_anchor_z: float = 0.0,
        servo_min: float = math.radians(_PROSPECT_WINDOW_DEG[0]),
        servo_max: float = math.radians(_PROSPECT_WINDOW_DEG[1]),
        neutral_height: float | None = None,
        servos: ServoCalibration | None = None,
        horn_joint_max_misalignment: float = math.radians(_PROSPECT_MISALIGNMENT_DEG),
        platform_joint_max_misalignment: float = math.radians(_PROSPECT_MISALIGNMENT_DEG),
        platform_joint_axes: ArrayLike | None = None,
        rod_radius: float = _PROSPECT_ROD_RADIUS_MM * 1e-3,
        plate_radius: float | None = None,
    ) -> StewartGeometry:
        """Geometry as the paper parametrises it: radii (m), pair angles θ_b, θ_p (rad), l_h, l_a (m).

        Three anchor pairs centred at -90°, 30°, 150°; within a pair the two anchors are θ apart and
        the horns point away from each other (β = centre ∓ 90°), like the PROSPECT hardware. The
        limits are those of the class.
        """
        centres = np.radians([-90.0, -90.0, 30.0, 30.0, 150.0, 150.0])
        side = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
        base_angle = centres + side * theta_b / 2.0
        plat_angle = centres + side * theta_p / 2.0
        ones = np.ones(N_LEGS)
        base = np.stack(
            [base_radius * np.cos(base_angle), base_radius * np.sin(base_angle), base_anchor_z * ones],
            axis=-1,
        )
        plat = np.stack(
            [
                platform_radius * np.cos(plat_angle),
                platform_radius * np.sin(plat_angle),
                platform_anchor_z * ones,
            ],
            axis=-1,
        )
        beta = np.mod(centres + side * math.pi / 2.0, 2.0 * math.pi)
        return cls(
            base,
            plat,
            beta,
            horn_length,
            rod_length,
            servo_min=servo_min,
            servo_max=servo_max,
            neutral_height=neutral_height,
            servos=servos,
            horn_joint_max_misalignment=horn_joint_max_misalignment,
            platform_joint_max_misalignment=platform_joint_max_misalignment,
            platform_joint_axes=None if platform_joint_axes is None else np.asarray(platform_joint_axes),
            rod_radius=rod_radius,
            plate_radius=plate_radius,
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> StewartGeometry:
        """Geometry from the ``[stewart]`` table of a rig TOML file (lengths in m, angles in degrees or radians)."""
        path = Path(path)
        doc = read_toml(path)
        try:
            return cls.from_mapping(doc)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from e

    @classmethod
    def from_mapping(cls, doc: Mapping[str, object]) -> StewartGeometry:
        """Geometry from a parsed rig config holding a ``stewart`` table; missing keys take published values.

        The keys are those of :class:`~prospect_flow.kinematics.stewart.config.StewartTable`; the
        servo mapping lives in ``[stewart.servos]``. Errors are ConfigErrors naming the key path.
        """
        table = read_stewart_table(doc)
        published = cls.prospect()
        horn = published.horn_length if table.horn_length_m is None else table.horn_length_m
        rod = published.rod_length if table.rod_length_m is None else table.rod_length_m
        servo_min = published.servo_min if table.servo_min is None else table.servo_min
        servo_max = published.servo_max if table.servo_max is None else table.servo_max
        servos = None if table.servos is None else table.servos.calibration(servo_min, servo_max)
        horn_joint, platform_joint = table.horn_joint_max_misalignment, table.platform_joint_max_misalignment
        limits = {
            "horn_joint_max_misalignment": published.horn_joint_max_misalignment if horn_joint is None else horn_joint,
            "platform_joint_max_misalignment": (
                published.platform_joint_max_misalignment if platform_joint is None else platform_joint
            ),
            "platform_joint_axes": None if table.platform_joint_axes is None else np.asarray(table.platform_joint_axes),
            "rod_radius": published.rod_radius if table.rod_radius_m is None else table.rod_radius_m,
            "plate_radius": table.platform_plate_radius_m,  # None: computed from the anchors
        }
        try:
            parameters = table.anchor_parameters()
            if parameters is not None:
                return cls.from_parameters(
                    *parameters,
                    horn,
                    rod,
                    base_anchor_z=table.base_anchor_z_m or 0.0,
                    platform_anchor_z=table.platform_anchor_z_m or 0.0,
                    servo_min=servo_min,
                    servo_max=servo_max,
                    neutral_height=table.neutral_height_m,
                    servos=servos,
                    **limits,
                )
            base, plat, beta = table.anchors() or (published.base_anchors, published.platform_anchors, published.beta)
            return cls(
                base,
                plat,
                beta,
                horn,
                rod,
                servo_min=servo_min,
                servo_max=servo_max,
                neutral_height=table.neutral_height_m,
                servos=servos,
                **limits,
            )
        except KinematicsError as e:
            raise ConfigError(f"{SECTION}: {e}") from e

    def to_mapping(self) -> dict:
        """The ``[stewart]`` table in explicit form, plain Python values, ready for tomli-w.

        :meth:`from_mapping` reads it back bit-identical: lengths are written as they are, angles in
        degrees (``*_deg``) where those convert back to the very same radians, else in radians (``*_rad``).
        """
        servos = self.servos
        servo_min_deg, servo_min_rad = _angle(self.servo_min)
        servo_max_deg, servo_max_rad = _angle(self.servo_max)
        beta_deg, beta_rad = _angles(self.beta)
        horn_deg, horn_rad = _angle(self.horn_joint_max_misalignment)
        platform_deg, platform_rad = _angle(self.platform_joint_max_misalignment)
        table = StewartTable(
            horn_length_m=self.horn_length,
            rod_length_m=self.rod_length,
            servo_min_deg=servo_min_deg,
            servo_min_rad=servo_min_rad,
            servo_max_deg=servo_max_deg,
            servo_max_rad=servo_max_rad,
            base_anchors_m=_rows(self.base_anchors),
            platform_anchors_m=_rows(self.platform_anchors),
            beta_deg=beta_deg,
            beta_rad=beta_rad,
            neutral_height_m=self.neutral_height,
            horn_joint_max_misalignment_deg=horn_deg,
            horn_joint_max_misalignment_rad=horn_rad,
            platform_joint_max_misalignment_deg=platform_deg,
            platform_joint_max_misalignment_rad=platform_rad,
            platform_joint_axes=_rows(self.platform_joint_axes),
            rod_radius_m=self.rod_radius,
            platform_plate_radius_m=self.plate_radius,
            servos=ServoTable(
                direction=_six(servos.direction),
                zero_ticks=_six(servos.zero_ticks),
                tick_min=_six(servos.tick_min),
                tick_max=_six(servos.tick_max),
            ),
        )
        return table.to_mapping()

    def horn_tips(self, angles: ArrayLike) -> np.ndarray:
        """Horn ends (..., 6, 3) m in the base frame for servo angles (..., 6) rad."""
        a = np.asarray(angles, dtype=float)
        ca = np.cos(a)
        return self.base_anchors + self.horn_length * np.stack(
            [ca * np.cos(self.beta), ca * np.sin(self.beta), np.sin(a)], axis=-1
        )


def _rows(a: np.ndarray) -> Rows6:
    return typing.cast(Rows6, tuple(tuple(row) for row in a.tolist()))


def _six(a: np.ndarray) -> Ints:
    return typing.cast(Ints, tuple(a.tolist()))


def _angle(rad: float) -> tuple[float | None, float | None]:
    """(degrees, None) if the degrees read back (math.radians, as the table does) bit-identical, else (None, rad)."""
    deg = round(math.degrees(rad), 9)
    same = np.float64(math.radians(deg)).tobytes() == np.float64(rad).tobytes()
    return (deg, None) if same else (None, rad)


def _angles(rad: np.ndarray) -> tuple[Floats6 | None, Floats6 | None]:
    """:func:`_angle` for an array, all in degrees or all in radians (the table uses np.radians)."""
    deg = np.round(np.degrees(rad), 9)
    same = np.radians(deg).tobytes() == np.asarray(rad, dtype=float).tobytes()
    six = typing.cast(Floats6, tuple((deg if same else rad).tolist()))
    return (six, None) if same else (None, six)


@functools.cache
def _prospect_geometry() -> StewartGeometry:
    return StewartGeometry(
        _mirror_and_rotate(np.array(_PROSPECT_BASE_ANCHOR_MM) * 1e-3),
        _mirror_and_rotate(np.array(_PROSPECT_PLATFORM_ANCHOR_MM) * 1e-3),
        np.radians(_PROSPECT_BETA_DEG),
        _PROSPECT_HORN_MM * 1e-3,
        _PROSPECT_ROD_MM * 1e-3,
    )


def neutral_pose(geometry: StewartGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Neutral platform pose (translation (3,) m, rotation (3, 3)): level, at the neutral height."""
    return np.array([0.0, 0.0, geometry.neutral_height]), np.eye(3)
