"""Surface plane and normal from the platform's three VL53L4CD ranges, and normal matching (paper §V-C).

"No estimate" convention: :func:`estimate_surface` is batched and never raises on bad readings; it
returns ``ok`` False with a :class:`EstimateReason` per reading set, and NaN (not a plausible unit
vector) in ``normal``/``distance`` there. :func:`match_surface` acts on one reading set and raises
:class:`SurfaceEstimateError` instead of returning a pose built from a wrong normal.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.rotations import Pose, matrix_to_rotvec, rotation_between, rotvec_to_matrix

__all__ = [
    "EstimateReason",
    "SurfaceEstimate",
    "SurfaceEstimateError",
    "ToFLayout",
    "VL53L4CDStatus",
    "estimate_surface",
    "match_surface",
]


class VL53L4CDStatus(enum.IntEnum):
    """Range status of the VL53L4CD ULD driver (UM2931); only VALID gives a usable range."""

    VALID = 0
    SIGMA_ABOVE_THRESHOLD = 1
    SIGNAL_BELOW_THRESHOLD = 2
    BELOW_MIN_DISTANCE = 3
    PHASE_OUT_OF_LIMIT = 4
    HARDWARE_FAIL = 5
    NO_WRAP_AROUND_CHECK = 6
    WRAPPED_TARGET = 7
    PROCESSING_FAIL = 8
    CROSSTALK_FAIL = 9
    INTERRUPT_ERROR = 10
    MERGED_TARGET = 11
    SIGNAL_TOO_LOW = 12
    OTHER_ERROR = 255


class EstimateReason(enum.IntEnum):
    """Why a reading set gave (no) surface estimate; the first failing check wins."""

    OK = 0
    SENSOR_STATUS = 1  # a sensor's range status is not VALID
    NOT_FINITE = 2  # NaN or inf range
    OUT_OF_RANGE = 3  # outside the sensor's 1-1300 mm
    TOO_FAR_FOR_NORMAL = 4  # beyond the distance where the three cones resolve a normal
    TOO_STEEP = 5  # plane tilted more than max_tilt from the probe axis


class SurfaceEstimateError(KinematicsError):
    """The ToF readings give no trustworthy plane; nothing may be commanded from them."""


@dataclass(frozen=True, slots=True, eq=False)
class ToFLayout:
    """Sensor origins (3, 3) m and their common unit axis (3,) in the platform frame, fiber tip (3,) m.

    ``normal_max_range`` (m): above it the three 18° cones are too wide for a normal (paper §III-B).
    """

    positions: np.ndarray
    axis: np.ndarray
    fiber_tip: np.ndarray
    min_range: float = 0.001
    max_range: float = 1.300
    normal_max_range: float = 0.060

    def __post_init__(self) -> None:
        pos = np.array(self.positions, dtype=float)
        axis = np.array(self.axis, dtype=float)
        tip = np.array(self.fiber_tip, dtype=float)
        if pos.shape != (3, 3) or axis.shape != (3,) or tip.shape != (3,):
            raise KinematicsError(
                f"ToF layout needs positions (3, 3), axis (3,), tip (3,); got "
                f"{pos.shape}, {axis.shape}, {tip.shape}"
            )
        norm = np.linalg.norm(axis)
        if not norm > 0 or not np.all(np.isfinite(pos)) or not np.all(np.isfinite(tip)):
            raise KinematicsError("ToF layout must be finite with a non-zero axis")
        axis = axis / norm
        in_plane = pos - pos @ axis[:, None] * axis
        if np.linalg.norm(np.cross(in_plane[1] - in_plane[0], in_plane[2] - in_plane[0])) < 1e-8:
            raise KinematicsError("ToF sensors are collinear seen along their axis: no normal possible")
        if not 0.0 <= self.min_range < self.normal_max_range <= self.max_range:
            raise KinematicsError("ToF ranges must satisfy 0 <= min_range < normal_max_range <= max_range")
        for name, value in (("positions", pos), ("axis", axis), ("fiber_tip", tip)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def prospect(cls) -> ToFLayout:
        """PROSPECT: sensors at (0, -22), (20, 10), (-18, 14) mm on the platform plane, looking along +z.

        The sensor faces and fiber tip are taken in the platform plane (z = 0); measure them on the rig.
        """
        return cls(
            np.array([[0.0, -22.0, 0.0], [20.0, 10.0, 0.0], [-18.0, 14.0, 0.0]]) * 1e-3,
            np.array([0.0, 0.0, 1.0]),
            np.zeros(3),
        )


@dataclass(frozen=True, slots=True, eq=False)
class SurfaceEstimate:
    """Plane seen by the ToF sensors, in the platform frame; batched over leading dimensions.

    ``normal`` (..., 3) unit, pointing from the surface back towards the platform; ``distance``
    (...,) m from the fiber tip to the plane along the probe axis; ``tilt`` (...,) rad between the
    normal and the probe axis; ``points`` (..., 3, 3) m the three range hits; ``bad_sensors``
    (..., 3) which readings failed. NaN wherever ``ok`` is False.
    """

    ok: np.ndarray
    reason: np.ndarray
    normal: np.ndarray
    distance: np.ndarray
    tilt: np.ndarray
    points: np.ndarray
    bad_sensors: np.ndarray

    def require(self) -> SurfaceEstimate:
        """This estimate if every reading set is usable, else SurfaceEstimateError with the reasons."""
        if not np.all(self.ok):
            parts = []
            for idx in np.argwhere(~np.atleast_1d(self.ok))[:10]:
                i = tuple(int(k) for k in idx)[: self.ok.ndim]
                sensors = (np.flatnonzero(self.bad_sensors[i]) + 1).tolist()
                which = f" (sensors {sensors})" if sensors else ""
                parts.append(
                    f"{'set ' + str(i) + ': ' if i else ''}"
                    f"{EstimateReason(int(self.reason[i])).name.lower()}{which}"
                )
            raise SurfaceEstimateError("no surface estimate from the ToF ranges: " + "; ".join(parts))
        return self


def estimate_surface(
    ranges: ArrayLike,
    *,
    status: ArrayLike | None = None,
    layout: ToFLayout | None = None,
    max_tilt: float = math.radians(45.0),
) -> SurfaceEstimate:
    """Plane, unit normal and probe-axis distance from three ranges (..., 3) m along the sensor axes.

    ``status`` (..., 3) VL53L4CD range statuses (default all VALID). Planes tilted more than
    ``max_tilt`` rad are refused: the 18° cones then return their nearest edge, not the axis range.
    Never raises on bad readings: see ``ok``/``reason``.
    """
    lay = layout or ToFLayout.prospect()
    d = np.asarray(ranges, dtype=float)
    if d.shape[-1:] != (3,):
        raise KinematicsError(f"ToF ranges must have shape (..., 3), got {d.shape}")
    st = np.zeros(d.shape, dtype=np.int64) if status is None else np.asarray(status)
    st, d = np.broadcast_arrays(st, d)

    bad_status = st != VL53L4CDStatus.VALID
    not_finite = ~np.isfinite(d)
    with np.errstate(invalid="ignore"):
        out_of_range = ~not_finite & ((d < lay.min_range) | (d > lay.max_range))
        too_far = ~not_finite & ~out_of_range & (d > lay.normal_max_range)
    checks = (
        (EstimateReason.SENSOR_STATUS, bad_status),
        (EstimateReason.NOT_FINITE, not_finite),
        (EstimateReason.OUT_OF_RANGE, out_of_range),
        (EstimateReason.TOO_FAR_FOR_NORMAL, too_far),
    )
    reason = np.zeros(d.shape[:-1], dtype=np.uint8)
    bad_sensors = np.zeros(d.shape, dtype=bool)
    for code, mask in reversed(checks):
        hit = np.any(mask, axis=-1)
        reason = np.where(hit, np.uint8(code), reason)
        bad_sensors = np.where(hit[..., None], mask, bad_sensors)

    safe = np.where(np.isfinite(d), d, 0.0)
    points = lay.positions + safe[..., None] * lay.axis  # (..., 3, 3)
    n = np.cross(points[..., 1, :] - points[..., 0, :], points[..., 2, :] - points[..., 0, :])
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where((n @ lay.axis < 0.0)[..., None], n, -n)
    cos_tilt = -(n @ lay.axis)
    tilt = np.arccos(np.clip(cos_tilt, -1.0, 1.0))
    distance = np.sum(n * (points[..., 0, :] - lay.fiber_tip), axis=-1) / (n @ lay.axis)
    reason = np.where((reason == 0) & (tilt > max_tilt), np.uint8(EstimateReason.TOO_STEEP), reason)

    ok = reason == EstimateReason.OK
    nan = np.nan
    return SurfaceEstimate(
        ok=ok,
        reason=reason,
        normal=np.where(ok[..., None], n, nan),
        distance=np.where(ok, distance, nan),
        tilt=np.where(ok, tilt, nan),
        points=np.where((bad_status | not_finite | out_of_range)[..., None], nan, points),
        bad_sensors=bad_sensors,
    )


def match_surface(
    current_pose: Pose,
    ranges: ArrayLike,
    target_offset: float,
    *,
    status: ArrayLike | None = None,
    layout: ToFLayout | None = None,
    gain: float = 1.0,
    max_tilt: float = math.radians(45.0),
) -> Pose:
    """New platform pose (base frame) putting the probe along the measured normal, target_offset m away.

    The probe pivots about the surface point its axis currently hits, so the aimed spot stays put.
    ``gain`` in (0, 1] moves that fraction of the way (rotation and tip position). Raises
    SurfaceEstimateError when the readings give no estimate.
    """
    if not 0.0 < gain <= 1.0:
        raise KinematicsError(f"gain must be in (0, 1], got {gain}")
    if not (math.isfinite(target_offset) and target_offset > 0.0):
        raise KinematicsError(f"target offset must be a positive distance in m, got {target_offset}")
    lay = layout or ToFLayout.prospect()
    d = np.asarray(ranges, dtype=float)
    if d.shape != (3,):
        raise KinematicsError(f"match_surface takes one set of 3 ranges, got shape {d.shape}")
    est = estimate_surface(d, status=status, layout=lay, max_tilt=max_tilt).require()

    rot, t = current_pose.rotation, current_pose.translation
    normal = rot @ est.normal
    axis = rot @ lay.axis
    tip = t + rot @ lay.fiber_tip
    spot = tip + float(est.distance) * axis
    full = rotation_between(axis, -normal)
    if gain < 1.0:
        full = rotvec_to_matrix(gain * matrix_to_rotvec(full))
    new_rot = full @ rot
    new_tip = tip + gain * (spot + target_offset * normal - tip)
    return Pose(new_tip - new_rot @ lay.fiber_tip, new_rot)
