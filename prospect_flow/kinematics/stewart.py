"""Rotary-servo Stewart platform: geometry, IK (paper §IV-A), numerical FK, workspace, servo ticks.

Frames: the base frame has its origin at the servo-axis plane centre, z towards the platform; the
platform frame has its origin at the platform centre, z along the probe. A pose is the platform frame
in the base frame: translation T (absolute z, metres) and rotation R = Rz(ψ) Ry(θ) Rx(φ).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import ConfigError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.rotations import as_rotation_matrix, euler_zyx_to_matrix, rotvec_to_matrix

__all__ = [
    "N_LEGS",
    "TICKS_PER_REV",
    "LegFailure",
    "LegStatus",
    "PoseBox",
    "ServoCalibration",
    "StewartGeometry",
    "StewartIK",
    "StewartUnreachableError",
    "WorkspaceReport",
    "forward_kinematics",
    "goal_ticks",
    "inverse_kinematics",
    "neutral_pose",
    "raise_if_unreachable",
    "workspace",
]

N_LEGS = 6
TICKS_PER_REV = 4096  # XL330-M288-T, Protocol 2.0
TICKS_CENTRE = 2048  # XL330 position mode spans 0..4095; horns assumed horizontal at mid-range
_RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV

# Published PROSPECT geometry (mm): leg 1 anchors; legs 2-6 by mirroring x, then rotating 120°, 240°.
_PROSPECT_BASE_ANCHOR_MM = (-10.5, -63.96, 0.0)
_PROSPECT_PLATFORM_ANCHOR_MM = (-7.5, -62.96, 3.0)
_PROSPECT_BETA_DEG = (180.0, 0.0, 300.0, 120.0, 60.0, 240.0)
_PROSPECT_HORN_MM = 40.0
_PROSPECT_ROD_MM = 100.0
_PROSPECT_WINDOW_DEG = (-50.0, 90.0)  # servo window used on the hardware
# The hardware mirrors alternate servos, so every other one turns the other way.
_PROSPECT_DIRECTION = (1, -1, 1, -1, 1, -1)


class LegStatus(enum.IntEnum):
    """Why one leg of one pose is (un)reachable."""

    OK = 0
    NO_SOLUTION = 1  # |C| / sqrt(A² + B²) > 1: the rod cannot reach the horn circle
    BELOW_WINDOW = 2  # α below the servo window
    ABOVE_WINDOW = 3  # α above the servo window


@dataclass(frozen=True, slots=True)
class LegFailure:
    """One failing leg: pose index in the batch, leg number 1..6, reason and the offending value."""

    pose: tuple[int, ...]
    leg: int
    status: LegStatus
    value: float

    def describe(self) -> str:
        where = f"pose {self.pose} " if self.pose else ""
        if self.status is LegStatus.NO_SOLUTION:
            return f"{where}leg {self.leg}: no solution, |C|/sqrt(A²+B²) = {self.value:.4f} > 1"
        if not math.isfinite(self.value):
            return f"{where}leg {self.leg}: angle is {self.value}"
        side = "below" if self.status is LegStatus.BELOW_WINDOW else "above"
        return f"{where}leg {self.leg}: α = {math.degrees(self.value):.2f}° {side} the servo window"


class StewartUnreachableError(UnreachablePoseError):
    """An unreachable Stewart pose or servo goal; ``failures`` lists every failing leg."""

    def __init__(self, message: str, failures: tuple[LegFailure, ...]) -> None:
        super().__init__(message)
        self.failures = failures


def _raise_failures(headline: str, failures: list[LegFailure], *, limit: int = 24) -> None:
    lines = [f.describe() for f in failures[:limit]]
    if len(failures) > limit:
        lines.append(f"... and {len(failures) - limit} more")
    raise StewartUnreachableError(f"{headline}: " + "; ".join(lines), tuple(failures))


def _frozen(a: ArrayLike, dtype: type = float) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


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
class ServoCalibration:
    """Angle ⇄ Dynamixel tick mapping: ticks = zero_ticks + direction · α · 4096 / 2π, per servo.

    ``tick_min``/``tick_max`` bound every goal; goals outside are refused, never clamped or wrapped.
    """

    direction: np.ndarray
    zero_ticks: np.ndarray
    tick_min: np.ndarray
    tick_max: np.ndarray

    def __post_init__(self) -> None:
        fields = {}
        for name in ("direction", "zero_ticks", "tick_min", "tick_max"):
            raw = np.broadcast_to(np.asarray(getattr(self, name)), (N_LEGS,))
            if not np.all(np.isfinite(raw.astype(float))) or np.any(raw != np.round(raw)):
                raise KinematicsError(f"servo {name} must be 6 integers, got {raw.tolist()}")
            fields[name] = _frozen(raw, np.int64)
        if not np.all(np.isin(fields["direction"], (-1, 1))):
            raise KinematicsError(f"servo direction must be +1 or -1, got {fields['direction'].tolist()}")
        lo, hi = fields["tick_min"], fields["tick_max"]
        # Position control mode: one revolution, 0..4095; a window outside it would wrap.
        if np.any(lo < 0) or np.any(hi > TICKS_PER_REV - 1) or np.any(lo >= hi):
            raise KinematicsError(
                f"servo tick window must satisfy 0 <= tick_min < tick_max <= {TICKS_PER_REV - 1}, "
                f"got {lo.tolist()} .. {hi.tolist()}"
            )
        for name, value in fields.items():
            object.__setattr__(self, name, value)

    @classmethod
    def for_window(
        cls,
        angle_min: float,
        angle_max: float,
        *,
        direction: ArrayLike = _PROSPECT_DIRECTION,
        zero_ticks: ArrayLike = TICKS_CENTRE,
    ) -> ServoCalibration:
        """Calibration whose tick window is the angle window [angle_min, angle_max] rad, rounded to ticks."""
        d = np.broadcast_to(np.asarray(direction), (N_LEGS,))
        z = np.broadcast_to(np.asarray(zero_ticks), (N_LEGS,))
        a = z + d * angle_min / _RAD_PER_TICK
        b = z + d * angle_max / _RAD_PER_TICK
        return cls(d, z, np.rint(np.minimum(a, b)), np.rint(np.maximum(a, b)))

    def to_ticks(self, angles: ArrayLike) -> np.ndarray:
        """Goal ticks (..., 6) int64 for servo angles (..., 6) rad; raises if any goal leaves the window."""
        a = np.asarray(angles, dtype=float)
        if a.shape[-1:] != (N_LEGS,):
            raise KinematicsError(f"servo angles must have shape (..., 6), got {a.shape}")
        with np.errstate(invalid="ignore", over="ignore"):
            ticks = np.rint(self.zero_ticks + self.direction * a / _RAD_PER_TICK)
        # Checked in floating point, before any integer cast could overflow or wrap.
        low = ~(ticks >= self.tick_min)
        high = ticks > self.tick_max
        if np.any(low | high):
            failures = []
            for row in np.argwhere(low | high):
                idx = tuple(int(i) for i in row)
                status = LegStatus.BELOW_WINDOW if low[idx] else LegStatus.ABOVE_WINDOW
                failures.append(LegFailure(idx[:-1], idx[-1] + 1, status, float(a[idx])))
            _raise_failures(
                f"servo goal outside the tick window {self.tick_min.tolist()}..{self.tick_max.tolist()}",
                failures,
            )
        return ticks.astype(np.int64)

    def to_angles(self, ticks: ArrayLike) -> np.ndarray:
        """Servo angles (..., 6) rad from present-position ticks (..., 6)."""
        t = np.asarray(ticks, dtype=float)
        return (t - self.zero_ticks) * self.direction * _RAD_PER_TICK


@dataclass(frozen=True, slots=True, eq=False)
class StewartGeometry:
    """Anchors (m), horn directions β (rad), horn and rod lengths (m), servo window (rad).

    ``base_anchors`` (6, 3) are the servo-axis points B_i in the base frame; ``platform_anchors``
    (6, 3) the rod ball joints P_i in the platform frame; β_i the angle of servo i's plane of
    rotation with the x axis. ``neutral_height`` (m) is the platform z with every horn horizontal,
    computed when not given.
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

    def __post_init__(self) -> None:
        b = _frozen(self.base_anchors)
        p = _frozen(self.platform_anchors)
        beta = _frozen(self.beta)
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
        if self.servos is None:
            object.__setattr__(self, "servos", ServoCalibration.for_window(self.servo_min, self.servo_max))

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
    ) -> StewartGeometry:
        """Geometry as the paper parametrises it: radii (m), pair angles θ_b, θ_p (rad), l_h, l_a (m).

        Three anchor pairs centred at -90°, 30°, 150°; within a pair the two anchors are θ apart and
        the horns point away from each other (β = centre ∓ 90°), like the PROSPECT hardware.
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
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> StewartGeometry:
        """Geometry from the ``[stewart]`` table of a rig TOML file (lengths in m, angles in degrees)."""
        from prospect_flow.config import read_toml

        path = Path(path)
        doc = read_toml(path)
        try:
            return cls.from_mapping(doc)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from e

    @classmethod
    def from_mapping(cls, doc: Mapping[str, object]) -> StewartGeometry:
        """Geometry from a parsed rig config holding a ``stewart`` table; missing keys take published values.

        Anchors are given either explicitly (``base_anchors_m``, ``platform_anchors_m``, ``beta_deg``)
        or as the paper's parameters (``base_radius_m``, ``platform_radius_m``, ``theta_b_deg``,
        ``theta_p_deg``); the servo mapping lives in ``[stewart.servos]``.
        """
        return _geometry_from_table(doc)

    def horn_tips(self, angles: ArrayLike) -> np.ndarray:
        """Horn ends (..., 6, 3) m in the base frame for servo angles (..., 6) rad."""
        a = np.asarray(angles, dtype=float)
        ca = np.cos(a)
        return self.base_anchors + self.horn_length * np.stack(
            [ca * np.cos(self.beta), ca * np.sin(self.beta), np.sin(a)], axis=-1
        )


@functools.cache
def _prospect_geometry() -> StewartGeometry:
    return StewartGeometry(
        _mirror_and_rotate(np.array(_PROSPECT_BASE_ANCHOR_MM) * 1e-3),
        _mirror_and_rotate(np.array(_PROSPECT_PLATFORM_ANCHOR_MM) * 1e-3),
        np.radians(_PROSPECT_BETA_DEG),
        _PROSPECT_HORN_MM * 1e-3,
        _PROSPECT_ROD_MM * 1e-3,
    )


def neutral_pose(geometry: StewartGeometry | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Neutral platform pose (translation (3,) m, rotation (3, 3)): level, at the neutral height."""
    g = geometry or StewartGeometry.prospect()
    return np.array([0.0, 0.0, g.neutral_height]), np.eye(3)


@dataclass(frozen=True, slots=True, eq=False)
class StewartIK:
    """IK result: ``angles`` (..., 6) rad, ``reachable`` (...,), ``leg_status`` (..., 6) LegStatus codes.

    ``angles`` is always finite. A leg with no solution holds its closest approach (the arcsine
    argument clipped to ±1) and a leg outside the servo window its unclamped angle: neither may be
    sent; use :meth:`raise_if_unreachable` or :func:`goal_ticks`. ``ratio`` is C / sqrt(A² + B²).
    """

    angles: np.ndarray
    reachable: np.ndarray
    leg_status: np.ndarray
    ratio: np.ndarray

    def failures(self) -> list[LegFailure]:
        """Every failing leg of every pose, in batch order."""
        out = []
        for idx in np.argwhere(self.leg_status != LegStatus.OK):
            *pose, leg = (int(i) for i in idx)
            status = LegStatus(int(self.leg_status[tuple(idx)]))
            if status is LegStatus.NO_SOLUTION:
                value = float(abs(self.ratio[tuple(idx)]))
            else:
                value = float(self.angles[tuple(idx)])
            out.append(LegFailure(tuple(pose), leg + 1, status, value))
        return out

    def raise_if_unreachable(self) -> np.ndarray:
        """Angles (..., 6) rad if every pose is reachable, else StewartUnreachableError naming every leg."""
        if not np.all(self.reachable):
            _raise_failures("Stewart pose unreachable", self.failures())
        return self.angles


def raise_if_unreachable(result: StewartIK) -> np.ndarray:
    """Angles (..., 6) rad of an IK result, or StewartUnreachableError listing every failing leg."""
    return result.raise_if_unreachable()


def goal_ticks(result: StewartIK, geometry: StewartGeometry | None = None) -> np.ndarray:
    """Servo goal ticks (..., 6) for an IK result: refuses unreachable poses and out-of-window ticks."""
    g = geometry or StewartGeometry.prospect()
    return g.servos.to_ticks(result.raise_if_unreachable())


_IK_CHUNK = 1024  # poses per block: temporaries stay in L2, and OpenBLAS stays single-threaded


@functools.lru_cache(maxsize=16)  # geometries are immutable; hashed by identity
def _ik_linear_map(g: StewartGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Matrix K (12, 30) and offset k0 (30,) with [A | B | l_x | l_y | l_z] = [vec(R) | T] @ K + k0.

    l_i = T + R·p_i − b_i (eqs. 3-4), A_i = 2 l_h l_z and B_i = 2 l_h (cos β_i l_x + sin β_i l_y)
    (eqs. 6-7) are all linear in the pose entries, so one matrix product gives them for a block.
    """
    lin = np.zeros((12, 3, N_LEGS))
    for row in range(3):
        for col in range(3):
            lin[3 * row + col, row] = g.platform_anchors[:, col]
        lin[9 + row, row] = 1.0
    const = -g.base_anchors.T
    two_lh = 2.0 * g.horn_length
    cb, sb = np.cos(g.beta), np.sin(g.beta)
    k = np.concatenate(
        [two_lh * lin[:, 2], two_lh * (cb * lin[:, 0] + sb * lin[:, 1]), lin.reshape(12, -1)], 1
    )
    k0 = np.concatenate([two_lh * const[2], two_lh * (cb * const[0] + sb * const[1]), const.reshape(-1)])
    return k, k0


def _check_rotation_block(r: np.ndarray, offset: int) -> None:
    r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
    err = np.abs(np.einsum("ij,ij->i", r0, r0) - 1.0)
    err = np.maximum(err, np.abs(np.einsum("ij,ij->i", r1, r1) - 1.0))
    err = np.maximum(err, np.abs(np.einsum("ij,ij->i", r0, r1)))
    # r2 = r0 × r1 holds exactly for proper rotations (and fails for reflections).
    err = np.maximum(err, np.abs(r0[:, 1] * r1[:, 2] - r0[:, 2] * r1[:, 1] - r2[:, 0]))
    err = np.maximum(err, np.abs(r0[:, 2] * r1[:, 0] - r0[:, 0] * r1[:, 2] - r2[:, 1]))
    err = np.maximum(err, np.abs(r0[:, 0] * r1[:, 1] - r0[:, 1] * r1[:, 0] - r2[:, 2]))
    bad = ~(err <= 1e-6)
    if np.any(bad):
        index = offset + int(np.argmax(bad))
        raise KinematicsError(f"rotation is not a finite proper rotation matrix at flat pose index {index}")


def inverse_kinematics(
    translation: ArrayLike,
    rotation: ArrayLike | None = None,
    geometry: StewartGeometry | None = None,
    *,
    euler: ArrayLike | None = None,
) -> StewartIK:
    """Servo angles (..., 6) rad for platform poses, per the paper's eqs. 3-8; vectorised.

    translation (..., 3) m (absolute z); rotation (..., 3, 3), or ``euler`` (..., 3) = (ψ, θ, φ) rad
    intrinsic Z-Y-X. Leading dimensions broadcast. Non-finite or non-rotation input raises
    KinematicsError; unreachable poses are reported in the result, never as NaN.
    """
    g = geometry or StewartGeometry.prospect()
    t = np.asarray(translation, dtype=float)
    if t.shape[-1:] != (3,):
        raise KinematicsError(f"translation must have shape (..., 3), got {t.shape}")
    if (rotation is None) == (euler is None):
        raise KinematicsError("give exactly one of rotation (..., 3, 3) or euler (..., 3)")
    if euler is not None:
        rot_in = np.asarray(euler, dtype=float)
        if rot_in.shape[-1:] != (3,):
            raise KinematicsError(f"euler must have shape (..., 3), got {rot_in.shape}")
        lead = np.broadcast_shapes(t.shape[:-1], rot_in.shape[:-1])
        rot_flat = np.broadcast_to(rot_in, lead + (3,)).reshape(-1, 3)
    else:
        rot_in = np.asarray(rotation, dtype=float)
        if rot_in.shape[-2:] != (3, 3):
            raise KinematicsError(f"rotation must have shape (..., 3, 3), got {rot_in.shape}")
        lead = np.broadcast_shapes(t.shape[:-1], rot_in.shape[:-2])
        rot_flat = np.broadcast_to(rot_in, lead + (3, 3)).reshape(-1, 3, 3)
    t_flat = np.broadcast_to(t, lead + (3,)).reshape(-1, 3)
    n = t_flat.shape[0]

    k, k0 = _ik_linear_map(g)
    k_rot, k_t = k[:9], k[9:]
    c_const = g.rod_length**2 - g.horn_length**2
    lo, hi = g.servo_min, g.servo_max
    angles = np.empty((n, N_LEGS))
    status = np.empty((n, N_LEGS), dtype=np.uint8)
    ratio = np.empty((n, N_LEGS))
    for s in range(0, n, _IK_CHUNK):
        e = min(s + _IK_CHUNK, n)
        tb = t_flat[s:e]
        if not np.all(np.isfinite(tb)):
            raise KinematicsError(f"translation contains NaN or inf at flat pose index {s}..{e - 1}")
        if euler is not None:
            if not np.all(np.isfinite(rot_flat[s:e])):
                raise KinematicsError(f"euler angles contain NaN or inf at flat pose index {s}..{e - 1}")
            rb = euler_zyx_to_matrix(rot_flat[s:e])
        else:
            rb = rot_flat[s:e]
            _check_rotation_block(rb, s)
        lin = rb.reshape(-1, 9) @ k_rot
        lin += tb @ k_t
        lin += k0
        a, b, legs = lin[:, :6], lin[:, 6:12], lin[:, 12:]
        sq = legs * legs
        c = sq[:, :6] + sq[:, 6:12] + sq[:, 12:] - c_const  # eq. 8
        rho2 = a * a + b * b
        d2 = rho2 - c * c
        solvable = d2 >= 0.0  # |C| / sqrt(A² + B²) <= 1
        d = np.sqrt(np.maximum(d2, 0.0))
        # eq. 5 as one atan2: with sin u = C/ρ, cos u = D/ρ, α = u − atan2(B, A), already in (−π, π].
        # Unsolvable legs get D = 0, i.e. the arcsine argument clipped to ±1: their closest approach.
        alpha = np.arctan2(c * a - d * b, d * a + c * b)
        angles[s:e] = alpha
        code = np.where(alpha < lo, np.uint8(LegStatus.BELOW_WINDOW), np.uint8(LegStatus.OK))
        code[alpha > hi] = LegStatus.ABOVE_WINDOW
        code[~solvable] = LegStatus.NO_SOLUTION
        status[s:e] = code
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio[s:e] = np.where(rho2 > 0.0, c / np.sqrt(rho2), np.where(c == 0.0, 0.0, np.inf))
    shape = lead + (N_LEGS,)
    status = status.reshape(shape)
    return StewartIK(angles.reshape(shape), np.all(status == 0, axis=-1), status, ratio.reshape(shape))


def forward_kinematics(
    angles: ArrayLike,
    geometry: StewartGeometry | None = None,
    guess: tuple[ArrayLike, ArrayLike] | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 50,
) -> tuple[np.ndarray, np.ndarray]:
    """Platform pose (translation (..., 3) m, rotation (..., 3, 3)) for servo angles (..., 6) rad.

    Damped Newton on the six rod-length equations |T + R·p_i − h_i(α_i)| = l_a, from ``guess``
    (translation, rotation; default the neutral pose), vectorised over leading dimensions. Angles
    outside the servo window are accepted (backlash simulation). Raises KinematicsError if a pose
    does not converge to ``tol`` m.
    """
    g = geometry or StewartGeometry.prospect()
    a = np.asarray(angles, dtype=float)
    if a.shape[-1:] != (N_LEGS,) or not np.all(np.isfinite(a)):
        raise KinematicsError(f"servo angles must be finite with shape (..., 6), got shape {a.shape}")
    lead = a.shape[:-1]
    tips = g.horn_tips(a)
    t0, r0 = neutral_pose(g) if guess is None else guess
    t = np.array(np.broadcast_to(np.asarray(t0, dtype=float), lead + (3,)))
    r = np.array(np.broadcast_to(as_rotation_matrix(r0, name="guess rotation"), lead + (3, 3)))
    p = g.platform_anchors
    rod2 = g.rod_length**2
    err = np.full(lead, np.inf)
    for _ in range(max_iter):
        rp = np.swapaxes(r @ p.T, -1, -2)  # (..., 6, 3)
        d = t[..., None, :] + rp - tips
        dist2 = np.sum(d * d, axis=-1)
        err = np.max(np.abs(np.sqrt(dist2) - g.rod_length), axis=-1)
        if np.all(err < tol):
            break
        # d|d|²/dT = 2d; for R ← exp([ω]) R, d|d|²/dω = 2 (R·p) × d.
        jac = 2.0 * np.concatenate([d, np.cross(rp, d)], axis=-1)
        res = dist2 - rod2
        try:
            step = np.linalg.solve(jac, -res[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = (np.linalg.pinv(jac) @ -res[..., None])[..., 0]
        # Trust region: at most 10 mm and 0.2 rad per iteration keeps Newton on the guessed branch.
        scale = np.minimum(
            1.0,
            np.minimum(
                0.01 / np.maximum(np.linalg.norm(step[..., :3], axis=-1), 1e-300),
                0.2 / np.maximum(np.linalg.norm(step[..., 3:], axis=-1), 1e-300),
            ),
        )
        step = step * scale[..., None]
        t = t + step[..., :3]
        r = rotvec_to_matrix(step[..., 3:]) @ r
    bad = ~(err < tol)
    if np.any(bad):
        where = np.argwhere(np.atleast_1d(bad))[:5].tolist()
        raise KinematicsError(
            f"Stewart FK did not converge to {tol:g} m at poses {where} (worst rod error "
            f"{np.nanmax(np.atleast_1d(err)):.3g} m); try a guess closer to the expected pose"
        )
    # Re-orthonormalise the accumulated product of small rotations.
    u, _, vt = np.linalg.svd(r)
    return t, u @ vt


@dataclass(frozen=True, slots=True)
class PoseBox:
    """Box of poses around ``center`` = (x, y, z, ψ, θ, φ) (m, rad) with per-axis ``half_width``."""

    center: tuple[float, float, float, float, float, float]
    half_width: tuple[float, float, float, float, float, float]

    @classmethod
    def paper_validation(cls, geometry: StewartGeometry | None = None) -> PoseBox:
        """The paper's validation box: z ± 20 mm about neutral, θ and φ ± 0.4 rad."""
        g = geometry or StewartGeometry.prospect()
        return cls((0.0, 0.0, g.neutral_height, 0.0, 0.0, 0.0), (0.0, 0.0, 0.020, 0.0, 0.4, 0.4))

    def sample(self, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """n uniform poses: translations (n, 3) m and Euler angles (n, 3) rad."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-1.0, 1.0, size=(n, 6))
        x = np.asarray(self.center) + u * np.asarray(self.half_width)
        return x[:, :3], x[:, 3:]


@dataclass(frozen=True, slots=True)
class WorkspaceReport:
    """Reachable fraction over a pose box and why the rest fail (fractions of ``n``)."""

    n: int
    reachable_fraction: float
    no_solution_fraction: float
    window_fraction: float
    standard_error: float


def workspace(
    geometry: StewartGeometry | None = None,
    box: PoseBox | None = None,
    *,
    n: int = 200_000,
    seed: int = 0,
) -> WorkspaceReport:
    """Fraction of n uniform random poses in ``box`` (default the paper's validation box) that IK reaches."""
    g = geometry or StewartGeometry.prospect()
    box = box or PoseBox.paper_validation(g)
    t, e = box.sample(n, seed=seed)
    ik = inverse_kinematics(t, geometry=g, euler=e)
    frac = float(np.mean(ik.reachable))
    no_solution = np.any(ik.leg_status == LegStatus.NO_SOLUTION, axis=-1)
    return WorkspaceReport(
        n=n,
        reachable_fraction=frac,
        no_solution_fraction=float(np.mean(no_solution)),
        window_fraction=float(np.mean(~ik.reachable & ~no_solution)),
        standard_error=math.sqrt(frac * (1.0 - frac) / n),
    )


# --- rig config -------------------------------------------------------------------------------

_EXPLICIT_KEYS = ("base_anchors_m", "platform_anchors_m", "beta_deg")
_PARAMETRIC_KEYS = ("base_radius_m", "platform_radius_m", "theta_b_deg", "theta_p_deg")
_STEWART_KEYS = frozenset(
    {
        "horn_length_m",
        "rod_length_m",
        "servo_min_deg",
        "servo_max_deg",
        "neutral_height_m",
        "servos",
        "base_anchor_z_m",
        "platform_anchor_z_m",
        *_EXPLICIT_KEYS,
        *_PARAMETRIC_KEYS,
    }
)
_SERVO_KEYS = frozenset({"direction", "zero_ticks", "tick_min", "tick_max"})


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _number(table: Mapping[str, object], key: str, path: str) -> float | None:
    if key not in table:
        return None
    x = table[key]
    if not _is_number(x):
        raise ConfigError(f"{path}.{key}: expected a number, got {x!r}")
    return float(x)


def _array(table: Mapping[str, object], key: str, path: str, shape: tuple[int, ...]) -> np.ndarray | None:
    if key not in table:
        return None
    x = table[key]
    what = "6 numbers" if len(shape) == 1 else "6 rows of 3 numbers"
    rows = x if len(shape) == 2 else [x]
    ok = isinstance(x, list) and all(isinstance(row, list) for row in rows)
    ok = ok and all(_is_number(v) for row in rows for v in row)
    if not ok or np.shape(x) != shape:
        raise ConfigError(f"{path}.{key}: expected {what}, got {x!r}")
    return np.asarray(x, dtype=float)


def _integers(table: Mapping[str, object], key: str, path: str) -> np.ndarray | None:
    if key not in table:
        return None
    x = table[key]
    values = x if isinstance(x, list) else [x]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in values) or len(values) not in (1, 6):
        raise ConfigError(f"{path}.{key}: expected an integer or 6 integers, got {x!r}")
    return np.broadcast_to(np.asarray(values, dtype=np.int64), (N_LEGS,))


def _check_keys(table: object, allowed: frozenset[str], path: str) -> Mapping[str, object]:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path}: expected a table, got {table!r}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"{path}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return table


def _servos_from_table(table: object, servo_min: float, servo_max: float) -> ServoCalibration:
    path = "stewart.servos"
    table = _check_keys(table, _SERVO_KEYS, path)
    direction = _integers(table, "direction", path)
    if direction is not None and not np.all(np.isin(direction, (-1, 1))):
        raise ConfigError(f"{path}.direction: expected +1 or -1 per servo, got {table['direction']!r}")
    zero = _integers(table, "zero_ticks", path)
    if zero is not None and (np.any(zero < 0) or np.any(zero >= TICKS_PER_REV)):
        raise ConfigError(
            f"{path}.zero_ticks: expected ticks in 0..{TICKS_PER_REV - 1}, got {table['zero_ticks']!r}"
        )
    lo = _integers(table, "tick_min", path)
    hi = _integers(table, "tick_max", path)
    try:
        base = ServoCalibration.for_window(
            servo_min,
            servo_max,
            direction=_PROSPECT_DIRECTION if direction is None else direction,
            zero_ticks=TICKS_CENTRE if zero is None else zero,
        )
    except KinematicsError as e:
        raise ConfigError(f"{path}.zero_ticks: the servo window does not fit in 0..4095 ticks: {e}") from e
    try:
        return ServoCalibration(
            base.direction,
            base.zero_ticks,
            base.tick_min if lo is None else lo,
            base.tick_max if hi is None else hi,
        )
    except KinematicsError as e:
        key = "tick_min" if lo is not None else "tick_max"
        raise ConfigError(f"{path}.{key}: {e}") from e


def _geometry_from_table(doc: Mapping[str, object]) -> StewartGeometry:
    if not isinstance(doc, Mapping) or "stewart" not in doc:
        raise ConfigError("stewart: missing table [stewart] in the rig config")
    path = "stewart"
    table = _check_keys(doc["stewart"], _STEWART_KEYS, path)
    published = StewartGeometry.prospect()
    horn = _number(table, "horn_length_m", path)
    rod = _number(table, "rod_length_m", path)
    lo_deg = _number(table, "servo_min_deg", path)
    hi_deg = _number(table, "servo_max_deg", path)
    neutral = _number(table, "neutral_height_m", path)
    horn = published.horn_length if horn is None else horn
    rod = published.rod_length if rod is None else rod
    servo_min = published.servo_min if lo_deg is None else math.radians(lo_deg)
    servo_max = published.servo_max if hi_deg is None else math.radians(hi_deg)

    explicit = [k for k in _EXPLICIT_KEYS if k in table]
    parametric = [k for k in _PARAMETRIC_KEYS if k in table]
    z_keys = [k for k in ("base_anchor_z_m", "platform_anchor_z_m") if k in table]
    if explicit and (parametric or z_keys):
        raise ConfigError(
            f"{path}: give the anchors either as {', '.join(_EXPLICIT_KEYS)} or as "
            f"{', '.join(_PARAMETRIC_KEYS)}, not both (found {', '.join(explicit + parametric + z_keys)})"
        )
    for group, keys in ((explicit, _EXPLICIT_KEYS), (parametric, _PARAMETRIC_KEYS)):
        missing = [k for k in keys if k not in table]
        if group and missing:
            raise ConfigError(f"{path}.{missing[0]}: required together with {', '.join(group)}")
    if z_keys and not parametric:
        raise ConfigError(f"{path}.{z_keys[0]}: only used with {', '.join(_PARAMETRIC_KEYS)}")

    servos = None
    try:
        if "servos" in table:
            servos = _servos_from_table(table["servos"], servo_min, servo_max)
        if parametric:
            geometry = StewartGeometry.from_parameters(
                _number(table, "base_radius_m", path),
                _number(table, "platform_radius_m", path),
                math.radians(_number(table, "theta_b_deg", path)),
                math.radians(_number(table, "theta_p_deg", path)),
                horn,
                rod,
                base_anchor_z=_number(table, "base_anchor_z_m", path) or 0.0,
                platform_anchor_z=_number(table, "platform_anchor_z_m", path) or 0.0,
                servo_min=servo_min,
                servo_max=servo_max,
                neutral_height=neutral,
                servos=servos,
            )
            return geometry
        if explicit:
            base = _array(table, "base_anchors_m", path, (N_LEGS, 3))
            plat = _array(table, "platform_anchors_m", path, (N_LEGS, 3))
            beta = np.radians(_array(table, "beta_deg", path, (N_LEGS,)))
        else:
            base, plat, beta = published.base_anchors, published.platform_anchors, published.beta
        return StewartGeometry(
            base,
            plat,
            beta,
            horn,
            rod,
            servo_min=servo_min,
            servo_max=servo_max,
            neutral_height=neutral,
            servos=servos,
        )
    except KinematicsError as e:
        raise ConfigError(f"{path}: {e}") from e
