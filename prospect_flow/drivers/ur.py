"""A Universal Robots arm (UR3e) through ur_rtde; implements protocols.Arm.

``move_tool`` checks the pose against the controller's safety limits and inverse kinematics (an
unreachable pose raises UnreachablePoseError and nothing moves), then runs an asynchronous moveL
at the configured speed and acceleration, polling so that ``stop()`` from another thread (the estop
topic) takes effect within one poll. Any failure during a motion stops the arm (stopL) before the
error is raised. ur_rtde belongs to the optional ``hardware`` extra and is imported only here.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from prospect_flow.drivers._common import Device, import_sdk, requires_open
from prospect_flow.errors import ConfigError, DriverError, KinematicsError, UnreachablePoseError
from prospect_flow.runtime.config import Bound, check_bounds

__all__ = ["ArmStoppedError", "URArm", "URConfig"]

log = logging.getLogger(__name__)
T = TypeVar("T")


class ArmStoppedError(DriverError):
    """A motion ended in a stop: ours (error, estop) or the controller's (protective or emergency stop)."""


# --- the part of ur_rtde the backend uses ---------------------------------------------------------------


class RTDEControl(Protocol):
    """``rtde_control.RTDEControlInterface``."""

    # moveL(pose, speed, acceleration, asynchronous), or the path form moveL(path, asynchronous) with
    # path entries [x, y, z, rx, ry, rz, speed, acceleration, blend]
    def moveL(self, pose: list, *args: float | bool) -> bool: ...  # noqa: N802
    def stopL(self, a: float, asynchronous: bool) -> None: ...  # noqa: N802
    def getAsyncOperationProgress(self) -> int: ...  # noqa: N802
    def isPoseWithinSafetyLimits(self, pose: list[float]) -> bool: ...  # noqa: N802
    def getInverseKinematicsHasSolution(self, x: list[float]) -> bool: ...  # noqa: N802
    def setTcp(self, tcp_offset: list[float]) -> bool: ...  # noqa: N802
    def triggerProtectiveStop(self) -> bool: ...  # noqa: N802
    def stopScript(self) -> None: ...  # noqa: N802
    def disconnect(self) -> None: ...


class RTDEReceive(Protocol):
    """``rtde_receive.RTDEReceiveInterface``."""

    def getActualTCPPose(self) -> list[float]: ...  # noqa: N802
    def isProtectiveStopped(self) -> bool: ...  # noqa: N802
    def isEmergencyStopped(self) -> bool: ...  # noqa: N802
    def disconnect(self) -> None: ...


_UR_BOUNDS = {
    "position_tolerance_m": Bound(hi=0.1),
    "rotation_tolerance_rad": Bound(hi=1.0),
    "poll_s": Bound(hi=1.0, why="an e-stop is acted on within one poll"),
    "move_timeout_s": Bound(hi=3600.0),
}


@dataclass(frozen=True, slots=True)
class URConfig:
    """The controller's address and motion limits (a rig's ``[arm.ur]``) in SI units: tool speed m/s,
    tool acceleration and stop deceleration m/s², ``tcp_offset`` [x, y, z, rx, ry, rz] (m, rotation
    vector) from the flange to the Stewart base (None: the controller's TCP). Errors name the field;
    a rig prefixes its section. ``host`` is empty by default: a rig using the arm must set it."""

    host: str = ""
    speed_m_s: float = 0.05
    acceleration_m_s2: float = 0.3
    stop_deceleration_m_s2: float = 1.2
    tcp_offset: tuple[float, float, float, float, float, float] | None = None
    position_tolerance_m: float = 1e-3  # arrival check
    rotation_tolerance_rad: float = 0.01
    poll_s: float = 0.008  # one RTDE cycle at 125 Hz
    blend_m: float = 0.005  # blend radius through a path's via poses (capped at half the shorter segment)
    move_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        # UR tool speed is capped at 3 m/s by the controller; the config must be inside it.
        limits = {"speed_m_s": 3.0, "acceleration_m_s2": 150.0, "stop_deceleration_m_s2": 150.0}
        for name, hi in limits.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= hi):
                raise ConfigError(f"{name}: expected 0 < value <= {hi}, got {v!r}")
        if self.tcp_offset is not None and (len(self.tcp_offset) != 6 or not all(map(math.isfinite, self.tcp_offset))):
            raise ConfigError(f"tcp_offset: expected 6 finite numbers [x, y, z, rx, ry, rz], got {self.tcp_offset}")
        if not (isinstance(self.blend_m, int | float) and 0 <= self.blend_m <= 0.1):
            raise ConfigError(f"blend_m: expected 0 <= value <= 0.1 m, got {self.blend_m!r}")
        for name in ("position_tolerance_m", "rotation_tolerance_rad", "poll_s", "move_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        check_bounds(self, _UR_BOUNDS)


def _ur_pose(translation: ArrayLike, rotation: ArrayLike) -> list[float]:
    t = np.asarray(translation, dtype=float)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise KinematicsError(f"tool translation must be 3 finite numbers (m), got {t.tolist()}")
    from prospect_flow.kinematics.rotations import as_rotation_matrix, matrix_to_rotvec  # scipy: on use only

    r = as_rotation_matrix(rotation, name="tool rotation")
    if r.shape != (3, 3):
        raise KinematicsError(f"tool rotation must be one (3, 3) matrix, got shape {r.shape}")
    return [*t.tolist(), *matrix_to_rotvec(r).tolist()]  # UR pose: [x, y, z, rx, ry, rz], rotation vector


class URArm(Device):
    """A UR arm over RTDE; a context manager. ``control``/``receive`` replace the ur_rtde interfaces (tests)."""

    def __init__(
        self, config: URConfig, *, control: RTDEControl | None = None, receive: RTDEReceive | None = None
    ) -> None:
        self.config = config
        host = config.host
        self._name = f"UR arm {host}"
        self._stop_requested = threading.Event()
        self._moving = threading.Lock()
        if control is None or receive is None:
            rtde_control = import_sdk("rtde_control", package="ur-rtde", device="UR arm")
            rtde_receive = import_sdk("rtde_receive", package="ur-rtde", device="UR arm")
            try:
                receive = receive or rtde_receive.RTDEReceiveInterface(host)
                control = control or rtde_control.RTDEControlInterface(host)
            except RuntimeError as e:
                raise DriverError(
                    f"cannot connect to the UR controller at {host}: {e}; check the network, remote control mode "
                    "and that no other program holds RTDE"
                ) from e
        self._control: RTDEControl = control
        self._receive: RTDEReceive = receive
        self._closed = False
        tcp = config.tcp_offset
        if tcp is not None:
            self._call("setTcp", lambda: self._control.setTcp([float(v) for v in tcp]))

    # --- Arm --------------------------------------------------------------------------------------------

    @requires_open
    def move_tool(self, translation: np.ndarray, rotation: np.ndarray) -> None:
        """Move the tool frame to (translation (3,) m, rotation (3, 3)) with moveL; returns when there."""
        self.move_path([(translation, rotation)])

    @requires_open
    def move_path(self, poses: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
        """Move the tool frame through `poses` in order with one moveL path (blended through the via poses
        by `blend_m`, stopping at the last); every pose is checked against the safety limits and IK first."""
        if len(poses) == 0:
            raise DriverError(f"{self._name}: move_path needs at least one pose")
        path = [_ur_pose(t, r) for t, r in poses]
        for pose in path:
            if not self._call("isPoseWithinSafetyLimits", lambda p=pose: self._control.isPoseWithinSafetyLimits(p)):
                raise UnreachablePoseError(f"tool pose {_fmt(pose)} is outside the controller's safety limits")
            if not self._call("inverse kinematics", lambda p=pose: self._control.getInverseKinematicsHasSolution(p)):
                raise UnreachablePoseError(f"tool pose {_fmt(pose)} has no inverse kinematics solution on the arm")
        self._check_not_stopped()
        c = self.config
        pose = path[-1]
        with self._moving:
            self._stop_requested.clear()
            try:
                if len(path) == 1:
                    started = self._control.moveL(pose, c.speed_m_s, c.acceleration_m_s2, True)
                else:  # ur_rtde's path form: [x, y, z, rx, ry, rz, speed, acceleration, blend] per pose
                    blends = [*(min(c.blend_m, _half_segment(path, k)) for k in range(len(path) - 1)), 0.0]
                    started = self._control.moveL([[*p, c.speed_m_s, c.acceleration_m_s2, b]
                                                   for p, b in zip(path, blends, strict=True)], True)
                if not started:
                    raise ArmStoppedError(f"{self._name}: the controller refused moveL to {_fmt(pose)}")
                self._wait(pose)
            except DriverError as e:
                self._stop_after(e)
                raise
            except Exception as e:  # ur_rtde raises RuntimeError; whatever it is, the arm stops first
                self._stop_after(e)
                raise DriverError(f"{self._name}: moveL to {_fmt(pose)} failed ({e}); the arm was stopped") from e
            except BaseException as e:  # KeyboardInterrupt, SystemExit: stop, then let it through
                self._stop_after(e)
                raise
        self._check_arrived(pose)

    @requires_open
    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured tool pose: translation (3,) m, rotation (3, 3), in the arm base frame."""
        pose = np.asarray(self._call("getActualTCPPose", self._receive.getActualTCPPose), dtype=float)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise DriverError(f"{self._name}: the controller reported an invalid TCP pose {pose.tolist()}")
        from prospect_flow.kinematics.rotations import rotvec_to_matrix

        return pose[:3].copy(), rotvec_to_matrix(pose[3:])

    def stop(self) -> None:
        """Decelerate to a stop now (stopL at the configured deceleration); safe from any thread.
        A no-op once closed: closing already stopped the arm and the RTDE script."""
        if self._closed:
            return
        self._stop_requested.set()
        if self._moving.acquire(blocking=False):
            try:  # no motion in progress: stop here; otherwise the moving thread stops within one poll
                self._stopl()
            finally:
                self._moving.release()

    def close(self) -> None:
        """Stop, stop the RTDE control script, disconnect both interfaces."""
        if self._closed:
            return
        errors = []
        try:
            self.stop()
        except DriverError as e:
            errors.append(str(e))
        for name, call in (
            ("stopScript", self._control.stopScript),
            ("control disconnect", self._control.disconnect),
            ("receive disconnect", self._receive.disconnect),
        ):
            try:
                call()
            except RuntimeError as e:
                errors.append(f"{name}: {e}")
        self._closed = True
        if errors:
            raise DriverError(f"{self._name}: close: " + "; ".join(errors))

    # --- internals ---------------------------------------------------------------------------------------

    def _call(self, name: str, fn: Callable[[], T]) -> T:
        try:
            return fn()
        except RuntimeError as e:
            raise DriverError(f"{self._name}: {name} failed: {e}; check the RTDE connection") from e

    def _wait(self, pose: list[float]) -> None:
        deadline = time.monotonic() + self.config.move_timeout_s
        while self._control.getAsyncOperationProgress() >= 0:  # < 0: no async motion running
            if self._stop_requested.is_set():
                raise ArmStoppedError(f"{self._name}: stopped on request before reaching {_fmt(pose)}")
            self._check_not_stopped()
            if time.monotonic() > deadline:
                raise ArmStoppedError(f"{self._name}: moveL to {_fmt(pose)} took over {self.config.move_timeout_s} s")
            time.sleep(self.config.poll_s)
        self._check_not_stopped()

    def _check_not_stopped(self) -> None:
        if self._receive.isEmergencyStopped():
            raise ArmStoppedError(f"{self._name}: emergency stop is active; release it on the pendant")
        if self._receive.isProtectiveStopped():
            raise ArmStoppedError(f"{self._name}: protective stop is active; clear it on the pendant, then retry")

    def _check_arrived(self, pose: list[float]) -> None:
        t, r = self.tool_pose()
        from prospect_flow.kinematics.rotations import rotvec_to_matrix

        target_r = rotvec_to_matrix(np.asarray(pose[3:]))
        dp = float(np.linalg.norm(t - np.asarray(pose[:3])))
        cos = (np.trace(target_r.T @ r) - 1.0) / 2.0
        dr = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        if dp > self.config.position_tolerance_m or dr > self.config.rotation_tolerance_rad:
            raise DriverError(
                f"{self._name}: moveL ended {dp * 1000:.2f} mm / {dr:.4f} rad from {_fmt(pose)}; "
                "check the TCP offset and payload"
            )

    def _stopl(self) -> None:
        try:
            self._control.stopL(self.config.stop_deceleration_m_s2, False)
        except RuntimeError as e:
            log.error("%s: stopL failed (%s); triggering a protective stop", self._name, e)
            try:
                self._control.triggerProtectiveStop()
            except RuntimeError as e2:
                raise DriverError(f"{self._name}: could not stop the arm ({e}; {e2}): use the emergency stop") from e2
            raise DriverError(f"{self._name}: stopL failed ({e}); a protective stop was triggered instead") from e

    def _stop_after(self, error: BaseException) -> None:
        log.error("%s: stopping after %s: %s", self._name, type(error).__name__, error)
        try:
            self._stopl()
        except DriverError as e:
            log.error("%s", e)


def _half_segment(path: list[list[float]], k: int) -> float:
    """Half the shorter segment at via pose k: the largest blend radius the controller accepts there."""
    here = np.asarray(path[k][:3])
    before = np.asarray(path[k - 1][:3]) if k > 0 else here
    after = np.asarray(path[k + 1][:3])
    lengths = [float(np.linalg.norm(here - before)), float(np.linalg.norm(after - here))]
    return 0.5 * min(x for x in lengths if x > 0) if any(x > 0 for x in lengths) else 0.0


def _fmt(pose: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.4f}" for v in pose) + "]"
