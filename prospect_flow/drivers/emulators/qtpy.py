"""The QtPy ToF + lamp board (firmware/qtpy_tof_lamp) emulated on a pseudo-terminal.

Answers the line protocol of prospect_flow.drivers.tof_lamp_protocol like the firmware does: HELLO,
RANGE (three VL53L4CD behind the multiplexer), LAMPS ON/OFF with an acknowledgement, ERR for the
rest; lamps go off when the USB link drops or the board restarts. Faults are injected through methods.
"""

from __future__ import annotations

import os
from collections import deque

from prospect_flow.drivers.emulators.pty import PtyEmulator
from prospect_flow.drivers.tof_lamp_protocol import (
    BOARD_NAME,
    N_SENSORS,
    PROTOCOL_VERSION,
    Ack,
    BoardError,
    Hello,
    Ranges,
    checksum,
    frame,
)


class QtPyBoardEmulator(PtyEmulator):
    """The board's behaviour plus fault hooks; ``commands`` lists every line received, in order."""

    name = "qtpy-board"

    def __init__(
        self,
        *,
        distance_mm: tuple[int, int, int] = (30, 31, 29),
        firmware: str = "1.0.0",
        proto: int = PROTOCOL_VERSION,
        greet_on_boot: bool = True,
        link: str | os.PathLike[str] | None = None,
    ) -> None:
        self.distance_mm = list(distance_mm)
        self.status = [0] * N_SENSORS
        self.present = [True] * N_SENSORS
        self.firmware = firmware
        self.proto = proto
        self.lamps_on = False
        self.lamp_history: list[bool] = []
        self.seq = 0
        self.commands: list[str] = []
        self._rx = bytearray()
        self._stalled = False
        self._drop = 0
        self._truncate: int | None = None
        self._corrupt = 0
        self._before_reply: deque[bytes] = deque()
        super().__init__(link=link)
        if greet_on_boot:
            self._boot()

    # --- faults and scene -------------------------------------------------------------------------

    def set_ranges(self, distance_mm: tuple[int, int, int], status: tuple[int, int, int] = (0, 0, 0)) -> None:
        with self._cond:
            self.distance_mm, self.status = list(distance_mm), list(status)

    def set_sensor_present(self, index: int, present: bool) -> None:
        """A sensor that vanished from its multiplexer channel reads '-'."""
        with self._cond:
            self.present[index] = present

    def inject(self, raw: bytes) -> None:
        """Send raw bytes now (garbage, a partial line, a line with a bad checksum)."""
        self.write(raw)

    def inject_before_next_reply(self, raw: bytes) -> None:
        """Send raw bytes just before the next reply, i.e. while the host is waiting for it."""
        with self._cond:
            self._before_reply.append(raw)

    def stall(self, stalled: bool = True) -> None:
        """Stop answering (lines are still received and counted)."""
        with self._cond:
            self._stalled = stalled

    def drop_next(self, count: int = 1) -> None:
        """Ignore the next ``count`` commands (they still act: LAMPS ON switches, but no ACK)."""
        with self._cond:
            self._drop = count

    def truncate_next(self, n_bytes: int) -> None:
        """Cut the next reply after ``n_bytes`` (no newline): a partial line."""
        with self._cond:
            self._truncate = n_bytes

    def corrupt_next(self, count: int = 1) -> None:
        """The next ``count`` replies carry a wrong checksum."""
        with self._cond:
            self._corrupt = count

    def restart(self) -> None:
        """The board resets (brown-out, watchdog): lamps off, sequence from 0, an untagged HELLO."""
        with self._cond:
            self._boot()

    def disconnect(self) -> None:
        with self._cond:
            self._switch(False)  # the firmware turns the lamps off when the USB link drops
        super().disconnect()

    def on_reconnect(self) -> None:
        with self._cond:
            self._rx.clear()
            self._boot()

    # --- behaviour ---------------------------------------------------------------------------------

    def _boot(self) -> None:
        self._switch(False)
        self.seq = 0
        self.write(frame(self._hello(None).payload()))

    def _switch(self, on: bool) -> None:
        if on != self.lamps_on:
            self.lamp_history.append(on)
        self.lamps_on = on
        self.on_lamps(on)

    # --- physics hooks (subclasses: prospect_flow.sim.emulated) ------------------------------------

    def measure(self) -> tuple[list[int], list[int]]:
        """One RANGE: distance (mm) and status per sensor; here the values set by ``set_ranges``."""
        return self.distance_mm, self.status

    def on_lamps(self, on: bool) -> None:
        """The lamp MOSFET was switched (boot, command, USB link lost)."""

    def _hello(self, tag: str | None) -> Hello:
        return Hello(tag, BOARD_NAME, self.proto, self.firmware, tuple(self.present), self.lamps_on)

    def on_bytes(self, data: bytes) -> None:
        with self._cond:
            self._rx += data
            while b"\n" in self._rx:
                raw, _, rest = bytes(self._rx).partition(b"\n")
                self._rx[:] = rest
                line = raw.decode("ascii", "replace").strip()
                self.commands.append(line)
                reply = self._answer(line)
                if self._drop:
                    self._drop -= 1
                elif not self._stalled and reply is not None:
                    self._send(reply)
                self.mark_handled()

    def _answer(self, line: str) -> str | None:
        words = line.split()
        if not words:
            return None
        verb, args = words[0], words[1:]
        if verb == "LAMPS" and args and args[0] in ("ON", "OFF"):
            tag = args[1] if len(args) > 1 else None
            self._switch(args[0] == "ON")
            return Ack(tag, self.lamps_on).payload()
        tag = args[0] if args else None
        if verb == "HELLO":
            return self._hello(tag).payload()
        if verb == "RANGE":
            self.seq += 1
            distance_mm, status = self.measure()
            mm = tuple(d if p else None for d, p in zip(distance_mm, self.present, strict=True))
            st = tuple(s if p else None for s, p in zip(status, self.present, strict=True))
            return Ranges(tag, self.seq, mm, st, self.lamps_on).payload()
        return BoardError(tag, "unknown-command", f"not a command: {line[:40]}").payload()

    def _send(self, payload: str) -> None:
        while self._before_reply:
            self.write(self._before_reply.popleft())
        out = frame(payload)
        if self._corrupt:
            self._corrupt -= 1
            wrong = int(checksum(payload), 16) ^ 0x5A
            out = f"{payload}*{wrong:02X}\n".encode("ascii")
        if self._truncate is not None:
            out, self._truncate = out[: self._truncate], None
        self.write(out)
