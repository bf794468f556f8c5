"""The small protocols every device backend implements: the real drivers in this package and the
simulated rig in prospect_flow.sim alike, so nodes never know which one they talk to.

Units: metres, radians, integer nanoseconds, Dynamixel ticks (XL330: 4096 per revolution),
spectrometer counts. Every backend is a context manager; `close()` leaves the device safe
(torque off, lamps off, arm stopped). Faults raise prospect_flow.errors.DriverError (or a subclass),
never return None.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, slots=True)
class ToFReading:
    """Three VL53L4CD ranges, one per sensor, in the sensor order of the rig config."""

    distance_m: np.ndarray  # (3,) float64, metres along each sensor axis
    status: np.ndarray  # (3,) int, VL53L4CD range status, 0 = valid (kinematics.tof.VL53L4CDStatus)
    sequence: int  # board sequence number, increments per reading
    lamps_on: bool  # the lamps were on while ranging: the reading is not to be trusted
    stamp_ns: int  # when the ranging finished (sim or wall clock)


@runtime_checkable
class ServoBus(Protocol):
    """Six position-controlled servos (ids 1..6)."""

    ids: tuple[int, ...]

    def write_goal_ticks(self, ticks: np.ndarray) -> None:
        """Send six goal positions; refuses (DriverError) anything outside the configured tick window
        before a byte is written."""

    def read_present_ticks(self) -> np.ndarray:
        """(6,) int64 present positions."""

    def read_hardware_errors(self) -> np.ndarray:
        """(6,) int64 Hardware Error Status (XL330 addr 70), 0 = none."""

    def close(self) -> None: ...


@runtime_checkable
class ToFLampBoard(Protocol):
    """The QtPy board: three ToF sensors behind a multiplexer and the lamp MOSFET."""

    def read_ranges(self) -> ToFReading: ...

    def set_lamps(self, on: bool) -> None:
        """Switch the lamps and wait for the board's acknowledgement."""

    @property
    def lamps_on(self) -> bool: ...

    def close(self) -> None:
        """Lamps off, then release the port."""


@runtime_checkable
class Spectrometer(Protocol):
    @property
    def wavelengths_nm(self) -> np.ndarray:
        """(B,) float64 band centres."""

    @property
    def max_count(self) -> float:
        """Saturation level of the detector."""

    @property
    def integration_time_us(self) -> int: ...

    def set_integration_time_us(self, integration_time_us: int) -> None: ...

    def capture(self, n: int = 1) -> np.ndarray:
        """(n, B) float64 raw counts, n consecutive integrations."""

    def close(self) -> None: ...


@runtime_checkable
class Arm(Protocol):
    """A robot arm moving the Stewart base (the arm's tool frame) in the arm base frame."""

    def move_tool(self, translation: np.ndarray, rotation: np.ndarray) -> None:
        """Move the tool frame to (translation (3,) m, rotation (3, 3)) and return when there;
        UnreachablePoseError if the pose cannot be reached (nothing is moved)."""

    def move_path(self, poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        """Move the tool frame through `poses` (translation, rotation) in order, without stopping at the
        via poses, and return at the last; UnreachablePoseError if any pose cannot be reached (nothing is
        moved)."""

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured tool pose (translation (3,), rotation (3, 3))."""

    def stop(self) -> None:
        """Stop now (protective stop on a real arm)."""

    def close(self) -> None: ...


@runtime_checkable
class DepthCamera(Protocol):
    def capture(self) -> np.ndarray:
        """(N, 3) float64 points in the camera frame, metres; invalid pixels dropped."""

    def close(self) -> None: ...
