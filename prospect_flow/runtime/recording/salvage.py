"""Read an MCAP file record by record without trusting its summary: the engine of `recover`, and of
`info` on a file that has no footer. A truncated tail or a corrupt chunk is skipped and reported;
every complete, intact chunk is kept."""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.opcode import Opcode

from prospect_flow.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_UNCOMPRESSED = 1 << 31  # refuse absurd sizes from bit flips instead of allocating them

_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_MSG_HEAD = struct.Struct("<HIQQ")  # channel, sequence, log time, publish time


@dataclass(frozen=True, slots=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class MessageRec:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass(frozen=True, slots=True)
class MetadataRec:
    name: str
    metadata: dict[str, str]


@dataclass
class SalvageReport:
    path: Path
    size: int = 0
    messages: int = 0
    chunks_ok: int = 0
    chunks_bad: int = 0
    orphan_messages: int = 0  # messages whose channel record was lost
    bytes_skipped: int = 0
    has_footer: bool = False
    truncated: bool = False
    lost_ranges_ns: list[tuple[int, int]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def clean(self) -> bool:
        return self.has_footer and not self.truncated and self.chunks_bad == 0 and self.bytes_skipped == 0

    def summary_line(self) -> str:
        parts = [f"{self.messages} messages in {self.chunks_ok} intact chunks"]
        if self.chunks_bad:
            parts.append(f"{self.chunks_bad} corrupt chunk(s) skipped")
        if self.bytes_skipped:
            parts.append(f"{self.bytes_skipped} bytes unreadable")
        if self.truncated:
            parts.append("file truncated (no footer)")
        if self.orphan_messages:
            parts.append(f"{self.orphan_messages} messages without a channel")
        lost = sum(max(0, b - a) for a, b in self.lost_ranges_ns)
        if self.lost_ranges_ns:
            parts.append(f"lost chunks span {lost / 1e9:.3f} s of log time")
        return "; ".join(parts)


class _Buf:
    """Bounded little-endian reads; any overrun is a ValueError the caller treats as corruption."""

    __slots__ = ("b", "p", "end")

    def __init__(self, b, p: int = 0, end: int | None = None) -> None:
        self.b, self.p, self.end = b, p, len(b) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.p + n > self.end:
            raise ValueError("record overruns its bounds")
        out = bytes(self.b[self.p:self.p + n])
        self.p += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def str_map(self) -> dict[str, str]:
        end = self.p + self.u32()
        if end > self.end:
            raise ValueError("map overruns its record")
        out = {}
        while self.p < end:
            k = self.string()
            out[k] = self.string()
        return out


def _parse(op: int, body: _Buf, length: int):
    if op == Opcode.SCHEMA:
        sid = body.u16()
        name, enc = body.string(), body.string()
        return SchemaRec(sid, name, enc, body.take(body.u32()))
    if op == Opcode.CHANNEL:
        cid, sid = body.u16(), body.u16()
        topic, enc = body.string(), body.string()
        return ChannelRec(cid, sid, topic, enc, body.str_map())
    if op == Opcode.MESSAGE:
        if length < _MSG_HEAD.size:
            raise ValueError("message record too short")
        cid, seq, log, pub = _MSG_HEAD.unpack(body.take(_MSG_HEAD.size))
        return MessageRec(cid, seq, log, pub, body.take(length - _MSG_HEAD.size))
    if op == Opcode.METADATA:
        return MetadataRec(body.string(), body.str_map())
    return None


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unknown chunk compression {compression!r}")


def _chunk_records(body: _Buf, report: SalvageReport):
    start, end, usize, crc = _CHUNK_HEAD.unpack(body.take(_CHUNK_HEAD.size))
    try:
        compression = body.string()
        data = body.take(body.u64())
        if usize > MAX_CHUNK_UNCOMPRESSED:
            raise ValueError(f"chunk claims {usize} uncompressed bytes")
        raw = _decompress(compression, data, usize)
        if len(raw) != usize:
            raise ValueError(f"chunk decompressed to {len(raw)} bytes, header says {usize}")
        if crc and zlib.crc32(raw) != crc:
            raise ValueError("chunk CRC mismatch")
        records = []
        inner = _Buf(raw)
        while inner.p < inner.end:
            op = inner.take(1)[0]
            n = inner.u64()
            rec_end = inner.p + n
            if rec_end > inner.end:
                raise ValueError("record inside chunk overruns it")
            rec = _parse(op, _Buf(raw, inner.p, rec_end), n)
            inner.p = rec_end
            if rec is not None:
                records.append(rec)
    except (ValueError, UnicodeDecodeError, zstandard.ZstdError, struct.error) as e:
        report.chunks_bad += 1
        report.lost_ranges_ns.append((start, end))
        report.problems.append(f"corrupt chunk ({e})")
        return []
    report.chunks_ok += 1
    return records


def salvage(path: str | Path, report: SalvageReport | None = None) -> Iterator[object]:
    """Yield SchemaRec, ChannelRec, MessageRec and MetadataRec in file order, filling `report`."""
    path = Path(path)
    report = report if report is not None else SalvageReport(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise RecordingError(f"cannot open {path}: {e.strerror}") from e
    with f:
        size = path.stat().st_size
        report.size = size
        if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path} is not an MCAP file (bad magic)")
        if size == len(MAGIC):
            report.truncated = True
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            yield from _walk(buf, len(MAGIC), size, report)


def _walk(buf, pos: int, size: int, report: SalvageReport):
    channels: set[int] = set()
    while True:
        if pos == size:
            report.truncated = True
            return
        if pos + 9 > size:
            report.truncated = True
            report.bytes_skipped += size - pos
            return
        op = buf[pos]
        length = _U64.unpack_from(buf, pos + 1)[0]
        body_start, body_end = pos + 9, pos + 9 + length
        known = op in Opcode._value2member_map_
        if not known or body_end > size:
            if known and op == Opcode.CHUNK and size - body_start >= _CHUNK_HEAD.size:
                start, end = _CHUNK_HEAD.unpack_from(buf, body_start)[:2]
                if body_end > size and end >= start:
                    report.lost_ranges_ns.append((start, end))
            nxt = _resync(buf, pos + 1, size)
            if nxt is None:
                report.truncated = body_end > size or report.truncated
                report.bytes_skipped += size - pos
                if known and body_end > size:
                    report.truncated = True
                else:
                    report.problems.append(f"unreadable bytes from offset {pos}")
                return
            report.problems.append(f"skipped {nxt - pos} unreadable bytes at offset {pos}")
            report.bytes_skipped += nxt - pos
            pos = nxt
            continue
        body = _Buf(buf, body_start, body_end)
        if op == Opcode.FOOTER or op == Opcode.DATA_END:
            report.has_footer = True
            return
        try:
            if op == Opcode.CHUNK:
                records = _chunk_records(body, report)
            else:
                rec = _parse(op, body, length)
                records = [rec] if rec is not None else []
        except (ValueError, UnicodeDecodeError, struct.error) as e:
            report.problems.append(f"corrupt record at offset {pos} ({e})")
            report.bytes_skipped += length + 9
            records = []
        for rec in records:
            if isinstance(rec, ChannelRec):
                channels.add(rec.id)
            elif isinstance(rec, MessageRec):
                if rec.channel_id not in channels:
                    report.orphan_messages += 1
                    continue
                report.messages += 1
            yield rec
        pos = body_end


def _resync(buf, pos: int, size: int) -> int | None:
    """The offset of the next record that parses as an intact chunk, or None."""
    while True:
        pos = buf.find(bytes([Opcode.CHUNK]), pos, size)
        if pos < 0 or pos + 9 + _CHUNK_HEAD.size > size:
            return None
        length = _U64.unpack_from(buf, pos + 1)[0]
        if pos + 9 + length <= size:
            probe = SalvageReport(Path("-"))
            if _chunk_records(_Buf(buf, pos + 9, pos + 9 + length), probe) and probe.chunks_ok:
                return pos
        pos += 1
