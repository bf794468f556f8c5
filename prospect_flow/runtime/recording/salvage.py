"""Bounded MCAP record reading: the layer under RecordingReader, `info` and `recover`.

Nothing a file says is trusted to size an allocation. A record's length must fit in what is left of
its file, section or chunk; length prefixes of strings, maps and byte fields must fit in their
record; a chunk is inflated as a stream capped at the size its header claims, and that claim must be
under `ReadLimits.max_chunk_bytes`; records loaded outside chunks are capped by
`ReadLimits.max_record_bytes`. What breaks a bound is a `ValueError` (`LimitExceeded` for a limit),
which the readers turn into one line.

`salvage` reads a file record by record without trusting its summary: the engine of `recover`, and
of `info` on a file that has no footer. A truncated tail or a corrupt chunk is skipped and reported;
every complete, intact chunk is kept.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)

from prospect_flow.errors import RecordingError

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEAD = 9  # opcode u8 + length u64
FOOTER_RECORD = RECORD_HEAD + 20
MiB = 1 << 20


@dataclass(frozen=True, slots=True)
class ReadLimits:
    """What one file may make a reader allocate, in bytes; a file over a limit is refused in one line.

    The defaults hold the recorder's own files (4 MiB chunks, a single message of a few hundred MB in
    a chunk of its own) with room to spare, and bound the memory `check`, `replay`, `view` and `info`
    use on a crafted file to about one chunk."""

    max_chunk_bytes: int = 512 * MiB  # one chunk, inflated (and so any message inside it)
    max_record_bytes: int = 512 * MiB  # one record loaded outside a chunk (message, schema, metadata)
    max_summary_bytes: int = 64 * MiB  # the summary section (indexes, statistics, repeated channels)

    def __post_init__(self) -> None:
        for name in ("max_chunk_bytes", "max_record_bytes", "max_summary_bytes"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ReadLimits.{name} must be positive")


DEFAULT_LIMITS = ReadLimits()


class LimitExceeded(ValueError):
    """A size a file claims is over a ReadLimits bound (not necessarily corruption)."""


_U64 = struct.Struct("<Q")
_HEAD = struct.Struct("<BQ")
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


@dataclass(frozen=True, slots=True)
class AttachmentRec:
    """An attachment's header (its data is never loaded to list it)."""

    name: str
    media_type: str
    log_time: int
    create_time: int
    size_bytes: int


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

    def skip(self, n: int) -> None:
        if n < 0 or self.p + n > self.end:
            raise ValueError("record overruns its bounds")
        self.p += n

    def u8(self) -> int:
        return self.take(1)[0]

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return _U64.unpack(self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def _map_end(self) -> int:
        n = self.u32()
        end = self.p + n
        if end > self.end:
            raise ValueError("map overruns its record")
        return end

    def str_map(self) -> dict[str, str]:
        end = self._map_end()
        out = {}
        while self.p < end:
            k = self.string()
            out[k] = self.string()
        if self.p != end:
            raise ValueError("map entry overruns its map")
        return out

    def u16_u64_map(self) -> dict[int, int]:
        end = self._map_end()
        out = {}
        while self.p < end:
            k = self.u16()
            out[k] = self.u64()
        if self.p != end:
            raise ValueError("map entry overruns its map")
        return out


def parse_record(op: int, body: _Buf, length: int):
    """The record `op` whose body `body` holds (`length` bytes; extra bytes at its end are ignored, as
    the spec asks), or None for a record type the readers do not use."""
    if op == Opcode.MESSAGE:
        if length < _MSG_HEAD.size:
            raise ValueError("message record too short")
        cid, seq, log, pub = _MSG_HEAD.unpack(body.take(_MSG_HEAD.size))
        return MessageRec(cid, seq, log, pub, body.take(length - _MSG_HEAD.size))
    if op == Opcode.SCHEMA:
        sid = body.u16()
        name, enc = body.string(), body.string()
        return SchemaRec(sid, name, enc, body.take(body.u32()))
    if op == Opcode.CHANNEL:
        cid, sid = body.u16(), body.u16()
        topic, enc = body.string(), body.string()
        return ChannelRec(cid, sid, topic, enc, body.str_map())
    if op == Opcode.METADATA:
        return MetadataRec(body.string(), body.str_map())
    if op == Opcode.ATTACHMENT:
        log, create = body.u64(), body.u64()
        name, media = body.string(), body.string()
        size = body.u64()
        body.skip(size)
        return AttachmentRec(name, media, log, create, size)
    if op == Opcode.HEADER:
        return Header(profile=body.string(), library=body.string())
    if op == Opcode.FOOTER:
        return Footer(summary_start=body.u64(), summary_offset_start=body.u64(), summary_crc=body.u32())
    if op == Opcode.DATA_END:
        return DataEnd(data_section_crc=body.u32())
    if op == Opcode.STATISTICS:
        return Statistics(
            message_count=body.u64(), schema_count=body.u16(), channel_count=body.u32(),
            attachment_count=body.u32(), metadata_count=body.u32(), chunk_count=body.u32(),
            message_start_time=body.u64(), message_end_time=body.u64(), channel_message_counts=body.u16_u64_map(),
        )
    if op == Opcode.CHUNK_INDEX:
        return ChunkIndex(
            message_start_time=body.u64(), message_end_time=body.u64(), chunk_start_offset=body.u64(),
            chunk_length=body.u64(), message_index_offsets=body.u16_u64_map(), message_index_length=body.u64(),
            compression=body.string(), compressed_size=body.u64(), uncompressed_size=body.u64(),
        )
    if op == Opcode.METADATA_INDEX:
        return MetadataIndex(offset=body.u64(), length=body.u64(), name=body.string())
    if op == Opcode.ATTACHMENT_INDEX:
        return AttachmentIndex(offset=body.u64(), length=body.u64(), log_time=body.u64(), create_time=body.u64(),
                               data_size=body.u64(), name=body.string(), media_type=body.string())
    if op == Opcode.SUMMARY_OFFSET:
        return SummaryOffset(group_opcode=body.u8(), group_start=body.u64(), group_length=body.u64())
    return None


def records_in(buf, start: int, end: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of each record in buf[start:end]; a record overrunning `end` is a
    ValueError."""
    p = start
    while p < end:
        if p + RECORD_HEAD > end:
            raise ValueError(f"record header at offset {p} overruns its section")
        op, n = _HEAD.unpack_from(buf, p)
        body_end = p + RECORD_HEAD + n
        if body_end > end:
            raise ValueError(f"record at offset {p} claims {n} bytes, past the end of its section")
        yield op, p + RECORD_HEAD, body_end
        p = body_end


def decompress(compression: str, data, size: int) -> bytes | bytearray:
    """`data` inflated to exactly `size` bytes, as a capped stream: output past `size` is never made."""
    if compression == "":
        if len(data) != size:
            raise ValueError(f"uncompressed chunk holds {len(data)} bytes, its header says {size}")
        return bytes(data)
    out = bytearray(size)
    if compression == "zstd":
        view, n = memoryview(out), 0
        with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as reader:
            while n < size:
                k = reader.readinto(view[n:])
                if not k:
                    break
                n += k
            more = reader.read(1)
    elif compression == "lz4":
        import lz4.frame

        d = lz4.frame.LZ4FrameDecompressor()
        got = d.decompress(data, max_length=size)
        n = len(got)
        out[:n] = got
        more = b"" if d.needs_input else d.decompress(b"", max_length=1)
    else:
        raise ValueError(f"unknown chunk compression {compression!r}")
    if n < size:
        raise ValueError(f"chunk inflates to {n} bytes, its header says {size}")
    if more:
        raise ValueError(f"chunk inflates past the {size} bytes its header says")
    return out


def chunk_header(body: _Buf, limits: ReadLimits) -> tuple[int, int, int, int, str, int]:
    """(start, end, uncompressed size, crc, compression, compressed size) of a chunk, checked against
    `limits`; `body` is left at the compressed data."""
    start, end, usize, crc = _CHUNK_HEAD.unpack(body.take(_CHUNK_HEAD.size))
    compression = body.string()
    csize = body.u64()
    if usize > limits.max_chunk_bytes:
        raise LimitExceeded(f"a chunk claims {usize} bytes uncompressed, over the {limits.max_chunk_bytes}-byte "
                            "limit (ReadLimits.max_chunk_bytes)")
    if csize > body.end - body.p:
        raise ValueError(f"chunk data ({csize} bytes) overruns its record")
    return start, end, usize, crc, compression, csize


def inflate_chunk(body: _Buf, limits: ReadLimits) -> tuple[int, int, bytes | bytearray]:
    """(start, end, the chunk's records as bytes), checked: sizes, inflation cap, CRC."""
    start, end, usize, crc, compression, csize = chunk_header(body, limits)
    data = memoryview(body.b)[body.p:body.p + csize]
    try:
        raw = decompress(compression, data, usize)
    except zstandard.ZstdError as e:
        raise ValueError(f"chunk does not inflate ({e})") from None
    except RuntimeError as e:  # lz4
        raise ValueError(f"chunk does not inflate ({e})") from None
    finally:
        data.release()
    if crc and zlib.crc32(raw) != crc:
        raise ValueError("chunk CRC mismatch")
    return start, end, raw


def chunk_records(raw) -> list:
    """SchemaRec, ChannelRec and MessageRec inside an inflated chunk, in order."""
    out = []
    for op, b, e in records_in(raw, 0, len(raw)):
        if op in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(parse_record(op, _Buf(raw, b, e), e - b))
    return out


_DAMAGE = (ValueError, UnicodeDecodeError, struct.error)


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


def _chunk_records(body: _Buf, report: SalvageReport, limits: ReadLimits):
    start = end = 0
    if body.end - body.p >= _CHUNK_HEAD.size:
        start, end = _CHUNK_HEAD.unpack_from(body.b, body.p)[:2]
    try:
        records = chunk_records(inflate_chunk(body, limits)[2])
    except _DAMAGE as e:
        report.chunks_bad += 1
        report.lost_ranges_ns.append((start, end))
        report.problems.append(f"corrupt chunk ({e})")
        return []
    report.chunks_ok += 1
    return records


def salvage(path: str | Path, report: SalvageReport | None = None, *,
            limits: ReadLimits = DEFAULT_LIMITS) -> Iterator[object]:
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
            yield from _walk(buf, len(MAGIC), size, report, limits)


def _walk(buf, pos: int, size: int, report: SalvageReport, limits: ReadLimits):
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
            nxt = _resync(buf, pos + 1, size, limits)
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
                records = _chunk_records(body, report, limits)
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.METADATA):
                if length > limits.max_record_bytes:
                    raise LimitExceeded(f"record of {length} bytes, over ReadLimits.max_record_bytes")
                records = [parse_record(op, body, length)]
            else:
                records = []
        except _DAMAGE as e:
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


def _resync(buf, pos: int, size: int, limits: ReadLimits) -> int | None:
    """The offset of the next record that parses as an intact chunk, or None."""
    while True:
        pos = buf.find(bytes([Opcode.CHUNK]), pos, size)
        if pos < 0 or pos + 9 + _CHUNK_HEAD.size > size:
            return None
        length = _U64.unpack_from(buf, pos + 1)[0]
        if pos + 9 + length <= size:
            probe = SalvageReport(Path("-"))
            if _chunk_records(_Buf(buf, pos + 9, pos + 9 + length), probe, limits) and probe.chunks_ok:
                return pos
        pos += 1
