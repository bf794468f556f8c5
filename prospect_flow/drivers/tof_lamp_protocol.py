"""The line protocol between the host and the QtPy ToF + lamp board (firmware/qtpy_tof_lamp).

ASCII lines ending in ``\\n``. The host sends plain commands, each with an optional tag the board
echoes in its reply so a late answer is never taken for the current one::

    HELLO <tag>        ->  HELLO tag=<tag> name=prospect-tof-lamp proto=1 fw=1.0.0 sensors=1,1,1 lamps=off*HH
    RANGE <tag>        ->  RANGE tag=<tag> seq=<n> mm=<d1>,<d2>,<d3> status=<s1>,<s2>,<s3> lamps=off*HH
    LAMPS ON <tag>     ->  ACK tag=<tag> lamps=on*HH          (after the MOSFET pin is high)
    LAMPS OFF <tag>    ->  ACK tag=<tag> lamps=off*HH
    anything else      ->  ERR tag=<tag> code=<word> msg=<free text>*HH

Every board line ends in ``*HH``: the XOR of all bytes before ``*``, two upper-case hex digits.
A sensor that is not there (no answer on its multiplexer channel) reads ``-`` in mm and status.
``lamps=on`` means the lamps are lit; there is no inverted logic anywhere. The board greets with an
untagged HELLO when it boots. This module is the host side's codec; the firmware has its own copy.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

PROTOCOL_VERSION = 1
BOARD_NAME = "prospect-tof-lamp"
N_SENSORS = 3
MISSING = "-"


class LineFault(enum.Enum):
    """Why a board line was rejected."""

    NOT_ASCII = "not ascii"
    NO_CHECKSUM = "no checksum"
    BAD_CHECKSUM = "bad checksum"
    MALFORMED = "malformed"


class LineError(ValueError):
    """A board line that does not follow the protocol; ``fault`` says how."""

    def __init__(self, fault: LineFault, line: bytes | str, detail: str = "") -> None:
        shown = line if isinstance(line, str) else line.decode("ascii", "backslashreplace")
        super().__init__(f"{fault.value}: {shown[:80]!r}" + (f" ({detail})" if detail else ""))
        self.fault = fault


def checksum(payload: str) -> str:
    """XOR of the payload's bytes as two upper-case hex digits."""
    x = 0
    for b in payload.encode("ascii"):
        x ^= b
    return f"{x:02X}"


def frame(payload: str) -> bytes:
    """A board line: payload, ``*``, checksum, newline."""
    return f"{payload}*{checksum(payload)}\n".encode("ascii")


def _onoff(on: bool) -> str:
    return "on" if on else "off"


@dataclass(frozen=True, slots=True)
class Hello:
    tag: str | None
    name: str
    proto: int
    firmware: str
    sensors_present: tuple[bool, ...]
    lamps_on: bool

    def payload(self) -> str:
        sensors = ",".join("1" if p else "0" for p in self.sensors_present)
        return (
            f"HELLO{_tag(self.tag)} name={self.name} proto={self.proto} fw={self.firmware} "
            f"sensors={sensors} lamps={_onoff(self.lamps_on)}"
        )


@dataclass(frozen=True, slots=True)
class Ranges:
    tag: str | None
    seq: int
    distance_mm: tuple[int | None, ...]  # None: sensor missing
    status: tuple[int | None, ...]
    lamps_on: bool

    def payload(self) -> str:
        mm = ",".join(MISSING if d is None else str(d) for d in self.distance_mm)
        st = ",".join(MISSING if s is None else str(s) for s in self.status)
        return f"RANGE{_tag(self.tag)} seq={self.seq} mm={mm} status={st} lamps={_onoff(self.lamps_on)}"


@dataclass(frozen=True, slots=True)
class Ack:
    tag: str | None
    lamps_on: bool

    def payload(self) -> str:
        return f"ACK{_tag(self.tag)} lamps={_onoff(self.lamps_on)}"


@dataclass(frozen=True, slots=True)
class BoardError:
    tag: str | None
    code: str
    message: str

    def payload(self) -> str:
        return f"ERR{_tag(self.tag)} code={self.code} msg={self.message}"


BoardLine = Hello | Ranges | Ack | BoardError


def _tag(tag: str | None) -> str:
    return "" if tag is None else f" tag={tag}"


def _fields(line: str, words: list[str], required: tuple[str, ...]) -> dict[str, str]:
    fields = {}
    for w in words:
        key, sep, value = w.partition("=")
        if not sep or not key or key in fields:
            raise LineError(LineFault.MALFORMED, line, f"bad field {w!r}")
        fields[key] = value
    missing = [k for k in required if k not in fields]
    if missing:
        raise LineError(LineFault.MALFORMED, line, f"missing {', '.join(missing)}")
    return fields


def _int(line: str, value: str, what: str, lo: int = 0, hi: int = 2**32 - 1) -> int:
    if not value.isdigit() or not lo <= int(value) <= hi:
        raise LineError(LineFault.MALFORMED, line, f"{what} {value!r}")
    return int(value)


def _bool(line: str, value: str) -> bool:
    if value not in ("on", "off"):
        raise LineError(LineFault.MALFORMED, line, f"lamps must be on or off, got {value!r}")
    return value == "on"


def _triple(line: str, value: str, what: str, hi: int) -> tuple[int | None, ...]:
    parts = value.split(",")
    if len(parts) != N_SENSORS:
        raise LineError(LineFault.MALFORMED, line, f"{what} needs {N_SENSORS} values")
    return tuple(None if p == MISSING else _int(line, p, what, 0, hi) for p in parts)


def parse_line(raw: bytes) -> BoardLine:
    """Decode one board line (without or with its newline); raises LineError."""
    try:
        line = raw.decode("ascii").rstrip("\r\n")
    except UnicodeDecodeError as e:
        raise LineError(LineFault.NOT_ASCII, raw) from e
    payload, star, cs = line.rpartition("*")
    if not star:
        raise LineError(LineFault.NO_CHECKSUM, line)
    if cs != checksum(payload):
        raise LineError(LineFault.BAD_CHECKSUM, line, f"expected {checksum(payload)}")
    if payload.startswith("ERR"):
        head, sep, message = payload.partition(" msg=")
        words = head.split(" ")
        f = _fields(line, words[1:], ("code",))
        return BoardError(f.get("tag"), f["code"], message if sep else "")
    words = payload.split(" ")
    kind = words[0]
    if kind == "RANGE":
        f = _fields(line, words[1:], ("seq", "mm", "status", "lamps"))
        mm = _triple(line, f["mm"], "mm", 65535)
        status = _triple(line, f["status"], "status", 255)
        if [d is None for d in mm] != [s is None for s in status]:
            raise LineError(LineFault.MALFORMED, line, "mm and status disagree on missing sensors")
        return Ranges(f.get("tag"), _int(line, f["seq"], "seq"), mm, status, _bool(line, f["lamps"]))
    if kind == "ACK":
        f = _fields(line, words[1:], ("lamps",))
        return Ack(f.get("tag"), _bool(line, f["lamps"]))
    if kind == "HELLO":
        f = _fields(line, words[1:], ("name", "proto", "fw", "sensors", "lamps"))
        flags = f["sensors"].split(",")
        if not flags or any(s not in ("0", "1") for s in flags):
            raise LineError(LineFault.MALFORMED, line, f"sensors {f['sensors']!r}")
        proto = _int(line, f["proto"], "proto")
        return Hello(f.get("tag"), f["name"], proto, f["fw"], tuple(s == "1" for s in flags), _bool(line, f["lamps"]))
    raise LineError(LineFault.MALFORMED, line, f"unknown line kind {kind!r}")


def command(words: str, tag: str | None) -> bytes:
    """A host command line, e.g. ``command("LAMPS ON", "7") == b"LAMPS ON 7\\n"``."""
    return (words + ("" if tag is None else f" {tag}") + "\n").encode("ascii")
