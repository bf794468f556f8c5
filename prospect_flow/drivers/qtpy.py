"""The QtPy ToF + lamp board over USB serial (pyserial); implements ToFLampBoard.

Speaks the line protocol of ``tof_lamp_protocol`` (documented in firmware/qtpy_tof_lamp/README.md).
Bad input never escapes as anything but a DriverError: malformed, partial, stale and unsolicited
lines are counted (``counters``) and skipped; a disconnect is counted and reported, and the next call
reopens the port. Opening (and every reopening) greets the board and switches the lamps off.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import serial

from prospect_flow.drivers._common import Device, requires_open
from prospect_flow.drivers.protocols import ToFReading
from prospect_flow.drivers.tof_lamp_protocol import (
    BOARD_NAME,
    N_SENSORS,
    PROTOCOL_VERSION,
    Ack,
    BoardError,
    BoardLine,
    Hello,
    LineError,
    LineFault,
    Ranges,
    command,
    parse_line,
)
from prospect_flow.errors import ConfigError, DriverError
from prospect_flow.runtime.config import Bound, check_bounds

__all__ = ["BoardCounters", "BoardReportedError", "QtPyConfig", "QtPyToFLampBoard", "ToFBoardTimeout"]

log = logging.getLogger(__name__)

MISSING_STATUS = 255  # VL53L4CDStatus.OTHER_ERROR, given to a sensor the board does not see


class ToFBoardTimeout(DriverError):
    """The board did not answer a command in time."""


class BoardReportedError(DriverError):
    """The board answered a command with an ERR line."""


_QTPY_BOUNDS = {
    "baudrate": Bound(hi=12_000_000),
    "timeout_s": Bound(hi=60.0),
    "ack_timeout_s": Bound(hi=60.0),
    "hello_timeout_s": Bound(hi=60.0),
    "max_line_bytes": Bound(hi=65_536, why="the board's longest line is ~100 bytes"),
}


@dataclass(frozen=True, slots=True)
class QtPyConfig:
    """Serial settings (USB CDC ignores the baud rate, a UART bridge does not) and timeouts in seconds
    (a rig's ``[tof_lamp.qtpy]``). Errors name the field; a rig prefixes its section."""

    port: str = "/dev/ttyACM0"
    baudrate: int = 115200
    timeout_s: float = 0.5  # for a RANGE answer: three VL53L4CD at a 50 ms timing budget take ~0.15 s
    ack_timeout_s: float = 0.25  # for a LAMPS ON/OFF acknowledgement
    hello_timeout_s: float = 2.0  # for the HELLO greeting when the port opens
    max_line_bytes: int = 256  # a longer line is cut and counted as overlong

    def __post_init__(self) -> None:
        for name in ("baudrate", "timeout_s", "ack_timeout_s", "hello_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)}")
        if self.max_line_bytes < 64:
            raise ConfigError(f"max_line_bytes: must be at least 64, got {self.max_line_bytes}")
        check_bounds(self, _QTPY_BOUNDS)


@dataclass(frozen=True, slots=True)
class BoardCounters:
    """What happened on the link since the driver was made (a snapshot)."""

    lines: int = 0  # board lines received
    readings: int = 0
    malformed: int = 0  # not ascii, no or bad checksum, unknown fields
    bad_checksum: int = 0  # (also counted in malformed)
    partial: int = 0  # a line cut off without its newline
    overlong: int = 0
    stale: int = 0  # a reply to an earlier command
    missing_sensor: int = 0  # sensor readings the board reported as missing
    board_errors: int = 0  # ERR lines
    board_restarts: int = 0  # unsolicited HELLO
    sequence_gaps: int = 0
    timeouts: int = 0
    disconnects: int = 0
    reconnects: int = 0


L = TypeVar("L", Hello, Ranges, Ack)


_KEYWORDS = (b"HELLO", b"RANGE", b"ACK", b"ERR")


def _salvage(raw: bytes) -> BoardLine | None:
    """The complete line at the end of a partial one glued to it (a board reset mid-line), if any."""
    start = max(raw.rfind(k) for k in _KEYWORDS)
    if start <= 0:
        return None
    try:
        return parse_line(raw[start:])
    except LineError:
        return None


class QtPyToFLampBoard(Device):
    """Three VL53L4CD ranges and the lamp MOSFET of the QtPy board; a context manager."""

    def __init__(
        self,
        config: QtPyConfig,
        *,
        clock: Callable[[], int] = time.time_ns,
        serial_factory: Callable[..., serial.Serial] = serial.Serial,
    ) -> None:
        self.config = config
        self._name = f"ToF/lamp board {config.port}"
        self._clock = clock
        self._serial_factory = serial_factory
        self._lock = threading.RLock()
        self._counts = BoardCounters()
        self._ser: serial.Serial | None = None
        self._rx = bytearray()
        self._tag = 0
        self._last_seq: int | None = None
        self._lamps_on = False
        self._hello: Hello | None = None
        self._warned_missing: tuple[bool, ...] = (False,) * N_SENSORS
        self._closed = False
        try:
            self._connect(first=True)
        except BaseException:
            self._release()
            self._closed = True
            raise

    # --- public API ------------------------------------------------------------------------------------

    @property
    def counters(self) -> BoardCounters:
        return self._counts

    @property
    def firmware(self) -> Hello | None:
        """The board's last HELLO (name, protocol, firmware version, sensors present)."""
        return self._hello

    @property
    def lamps_on(self) -> bool:
        """The lamp state the board last reported (ACK, RANGE or HELLO line)."""
        return self._lamps_on

    @requires_open
    def read_ranges(self) -> ToFReading:
        """One reading of the three sensors; missing sensors read NaN with status 255."""
        with self._lock:
            r = self._request("RANGE", Ranges, self.config.timeout_s)
            stamp = self._clock()
            self._count(readings=1)
            if self._last_seq is not None and r.seq != self._last_seq + 1:
                self._count(sequence_gaps=1)
                log.warning("%s: sequence jumped from %d to %d", self._name, self._last_seq, r.seq)
            self._last_seq = r.seq
            missing = tuple(d is None for d in r.distance_mm)
            if any(missing):
                self._count(missing_sensor=sum(missing))
                if missing != self._warned_missing:
                    gone = [i + 1 for i, m in enumerate(missing) if m]
                    log.warning("%s: ToF sensor(s) %s missing: check the multiplexer cabling", self._name, gone)
            self._warned_missing = missing
            distance = np.array([np.nan if d is None else d / 1000.0 for d in r.distance_mm], dtype=np.float64)
            status = np.array([MISSING_STATUS if s is None else s for s in r.status], dtype=np.int64)
            return ToFReading(distance, status, r.seq, r.lamps_on, stamp)

    @requires_open
    def set_lamps(self, on: bool) -> None:
        """Switch the lamps and wait for the board's acknowledgement (ToFBoardTimeout if none)."""
        with self._lock:
            self._set_lamps(bool(on))

    def close(self) -> None:
        """Lamps off (acknowledged), then release the port; raises if the lamps could not be confirmed off."""
        if self._closed:
            return
        with self._lock:
            try:
                self._set_lamps(False)
            except DriverError as e:
                raise DriverError(
                    f"{self._name}: could not confirm the lamps off on close ({e}); switch the lamp supply off"
                ) from e
            finally:
                self._release()
                self._closed = True

    # --- connection ------------------------------------------------------------------------------------

    def _connect(self, *, first: bool) -> None:
        c = self.config
        try:
            self._ser = self._serial_factory(c.port, c.baudrate, timeout=0.05, write_timeout=c.ack_timeout_s)
        except (serial.SerialException, OSError, ValueError) as e:
            raise DriverError(f"cannot open the ToF/lamp board at {c.port}: {e}; check the USB cable and port") from e
        self._rx.clear()
        try:
            self._greet(first)
        except BaseException:
            self._release()
            raise

    def _greet(self, first: bool) -> None:
        c = self.config
        hello = self._request("HELLO", Hello, c.hello_timeout_s, connecting=True)
        if hello.proto != PROTOCOL_VERSION or hello.name != BOARD_NAME:
            raise DriverError(
                f"{c.port} is {hello.name} speaking protocol {hello.proto}; this driver speaks {BOARD_NAME} "
                f"protocol {PROTOCOL_VERSION}: flash firmware/qtpy_tof_lamp/code.py"
            )
        if len(hello.sensors_present) != N_SENSORS:
            raise DriverError(f"board reports {len(hello.sensors_present)} sensors, expected {N_SENSORS}")
        self._hello = hello
        self._last_seq = None
        if not all(hello.sensors_present):
            gone = [i + 1 for i, p in enumerate(hello.sensors_present) if not p]
            log.warning("%s: board sees no ToF sensor %s", self._name, gone)
        if not first:
            self._count(reconnects=1)
        self._set_lamps(False)  # a known, safe state after every (re)connect

    def _release(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError) as e:
                log.debug("%s: close failed: %s", self._name, e)

    def _lost(self, e: Exception, what: str) -> DriverError:
        self._release()
        self._count(disconnects=1)
        return DriverError(f"{self._name} disconnected during {what} ({e}); it is reopened on the next call")

    # --- requests --------------------------------------------------------------------------------------

    def _set_lamps(self, on: bool) -> None:
        words = "LAMPS ON" if on else "LAMPS OFF"
        ack = self._request(words, Ack, self.config.ack_timeout_s)
        if ack.lamps_on != on:
            raise DriverError(f"{self._name}: board acknowledged {words} with lamps={'on' if ack.lamps_on else 'off'}")

    def _count(self, **deltas: int) -> None:
        c = self._counts
        self._counts = dataclasses.replace(c, **{k: getattr(c, k) + v for k, v in deltas.items()})

    def _request(self, words: str, want: type[L], timeout: float, *, connecting: bool = False) -> L:
        if self._ser is None:
            self._connect(first=False)  # reopen after a disconnect
        ser = self._ser
        assert ser is not None
        self._tag = self._tag % 99_999 + 1
        tag = str(self._tag)
        try:
            self._drain(ser)
            ser.write(command(words, tag))
            ser.flush()
        except (serial.SerialException, OSError) as e:
            raise self._lost(e, words) from e
        deadline = time.monotonic() + timeout
        while True:
            try:
                raw = self._read_line(ser, deadline)
            except (serial.SerialException, OSError) as e:
                raise self._lost(e, words) from e
            if raw is None:
                self._count(timeouts=1)
                partial = f"; dropped a partial line {bytes(self._rx[:40])!r}" if self._rx else ""
                if self._rx:
                    self._count(partial=1)
                    self._rx.clear()
                raise ToFBoardTimeout(
                    f"{self._name}: no answer to {words} within {timeout:g} s{partial}; "
                    "check that the firmware runs (its LED) and the USB cable"
                )
            line = self._parse(raw)
            if line is None:
                continue
            if isinstance(line, BoardError) and line.tag == tag:
                self._count(board_errors=1)
                raise BoardReportedError(f"{self._name}: board refused {words}: {line.code}: {line.message}")
            if isinstance(line, want) and line.tag == tag:
                return line
            self._unsolicited(line, connecting)

    def _drain(self, ser: serial.Serial) -> None:
        """Handle whatever arrived since the last request (late replies, a boot HELLO, garbage)."""
        pending = ser.read(ser.in_waiting) if ser.in_waiting else b""
        self._rx += pending
        while b"\n" in self._rx:
            raw, _, rest = bytes(self._rx).partition(b"\n")
            self._rx[:] = rest
            line = self._parse(raw)
            if line is not None:
                self._unsolicited(line, False)
        if self._rx:
            # Bytes without a newline before a new command: a line the board never finished.
            if len(self._rx) > self.config.max_line_bytes:
                self._count(overlong=1)
            else:
                self._count(partial=1)
            log.warning("%s: dropped an unfinished line %r (%d B)", self._name, bytes(self._rx[:40]), len(self._rx))
            self._rx.clear()

    def _read_line(self, ser: serial.Serial, deadline: float) -> bytes | None:
        limit = self.config.max_line_bytes
        trimmed = False
        while b"\n" not in self._rx:
            if len(self._rx) > limit:
                # Junk without a newline: keep only a line's worth of tail, where a real line may start.
                del self._rx[:-limit]
                trimmed = True
            if time.monotonic() > deadline:
                if trimmed:
                    self._count(overlong=1)
                return None
            chunk = ser.read(max(1, ser.in_waiting))
            if not chunk and not ser.is_open:
                raise serial.SerialException("port closed")
            self._rx += chunk
        raw, _, rest = bytes(self._rx).partition(b"\n")
        self._rx[:] = rest
        if trimmed or len(raw) > limit:
            self._count(overlong=1)
            log.warning("%s: cut a line longer than %d bytes", self._name, limit)
            raw = raw[-limit:]
        return raw

    def _parse(self, raw: bytes) -> BoardLine | None:
        if not raw.strip():
            return None
        self._count(lines=1)
        try:
            line = parse_line(raw)
        except LineError as e:
            line = _salvage(raw)
            if line is None:
                self._count(malformed=1, bad_checksum=int(e.fault is LineFault.BAD_CHECKSUM))
                log.warning("%s: skipped a line: %s", self._name, e)
                return None
            self._count(partial=1)
            log.warning("%s: a partial line ran into the next one: %r", self._name, raw[:80])
        if isinstance(line, Hello | Ranges | Ack):
            self._lamps_on = line.lamps_on
        return line

    def _unsolicited(self, line: BoardLine, connecting: bool) -> None:
        if isinstance(line, Hello) and line.tag is None:
            if not connecting:
                self._count(board_restarts=1)
                self._last_seq = None
                log.warning("%s: the board restarted (lamps are off after a restart)", self._name)
            return
        if isinstance(line, BoardError):
            self._count(board_errors=1)
            log.warning("%s: board error %s: %s", self._name, line.code, line.message)
            return
        self._count(stale=1)
        log.debug("%s: skipped a stale reply %s", self._name, line)
