"""Six XL330-M288-T servos on one Protocol 2.0 bus, through the real dynamixel_sdk (implements ServoBus).

Opening the bus pings every id, puts each servo in position mode, writes the tick window as its
position limits, the profile and the position gains, holds the present position and enables torque.
Goals outside the tick window are refused before a byte is written. A servo that reports a hardware
error is logged, rebooted and configured again; ``close()`` turns torque off.

    cal = geometry.servos  # the goal window IK checks against is the one the bus enforces
    with DynamixelBus(DynamixelConfig("/dev/ttyUSB0"), tick_min=cal.tick_min, tick_max=cal.tick_max) as bus:
        bus.write_goal_ticks(ticks)
        present = bus.read_present_ticks()

dynamixel_sdk is imported when a bus opens, not with this module: a rig config embeds DynamixelConfig.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import termios
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

import numpy as np
import serial
from numpy.typing import ArrayLike

from prospect_flow.drivers._common import Device, requires_open
from prospect_flow.drivers.xl330 import (
    ALERT_BIT,
    DEFAULT_BAUDRATE,
    MODEL_NUMBER,
    TICKS_PER_REV,
    HardwareError,
    OperatingMode,
    Reg,
    Register,
)
from prospect_flow.errors import ConfigError, DriverError, GoalRefusedError
from prospect_flow.runtime.config import Bound

__all__ = [
    "DynamixelBus",
    "DynamixelCommError",
    "DynamixelConfig",
    "HardwareFault",
    "MissingServoError",
    "ServoWindowError",
]

log = logging.getLogger(__name__)

SUPPORTED_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
DEFAULT_IDS = (1, 2, 3, 4, 5, 6)


class DynamixelCommError(DriverError):
    """A servo did not answer, answered garbage, or refused an instruction."""


class MissingServoError(DynamixelCommError):
    """One or more servos did not answer the ping when the bus opened; ``ids`` lists them."""

    def __init__(self, message: str, ids: tuple[int, ...]) -> None:
        super().__init__(message)
        self.ids = ids


class ServoWindowError(GoalRefusedError):
    """Goal ticks outside the tick window; nothing was written. ``violations`` = (id, goal, min, max)."""

    def __init__(self, message: str, violations: tuple[tuple[int, int, int, int], ...]) -> None:
        super().__init__(message)
        self.violations = violations


# --- the part of dynamixel_sdk the driver uses ------------------------------------------------------


class PortHandlerLike(Protocol):
    is_using: bool

    def openPort(self) -> bool: ...
    def closePort(self) -> None: ...
    def setBaudRate(self, baudrate: int) -> bool: ...


class PacketHandlerLike(Protocol):
    def ping(self, port: PortHandlerLike, dxl_id: int) -> tuple[int, int, int]: ...
    def reboot(self, port: PortHandlerLike, dxl_id: int) -> tuple[int, int]: ...
    def readTxRx(self, port: PortHandlerLike, dxl_id: int, address: int, length: int) -> tuple[list[int], int, int]: ...
    def writeTxRx(self, port: PortHandlerLike, dxl_id: int, address: int, length: int, data: list[int]) -> tuple[int, int]: ...  # noqa: E501
    def getTxRxResult(self, result: int) -> str: ...
    def getRxPacketError(self, error: int) -> str: ...


@functools.cache
def _sdk() -> tuple[ModuleType, type]:
    """dynamixel_sdk, and its port class with a configurable USB latency."""
    import dynamixel_sdk

    class PortHandler(dynamixel_sdk.PortHandler):
        """Packet timeout = bytes·t_byte + 2·latency + 2 ms (the SDK assumes a fixed 16 ms latency)."""

        def __init__(self, port_name: str, latency_ms: float) -> None:
            super().__init__(port_name)
            self.latency_ms = latency_ms

        def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - SDK name
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0

    return dynamixel_sdk, PortHandler


# --- configuration ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DynamixelConfig:
    """Bus and servo settings (a rig's ``[servo.dynamixel]``). Units: profile velocity 0.229 rev/min,
    profile acceleration 214.577 rev/min² (0 = unlimited for both), gains in the servo's raw units.

    The goal tick window is not among them: it is the servo calibration's (``[stewart.servos]``),
    given to :class:`DynamixelBus` with the config. Errors name the field; a rig prefixes its section.
    """

    port: str = "/dev/ttyUSB0"
    baudrate: int = DEFAULT_BAUDRATE
    ids: tuple[int, ...] = DEFAULT_IDS
    profile_velocity: int = 100
    profile_acceleration: int = 20
    position_p_gain: int = 400
    position_i_gain: int = 0
    position_d_gain: int = 0
    latency_ms: float = 16.0  # USB-serial latency timer (U2D2/FTDI default 16 ms)
    model_number: int = MODEL_NUMBER  # every servo must report it when pinged
    reboot_on_error: bool = True
    boot_timeout_s: float = 2.0
    retries: int = 1  # extra attempts of a ping, read or single-servo write that got no valid status

    def __post_init__(self) -> None:
        ids = tuple(int(i) for i in self.ids)
        if not ids or len(set(ids)) != len(ids) or not all(0 <= i <= 252 for i in ids):
            raise ConfigError(f"ids: expected distinct ids in 0..252, got {list(self.ids)}")
        object.__setattr__(self, "ids", ids)
        if self.baudrate not in SUPPORTED_BAUDRATES:
            raise ConfigError(f"baudrate: {self.baudrate} is not one of {list(SUPPORTED_BAUDRATES)}")
        ranges = {"profile_velocity": 32767, "profile_acceleration": 32767, "position_p_gain": 16383,
                  "position_i_gain": 16383, "position_d_gain": 16383, "model_number": 65535, "retries": 10}
        for name, hi in ranges.items():
            if not 0 <= getattr(self, name) <= hi:
                raise ConfigError(f"{name}: expected 0..{hi}, got {getattr(self, name)}")
        for name in ("latency_ms", "boot_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        Bound(hi=1000.0, why="every packet waits up to twice this").check("latency_ms", self.latency_ms)
        Bound(hi=60.0, why="an XL330 boots in well under a second").check("boot_timeout_s", self.boot_timeout_s)


def _tick_window(tick_min: ArrayLike, tick_max: ArrayLike, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The goal window as two (n,) int64 arrays, from one value or one per servo each."""
    out = []
    for name, value in (("tick_min", tick_min), ("tick_max", tick_max)):
        raw = np.asarray(value)
        try:
            arr = np.broadcast_to(raw, (n,))
        except ValueError as e:
            raise ConfigError(f"{name}: expected one value or {n}, got {raw.tolist()}") from e
        if not np.all(np.isfinite(arr.astype(float))) or np.any(arr != np.round(arr)):
            raise ConfigError(f"{name}: expected integers, got {raw.tolist()}")
        out.append(arr.astype(np.int64))
    lo, hi = out
    # Position mode spans one revolution, 0..4095, as ServoCalibration requires.
    if np.any(lo < 0) or np.any(hi > TICKS_PER_REV - 1) or np.any(lo >= hi):
        raise ConfigError(
            f"tick_min/tick_max: need 0 <= tick_min < tick_max <= {TICKS_PER_REV - 1}, "
            f"got {lo.tolist()} .. {hi.tolist()}"
        )
    return lo, hi


@dataclass(frozen=True, slots=True)
class HardwareFault:
    """A hardware error one servo reported (Hardware Error Status bits) and what was done about it."""

    servo_id: int
    bits: int
    stamp_ns: int
    rebooted: bool

    def describe(self) -> str:
        action = "rebooted and reconfigured" if self.rebooted else "left as is (reboot_on_error off)"
        what = HardwareError.describe(self.bits)
        return f"servo {self.servo_id}: hardware error 0x{self.bits:02x} ({what}), {action}"


# --- the driver ------------------------------------------------------------------------------------


def _le(value: int, size: int) -> list[int]:
    return list((value & ((1 << (8 * size)) - 1)).to_bytes(size, "little"))


def _signed32(value: int) -> int:
    return value - (1 << 32) if value >= 1 << 31 else value


class DynamixelBus(Device):
    """XL330 servos on one bus; a context manager. See the module docstring for what opening does.

    ``tick_min``/``tick_max`` are the goal window, one value or one per servo: the rig's servo
    calibration (``StewartGeometry.servos``), so the bus refuses exactly what IK refuses. A bad window
    raises ConfigError before the port is opened.
    """

    def __init__(
        self,
        config: DynamixelConfig,
        *,
        tick_min: ArrayLike,
        tick_max: ArrayLike,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self._tick_min, self._tick_max = _tick_window(tick_min, tick_max, len(config.ids))
        self.config = config
        self.ids = config.ids
        self._name = f"Dynamixel bus {config.port}"
        self._clock = clock
        self._lock = threading.RLock()
        self._faults: list[HardwareFault] = []
        self._missing: tuple[int, ...] = ()
        self._dxl, port_handler = _sdk()
        self._port: PortHandlerLike = port_handler(config.port, config.latency_ms)
        self._ph: PacketHandlerLike = self._dxl.PacketHandler(2.0)
        try:
            opened = self._port.openPort() and self._port.setBaudRate(config.baudrate)
        except (serial.SerialException, OSError, termios.error) as e:
            raise DriverError(
                f"cannot open servo port {config.port}: {e}; check the U2D2 cable and the port name"
            ) from e
        if not opened:
            raise DriverError(f"cannot open servo port {config.port} at {config.baudrate} baud")
        self._closed = False
        try:
            self._ping_all()
            for servo_id in self.ids:
                self._configure(servo_id, check_errors=True)
        except BaseException:
            self._shutdown(raise_errors=False)
            raise

    def _ping_all(self) -> None:
        missing, wrong = [], []
        for servo_id in self.ids:
            for _ in range(1 + self.config.retries):
                with self._io(servo_id, "ping"):
                    model, result, _ = self._ph.ping(self._port, servo_id)
                if result == self._dxl.COMM_SUCCESS:
                    break
            if result != self._dxl.COMM_SUCCESS:
                missing.append(servo_id)
            elif model != self.config.model_number:
                wrong.append(f"servo {servo_id} is model {model}")
        if missing:
            self._missing = tuple(missing)
            names = ", ".join(str(i) for i in missing)
            raise MissingServoError(
                f"servo {names} did not answer a ping on {self.config.port} at {self.config.baudrate} baud: "
                f"check its id, cable and power (expected ids {list(self.ids)})",
                tuple(missing),
            )
        if wrong:
            raise DynamixelCommError(
                f"{'; '.join(wrong)}, expected model {self.config.model_number}"
                f"{' (XL330-M288-T)' if self.config.model_number == MODEL_NUMBER else ''}: "
                "fix the ids or set model_number"
            )

    def _configure(self, servo_id: int, *, check_errors: bool) -> None:
        """Torque off, position mode, window as position limits, profile, gains, hold, torque on."""
        c, k = self.config, self.ids.index(servo_id)
        if check_errors:
            bits = self._read(servo_id, Reg.HARDWARE_ERROR_STATUS)
            if bits:
                self._recover(servo_id, bits)
                return
        self._write(servo_id, Reg.TORQUE_ENABLE, 0)
        eeprom = (
            (Reg.OPERATING_MODE, int(OperatingMode.POSITION)),
            (Reg.MIN_POSITION_LIMIT, int(self._tick_min[k])),
            (Reg.MAX_POSITION_LIMIT, int(self._tick_max[k])),
        )
        for reg, value in eeprom:
            if self._read(servo_id, reg) != value:  # EEPROM: write only what differs
                self._write(servo_id, reg, value)
        ram = (
            (Reg.PROFILE_ACCELERATION, c.profile_acceleration),
            (Reg.PROFILE_VELOCITY, c.profile_velocity),
            (Reg.POSITION_P_GAIN, c.position_p_gain),
            (Reg.POSITION_I_GAIN, c.position_i_gain),
            (Reg.POSITION_D_GAIN, c.position_d_gain),
        )
        for reg, value in ram:
            self._write(servo_id, reg, value)
        present = _signed32(self._read(servo_id, Reg.PRESENT_POSITION))
        if not self._tick_min[k] <= present <= self._tick_max[k]:
            raise DriverError(
                f"servo {servo_id} is at {present} ticks, outside its window {self._tick_min[k]}..{self._tick_max[k]}: "
                "torque is off; move it into the window by hand or fix tick_min/tick_max"
            )
        self._write(servo_id, Reg.GOAL_POSITION, present)  # hold where it is: no jump on torque on
        self._write(servo_id, Reg.TORQUE_ENABLE, 1)

    # --- SDK calls ---------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _io(self, servo_id: int | None, what: str) -> Iterator[None]:
        try:
            yield
        except (serial.SerialException, OSError, termios.error) as e:
            self._port.is_using = False
            who = f"servo {servo_id}" if servo_id is not None else "servo bus"
            raise DynamixelCommError(
                f"{who}: {what} failed, the port {self.config.port} is gone ({e}); check the USB cable and reopen"
            ) from e

    def _check(self, servo_id: int, what: str, result: int, error: int) -> None:
        if result != self._dxl.COMM_SUCCESS:
            raise DynamixelCommError(
                f"servo {servo_id}: {what}: {self._ph.getTxRxResult(result)} "
                f"(timeout {self._timeout_hint()}); check its cable and power"
            )
        if error & ~ALERT_BIT:
            raise DynamixelCommError(f"servo {servo_id}: {what} refused: {self._ph.getRxPacketError(error)}")

    def _timeout_hint(self) -> str:
        return f"latency {self.config.latency_ms:g} ms at {self.config.baudrate} baud"

    def _read(self, servo_id: int, reg: Register) -> int:
        what = f"read {reg.size} B at address {reg.address}"
        for _ in range(1 + self.config.retries):
            with self._io(servo_id, what):
                data, result, error = self._ph.readTxRx(self._port, servo_id, reg.address, reg.size)
            if result == self._dxl.COMM_SUCCESS:
                break
        self._check(servo_id, what, result, error)
        return int.from_bytes(bytes(data), "little")

    def _write(self, servo_id: int, reg: Register, value: int) -> int:
        """Write a register; returns the status error byte (its ALERT bit flags a hardware error)."""
        what = f"write {value} to address {reg.address}"
        for _ in range(1 + self.config.retries):  # a register write is idempotent
            with self._io(servo_id, what):
                result, error = self._ph.writeTxRx(self._port, servo_id, reg.address, reg.size, _le(value, reg.size))
            if result == self._dxl.COMM_SUCCESS:
                break
        self._check(servo_id, what, result, error)
        return error

    def _sync_read(self, reg: Register) -> np.ndarray:
        group = self._dxl.GroupSyncRead(self._port, self._ph, reg.address, reg.size)
        for servo_id in self.ids:
            group.addParam(servo_id)
        for _ in range(1 + self.config.retries):
            with self._io(None, f"sync read of address {reg.address}"):
                result = group.txRxPacket()
            if result == self._dxl.COMM_SUCCESS:
                break
        if result != self._dxl.COMM_SUCCESS:
            silent = [i for i in self.ids if not group.data_dict.get(i)]  # answered ids hold their data
            who = f"servo {silent[0]}" if silent else "the servo bus"
            raise DynamixelCommError(
                f"{who} did not answer the sync read of address {reg.address}: {self._ph.getTxRxResult(result)} "
                f"({self._timeout_hint()}); check its cable and power"
            )
        return np.array([group.getData(i, reg.address, reg.size) for i in self.ids], dtype=np.int64)

    # --- ServoBus -------------------------------------------------------------------------------------

    @requires_open
    def write_goal_ticks(self, ticks: ArrayLike) -> None:
        """Sync-write goal positions (ticks, one per id); refuses the whole set if any leaves the window."""
        goal = np.asarray(ticks)
        n = len(self.ids)
        if goal.shape != (n,):
            raise DriverError(f"expected {n} goal ticks for servos {list(self.ids)}, got shape {goal.shape}")
        as_float = goal.astype(float)
        if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)):
            raise DriverError(f"goal ticks must be finite integers, got {goal.tolist()}; nothing was sent")
        # Checked in floating point, like ServoCalibration.to_ticks, before any integer cast.
        bad = (as_float < self._tick_min) | (as_float > self._tick_max)
        if np.any(bad):
            violations = tuple(
                (self.ids[k], int(as_float[k]), int(self._tick_min[k]), int(self._tick_max[k]))
                for k in np.flatnonzero(bad)
            )
            detail = "; ".join(f"servo {i}: {g} not in {lo}..{hi}" for i, g, lo, hi in violations)
            raise ServoWindowError(f"goal ticks outside the tick window, nothing was sent: {detail}", violations)
        group = self._dxl.GroupSyncWrite(self._port, self._ph, Reg.GOAL_POSITION.address, Reg.GOAL_POSITION.size)
        for servo_id, value in zip(self.ids, as_float.astype(np.int64).tolist(), strict=True):
            group.addParam(servo_id, _le(value, 4))
        with self._lock, self._io(None, "sync write of goal positions"):
            result = group.txPacket()
        if result != self._dxl.COMM_SUCCESS:
            raise DynamixelCommError(f"sync write of goal positions failed: {self._ph.getTxRxResult(result)}")

    @requires_open
    def read_present_ticks(self) -> np.ndarray:
        """(n,) int64 Present Position (addr 132) of every servo, in id order, by one sync read."""
        with self._lock:
            raw = self._sync_read(Reg.PRESENT_POSITION)
        return np.array([_signed32(int(v)) for v in raw], dtype=np.int64)

    @requires_open
    def read_hardware_errors(self) -> np.ndarray:
        """(n,) int64 Hardware Error Status (addr 70), 0 = none, as read. Each faulted servo is reported
        (log + ``faults``) and, with ``reboot_on_error``, rebooted and configured again before returning."""
        with self._lock:
            bits = self._sync_read(Reg.HARDWARE_ERROR_STATUS)
            for servo_id, b in zip(self.ids, bits.tolist(), strict=True):
                if b:
                    self._recover(servo_id, b)
        return bits

    def _recover(self, servo_id: int, bits: int) -> None:
        fault = HardwareFault(servo_id, bits, self._clock(), self.config.reboot_on_error)
        self._faults.append(fault)
        log.warning("%s", fault.describe())
        if not self.config.reboot_on_error:
            return
        with self._io(servo_id, "reboot"):
            result, error = self._ph.reboot(self._port, servo_id)
        self._check(servo_id, "reboot", result, error)
        self._wait_boot(servo_id)
        self._configure(servo_id, check_errors=False)
        left = self._read(servo_id, Reg.HARDWARE_ERROR_STATUS)
        if left:
            raise DynamixelCommError(
                f"servo {servo_id}: hardware error 0x{left:02x} ({HardwareError.describe(left)}) persists after a "
                "reboot: check its load, supply voltage and temperature"
            )

    def _wait_boot(self, servo_id: int) -> None:
        deadline = time.monotonic() + self.config.boot_timeout_s
        while True:
            with self._io(servo_id, "ping after reboot"):
                _, result, _ = self._ph.ping(self._port, servo_id)
            if result == self._dxl.COMM_SUCCESS:
                return
            if time.monotonic() > deadline:
                raise DynamixelCommError(
                    f"servo {servo_id} did not come back within {self.config.boot_timeout_s} s of a reboot: "
                    "check its power"
                )

    @property
    def faults(self) -> tuple[HardwareFault, ...]:
        """Every hardware error reported since the bus opened, oldest first."""
        return tuple(self._faults)

    @contextlib.contextmanager
    def torque_disabled(self) -> Iterator[None]:
        """Torque off for the block (e.g. to move the platform by hand); back on, holding position, after."""
        with self._lock:
            for servo_id in self.ids:
                self._write(servo_id, Reg.TORQUE_ENABLE, 0)
            try:
                yield
            finally:
                for servo_id in self.ids:
                    self._configure(servo_id, check_errors=False)

    # --- closing ----------------------------------------------------------------------------------------

    def close(self) -> None:
        """Torque off on every servo that answers, then release the port (idempotent)."""
        if self._closed:
            return
        self._shutdown(raise_errors=True)

    def _shutdown(self, *, raise_errors: bool) -> None:
        failures = []
        with self._lock:
            try:
                for servo_id in self.ids:
                    if servo_id in self._missing:
                        continue
                    try:
                        self._write(servo_id, Reg.TORQUE_ENABLE, 0)
                    except DriverError as e:
                        failures.append(str(e))
            finally:
                self._closed = True
                with contextlib.suppress(OSError, serial.SerialException, termios.error):
                    self._port.closePort()
        if failures:
            msg = f"torque off failed on close ({len(failures)} servo(s)): " + "; ".join(failures)
            if raise_errors:
                raise DynamixelCommError(msg)
            log.error("%s", msg)
