"""Reading recordings: messages in file order as envelopes, metadata, attachments, node infos,
statistics, and whether each catalogued topic's channel carries the catalogue's type.

The reader follows the MCAP spec rather than one writer: a file is complete when it starts with the
magic and a Header and ends with a Footer and the magic, whatever optional records its writer chose.
The summary, when there is one, gives schemas, channels, statistics and the chunk, metadata and
attachment indexes; what it lacks (no summary, no repeated channels, no statistics, no indexes)
comes from a linear scan of the data section. Messages are always read in one pass over the data
section, in file order (the order the recorder wrote them), skipping chunks whose index shows no
wanted channel. Every read is bounded (salvage.ReadLimits); whatever breaks a bound or the format
is one RecordingError line.
"""

from __future__ import annotations

import os
import struct
import sys
import zlib
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from google.protobuf.message import DecodeError
from mcap.opcode import Opcode
from mcap.records import Channel, Schema, Statistics
from mcap.summary import Summary

from prospect_flow.errors import MessageError, RecordingError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics as topic_catalogue
from prospect_flow.runtime.bus.base import Envelope
from prospect_flow.runtime.recording.salvage import (
    DEFAULT_LIMITS,
    FOOTER_RECORD,
    MAGIC,
    RECORD_HEAD,
    AttachmentRec,
    ChannelRec,
    LimitExceeded,
    MessageRec,
    MetadataRec,
    ReadLimits,
    SchemaRec,
    _Buf,
    inflate_chunk,
    parse_record,
    records_in,
)
from prospect_flow.runtime.recording.writer import QUARANTINE_PREFIX

_DAMAGE = (ValueError, UnicodeDecodeError, struct.error)  # LimitExceeded is a ValueError
_HEAD = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_ATTACHMENT_HEAD = 16 + 4  # log time, create time, name length
_MAX_ATTACHMENT_HEAD = 1 << 20  # an attachment's name and media type, read to list it


@dataclass(frozen=True, slots=True)
class Recorded:
    """One message as stored: the envelope plus the recorder's log time."""

    envelope: Envelope
    log_time_ns: int

    @property
    def topic(self) -> str:
        return self.envelope.topic


def is_quarantine(topic: str) -> bool:
    return topic.startswith(QUARANTINE_PREFIX)


class RecordingReader:
    """Open an MCAP recording; a file without its footer is refused with a pointer to `recover`."""

    def __init__(self, path: str | Path, *, limits: ReadLimits = DEFAULT_LIMITS) -> None:
        self.path = Path(path)
        self.limits = limits
        self.skipped_node_infos = 0
        try:
            self._fd = os.open(self.path, os.O_RDONLY)
        except OSError as e:
            raise RecordingError(f"cannot open {self.path}: {e.strerror}") from e
        self._scanned = False
        self._stats: Statistics | None = None
        try:
            self._open()
        except _DAMAGE as e:
            self.close()
            raise self._error(e) from None
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    # -- the file's layout ------------------------------------------------------------------------
    def _error(self, e: Exception) -> RecordingError:
        if isinstance(e, LimitExceeded):
            return RecordingError(f"{self.path}: refused: {e}")
        return RecordingError(f"{self.path} is corrupt ({e}); salvage it with `prospect recover {self.path} OUT.mcap`")

    def _read(self, offset: int, n: int) -> bytes:
        data = os.pread(self._fd, n, offset)
        while len(data) < n:
            more = os.pread(self._fd, n - len(data), offset + len(data))
            if not more:
                raise ValueError(f"file ends inside the record at offset {offset}")
            data += more
        return data

    def _truncated(self, why: str) -> RecordingError:
        return RecordingError(f"{self.path} is truncated or corrupt ({why}); "
                              f"salvage it with `prospect recover {self.path} OUT.mcap`")

    def _open(self) -> None:
        size = os.fstat(self._fd).st_size
        self.size = size
        head = self._read(0, min(size, len(MAGIC) + RECORD_HEAD))
        if head[:len(MAGIC)] != MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP file (bad magic)")
        if len(head) < len(MAGIC) + RECORD_HEAD:
            raise self._truncated("it ends after the magic")
        op, n = _HEAD.unpack_from(head, len(MAGIC))
        self._data_start = len(MAGIC) + RECORD_HEAD + n
        if op != Opcode.HEADER:
            raise ValueError("the magic is not followed by a Header record")
        footer_pos = size - FOOTER_RECORD - len(MAGIC)
        if self._data_start > footer_pos:
            raise self._truncated("no footer")
        if n > self.limits.max_record_bytes:
            raise LimitExceeded(f"a Header of {n} bytes, over ReadLimits.max_record_bytes")
        self.header = parse_record(op, _Buf(self._read(len(MAGIC) + RECORD_HEAD, n)), n)
        tail = self._read(footer_pos, FOOTER_RECORD + len(MAGIC))
        op, n = _HEAD.unpack_from(tail)
        if tail[FOOTER_RECORD:] != MAGIC or op != Opcode.FOOTER or n != FOOTER_RECORD - RECORD_HEAD:
            raise self._truncated("no footer")
        self.footer = parse_record(op, _Buf(tail, RECORD_HEAD, FOOTER_RECORD), n)
        self.summary = Summary()
        start = self.footer.summary_start
        self._data_end = footer_pos
        if start:
            if not self._data_start <= start <= footer_pos:
                raise ValueError(f"the footer puts the summary at offset {start}, outside the file's sections")
            self._data_end = start
            self._read_summary(start, footer_pos, tail)
        self._chunk_channels = {c.chunk_start_offset: frozenset(c.message_index_offsets)
                                for c in self.summary.chunk_indexes if c.message_index_offsets}
        s = self.summary
        st = s.statistics
        if (not s.channels and (st is None or st.channel_count)) or (
                st is not None and st.channel_count > len(s.channels)) or self._schemaless_ids():
            self._scan()  # channels or schemas only in the data section (a writer that does not repeat them)
        missing = self._schemaless_ids()
        if missing:
            raise ValueError(f"channel(s) name schema(s) {sorted(missing)}, which no Schema record defines")

    def _schemaless_ids(self) -> set[int]:
        """Schema ids that channels name and no Schema record seen so far defines."""
        return {c.schema_id for c in self.summary.channels.values()
                if c.schema_id and c.schema_id not in self.summary.schemas}

    def _read_summary(self, start: int, end: int, tail: bytes) -> None:
        n = end - start
        if n > self.limits.max_summary_bytes:
            raise LimitExceeded(f"a summary of {n} bytes, over ReadLimits.max_summary_bytes "
                                f"({self.limits.max_summary_bytes})")
        blob = self._read(start, n)
        crc = self.footer.summary_crc
        if crc and zlib.crc32(tail[:FOOTER_RECORD - 4], zlib.crc32(blob)) != crc:
            raise ValueError("summary CRC mismatch")
        s = self.summary
        for op, b, e in records_in(blob, 0, n):
            rec = parse_record(op, _Buf(blob, b, e), e - b)
            if isinstance(rec, SchemaRec):
                self._add_schema(rec)
            elif isinstance(rec, ChannelRec):
                self._add_channel(rec)
            elif op == Opcode.STATISTICS:
                s.statistics = rec
            elif op == Opcode.CHUNK_INDEX:
                s.chunk_indexes.append(rec)
            elif op == Opcode.METADATA_INDEX:
                s.metadata_indexes.append(rec)
            elif op == Opcode.ATTACHMENT_INDEX:
                s.attachment_indexes.append(rec)

    def _add_schema(self, rec: SchemaRec) -> None:
        if rec.id and rec.id not in self.summary.schemas:
            self.summary.schemas[rec.id] = Schema(id=rec.id, name=rec.name, encoding=rec.encoding, data=rec.data)

    def _add_channel(self, rec: ChannelRec, *, checked: bool = False) -> bool:
        if rec.id in self.summary.channels:
            return False
        if checked and rec.schema_id and rec.schema_id not in self.summary.schemas:
            raise ValueError(f"channel {rec.id} ({rec.topic}) names schema {rec.schema_id}, which no Schema defines")
        self.summary.channels[rec.id] = Channel(id=rec.id, topic=rec.topic, message_encoding=rec.message_encoding,
                                                schema_id=rec.schema_id, metadata=dict(rec.metadata))
        return True

    def _walk(self, wanted: set[int] | None = None, *, chunks: bool = True) -> Iterator[object]:
        """The data section's records in file order: SchemaRec, ChannelRec, MessageRec (of `wanted`
        channels only, unless None), MetadataRec and AttachmentRec; `chunks=False` skips chunks."""
        pos, end, limits = self._data_start, self._data_end, self.limits
        while pos < end:
            if pos + RECORD_HEAD > end:
                raise ValueError(f"record header at offset {pos} overruns the data section")
            op, n = _HEAD.unpack(self._read(pos, RECORD_HEAD))
            body, body_end = pos + RECORD_HEAD, pos + RECORD_HEAD + n
            if body_end > end:
                raise ValueError(f"record at offset {pos} claims {n} bytes, past the data section's end")
            if op == Opcode.DATA_END:
                return
            if op == Opcode.CHUNK:
                if chunks and self._chunk_wanted(pos, wanted):
                    yield from self._chunk(pos, body, n, wanted)
            elif op in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                if n > limits.max_record_bytes:
                    raise LimitExceeded(f"record at offset {pos} of {n} bytes, over ReadLimits.max_record_bytes "
                                        f"({limits.max_record_bytes})")
                rec = parse_record(op, _Buf(self._read(body, n)), n)
                if not (op == Opcode.MESSAGE and wanted is not None and rec.channel_id not in wanted):
                    yield rec
            elif op == Opcode.ATTACHMENT:
                yield self._attachment_head(body, n)
            pos = body_end

    def _chunk_wanted(self, pos: int, wanted: set[int] | None) -> bool:
        if wanted is None:
            return True
        inside = self._chunk_channels.get(pos)
        return inside is None or not inside.isdisjoint(wanted)

    def _chunk(self, pos: int, body: int, n: int, wanted: set[int] | None) -> Iterator[object]:
        limits = self.limits
        if n > limits.max_chunk_bytes + (limits.max_chunk_bytes >> 6) + 4096:  # zstd never grows data by 1/64
            raise LimitExceeded(f"chunk at offset {pos} of {n} bytes, over ReadLimits.max_chunk_bytes "
                                f"({limits.max_chunk_bytes})")
        try:
            raw = inflate_chunk(_Buf(self._read(body, n)), limits)[2]
        except LimitExceeded as e:
            raise LimitExceeded(f"chunk at offset {pos}: {e}") from None
        except ValueError as e:
            raise ValueError(f"chunk at offset {pos}: {e}") from None
        view = memoryview(raw)
        for op, b, e in records_in(raw, 0, len(raw)):
            if op == Opcode.MESSAGE:
                if e - b < _MSG.size:
                    raise ValueError(f"message record too short in the chunk at offset {pos}")
                cid, seq, log, pub = _MSG.unpack_from(raw, b)
                if wanted is None or cid in wanted:
                    yield MessageRec(cid, seq, log, pub, bytes(view[b + _MSG.size:e]))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                yield parse_record(op, _Buf(raw, b, e), e - b)

    def _attachment_head(self, body: int, n: int) -> AttachmentRec:
        blob = self._read(body, min(n, _MAX_ATTACHMENT_HEAD))
        buf = _Buf(blob)
        log, create = buf.u64(), buf.u64()
        name, media = buf.string(), buf.string()
        size = buf.u64()
        if buf.p + size + 4 > n:
            raise ValueError(f"attachment {name!r} claims {size} bytes, past the end of its record")
        return AttachmentRec(name, media, log, create, size)

    def _scan(self) -> None:
        """Schemas, channels, statistics, metadata and attachments from the data section itself."""
        counts: Counter[int] = Counter()
        start = end = None
        metadata, attachments = [], []
        for rec in self._walk():
            if isinstance(rec, MessageRec):
                if rec.channel_id not in self.summary.channels:
                    raise ValueError(f"a message on channel {rec.channel_id}, which no Channel record defines")
                counts[rec.channel_id] += 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, SchemaRec):
                self._add_schema(rec)
            elif isinstance(rec, ChannelRec):
                self._add_channel(rec)
            elif isinstance(rec, MetadataRec):
                metadata.append(rec)
            elif isinstance(rec, AttachmentRec):
                attachments.append(rec)
        s = self.summary
        self._stats = Statistics(
            message_count=sum(counts.values()), schema_count=len(s.schemas), channel_count=len(s.channels),
            attachment_count=len(attachments), metadata_count=len(metadata), chunk_count=self._count_chunks(),
            message_start_time=start or 0, message_end_time=end or 0, channel_message_counts=dict(counts),
        )
        self._metadata, self._attachments = metadata, attachments
        self._scanned = True

    def _count_chunks(self) -> int:
        pos, end, n = self._data_start, self._data_end, 0
        while pos + RECORD_HEAD <= end:
            op, length = _HEAD.unpack(self._read(pos, RECORD_HEAD))
            if op == Opcode.DATA_END:
                break
            n += op == Opcode.CHUNK
            pos += RECORD_HEAD + length
        return n

    # -- what callers use -------------------------------------------------------------------------
    def _schema_name(self, channel: Channel) -> str:
        schema = self.summary.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    @property
    def topics(self) -> dict[str, str]:
        """topic -> schema name, for every channel but the quarantine's."""
        return {c.topic: self._schema_name(c) for c in self.summary.channels.values() if not is_quarantine(c.topic)}

    def channels(self) -> list[tuple[Channel, str]]:
        """Every channel (quarantine too) with its schema name ('' for a schemaless channel)."""
        return [(c, self._schema_name(c)) for c in self.summary.channels.values()]

    def statistics(self) -> Statistics:
        """The file's Statistics record, or the same counts from a scan when its writer wrote none."""
        if self.summary.statistics is not None:
            return self.summary.statistics
        if not self._scanned:
            self._guarded(self._scan)
        return self._stats

    def _guarded(self, fn):
        try:
            return fn()
        except _DAMAGE as e:
            raise self._error(e) from None

    def messages(self, patterns: Sequence[str] | None = None, *, quarantined: bool = False) -> Iterator[Recorded]:
        """Messages in file order (= the order the recorder wrote them), optionally filtered by key
        patterns; the quarantine's only with `quarantined`."""
        def selected(topic: str) -> bool:
            if is_quarantine(topic) and not quarantined:
                return False
            return not patterns or any(topic_catalogue.intersects(p, topic) for p in patterns)

        channels = self.summary.channels
        wanted = {i for i, c in channels.items() if selected(c.topic)}
        if not wanted:
            return
        names = {i: self._schema_name(c) for i, c in channels.items()}
        try:
            for rec in self._walk(wanted):
                if isinstance(rec, MessageRec):
                    channel = channels.get(rec.channel_id)
                    if channel is None:
                        raise ValueError(f"a message on channel {rec.channel_id}, which no Channel record defines")
                    env = Envelope(channel.topic, names[rec.channel_id], rec.data, rec.publish_time, rec.sequence)
                    yield Recorded(env, rec.log_time)
                elif isinstance(rec, SchemaRec):
                    self._add_schema(rec)
                elif isinstance(rec, ChannelRec) and self._add_channel(rec, checked=True):
                    names[rec.id] = self._schema_name(channels[rec.id])
                    if selected(rec.topic):
                        wanted.add(rec.id)
        except _DAMAGE as e:
            raise self._error(e) from None

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name wins)."""
        return {m.name: dict(m.metadata) for m in self._guarded(self._metadata_records)}

    def _metadata_records(self) -> list[MetadataRec]:
        s = self.summary
        st = s.statistics
        if self._scanned:
            return self._metadata
        if st is not None and st.metadata_count == 0:
            return []
        if s.metadata_indexes and (st is None or st.metadata_count == len(s.metadata_indexes)):
            out = []
            for index in s.metadata_indexes:
                if not self._data_start <= index.offset <= self._data_end - index.length or index.length < RECORD_HEAD:
                    raise ValueError(f"a metadata index points outside the data section (offset {index.offset})")
                if index.length > self.limits.max_record_bytes:
                    raise LimitExceeded(f"a metadata record of {index.length} bytes, over ReadLimits.max_record_bytes")
                blob = self._read(index.offset, index.length)
                op, n = _HEAD.unpack_from(blob)
                if op != Opcode.METADATA or RECORD_HEAD + n != index.length:
                    raise ValueError(f"the metadata record at offset {index.offset} (opcode {op:#x}, claims {n} "
                                     f"bytes) is not the {index.length}-byte one its index names")
                out.append(parse_record(op, _Buf(blob, RECORD_HEAD, index.length), n))
            return out
        return [r for r in self._walk(set(), chunks=False) if isinstance(r, MetadataRec)]

    def attachments(self) -> list[AttachmentRec]:
        """The attachments' headers (name, media type, times, size); their data is not read."""
        s = self.summary
        st = s.statistics
        if self._scanned:
            return list(self._attachments)
        if st is not None and st.attachment_count == 0:
            return []
        if s.attachment_indexes and (st is None or st.attachment_count == len(s.attachment_indexes)):
            return [AttachmentRec(a.name, a.media_type, a.log_time, a.create_time, a.data_size)
                    for a in s.attachment_indexes]
        return self._guarded(lambda: [r for r in self._walk(set(), chunks=False) if isinstance(r, AttachmentRec)])

    def schema_mismatches(self) -> list[str]:
        """One line per channel of a catalogued topic that does not carry the catalogue's type."""
        out = []
        for channel, schema in self.channels():
            if is_quarantine(channel.topic):
                continue
            try:
                expected = topic_catalogue.lookup(channel.topic).schema
            except MessageError:
                continue  # a foreign topic: its own schema is all there is
            if schema != expected or channel.message_encoding != "protobuf":
                got = f"{schema or 'no schema'} ({channel.message_encoding or 'no encoding'})"
                out.append(f"{channel.topic} is recorded as {got}, the catalogue says {expected}")
        return out

    def require_catalogue_types(self) -> None:
        """RecordingError, one line, when a catalogued topic's channel carries another type."""
        bad = self.schema_mismatches()
        if bad:
            raise RecordingError(f"{self.path}: {len(bad)} channel(s) of the wrong type: {'; '.join(bad)}")

    def node_infos(self) -> dict[str, pb.NodeInfo]:
        """The first NodeInfo each node published, by node name; one that does not parse is skipped,
        counted (`skipped_node_infos`) and said in one warning line."""
        infos: dict[str, pb.NodeInfo] = {}
        bad: Counter[str] = Counter()
        for rec in self.messages([topic_catalogue.NODE_INFO.key]):
            try:
                info = pb.NodeInfo.FromString(rec.envelope.payload)
            except (DecodeError, ValueError, RuntimeError):
                bad[rec.topic] += 1
                continue
            infos.setdefault(info.name, info)
        if bad:
            self.skipped_node_infos = sum(bad.values())
            where = ", ".join(f"{t} {n}" for t, n in sorted(bad.items()))
            print(f"prospect: warning: {self.path}: skipped {self.skipped_node_infos} NodeInfo message(s) that do "
                  f"not parse ({where})", file=sys.stderr)
        return infos
