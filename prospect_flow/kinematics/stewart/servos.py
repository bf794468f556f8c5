"""Servo angle ⇄ Dynamixel tick mapping of the six XL330 servos, with the goal window every tick obeys."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.stewart.failures import LegFailure, LegStatus, StewartUnreachableError

__all__ = [
    "N_LEGS",
    "PROSPECT_DIRECTION",
    "RAD_PER_TICK",
    "TICKS_CENTRE",
    "TICKS_PER_REV",
    "ServoCalibration",
    "frozen_array",
]

N_LEGS = 6
TICKS_PER_REV = 4096  # XL330-M288-T, Protocol 2.0
TICKS_CENTRE = 2048  # XL330 position mode spans 0..4095; horns assumed horizontal at mid-range
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
# The hardware mirrors alternate servos, so every other one turns the other way.
PROSPECT_DIRECTION = (1, -1, 1, -1, 1, -1)


def frozen_array(a: ArrayLike, dtype: type = float) -> np.ndarray:
    """A read-only copy of ``a``."""
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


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
            fields[name] = frozen_array(raw, np.int64)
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
        direction: ArrayLike = PROSPECT_DIRECTION,
        zero_ticks: ArrayLike = TICKS_CENTRE,
    ) -> ServoCalibration:
        """Calibration whose tick window is the angle window [angle_min, angle_max] rad, rounded to ticks."""
        d = np.broadcast_to(np.asarray(direction), (N_LEGS,))
        z = np.broadcast_to(np.asarray(zero_ticks), (N_LEGS,))
        a = z + d * angle_min / RAD_PER_TICK
        b = z + d * angle_max / RAD_PER_TICK
        return cls(d, z, np.rint(np.minimum(a, b)), np.rint(np.maximum(a, b)))

    def to_ticks(self, angles: ArrayLike) -> np.ndarray:
        """Goal ticks (..., 6) int64 for servo angles (..., 6) rad; raises if any goal leaves the window."""
        a = np.asarray(angles, dtype=float)
        if a.shape[-1:] != (N_LEGS,):
            raise KinematicsError(f"servo angles must have shape (..., 6), got {a.shape}")
        with np.errstate(invalid="ignore", over="ignore"):
            ticks = np.rint(self.zero_ticks + self.direction * a / RAD_PER_TICK)
        # Checked in floating point, before any integer cast could overflow or wrap.
        low = ~(ticks >= self.tick_min)
        high = ticks > self.tick_max
        if np.any(low | high):
            failures = []
            for row in np.argwhere(low | high):
                idx = tuple(int(i) for i in row)
                status = LegStatus.BELOW_WINDOW if low[idx] else LegStatus.ABOVE_WINDOW
                failures.append(LegFailure(idx[:-1], idx[-1] + 1, status, float(a[idx])))
            raise StewartUnreachableError.listing(
                f"servo goal outside the tick window {self.tick_min.tolist()}..{self.tick_max.tolist()}",
                failures,
            )
        return ticks.astype(np.int64)

    def to_angles(self, ticks: ArrayLike) -> np.ndarray:
        """Servo angles (..., 6) rad from present-position ticks (..., 6)."""
        t = np.asarray(ticks, dtype=float)
        return (t - self.zero_ticks) * self.direction * RAD_PER_TICK
