"""A lean MCAP writer for the recording hot path.

mcap's own Writer spends ~6 µs per message building record objects; the recorder must keep up with
100k msg/s. This writer packs message records straight into the open chunk, and builds every other
record (header, schema, channel, chunk/message indexes, statistics, summary, footer) with mcap's
own record classes, so the file layout is the one the mcap libraries, Foxglove and Rerun read.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, crc
_pack_msg = _MSG.pack
_OP_MESSAGE = int(Opcode.MESSAGE)


class ChunkedWriter:
    """Append-only MCAP writer: zstd chunks with message indexes and a full summary on `finish`.

    It only calls `stream.write`; the caller decides when bytes reach the file, and after a failed
    write `rollback` forgets what did not, so the summary then written describes the file as it is."""

    def __init__(self, stream: BinaryIO, *, chunk_size: int, profile: str, library: str, level: int = 1) -> None:
        self._out = stream
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=level)
        self._pos = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._chunk_counts: list[dict[int, int]] = []  # messages per channel in each chunk, for rollback
        self._reported = 0  # chunks whose counts take_closed() has returned
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._message_count = 0
        self._start = None
        self._end = 0
        self._reset_chunk()
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._emit(MAGIC + rb.end())

    def _emit(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)

    def _reset_chunk(self) -> None:
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> [log, offset, log, offset, ...] in the open chunk

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._emit_record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata=None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels[channel.id] = channel
        self._emit_record(channel)
        return channel.id

    def _emit_record(self, record) -> None:
        # Schemas and channels go in the data section, outside chunks and before the chunk that
        # uses them: a corrupt chunk then loses only its own messages, never a channel.
        rb = RecordBuilder()
        record.write(rb)
        self._emit(rb.end())

    def take_closed(self) -> list[dict[int, int]]:
        """Messages per channel in each chunk closed since the last call."""
        closed = self._chunk_counts[self._reported:]
        self._reported = len(self._chunk_counts)
        return closed

    @property
    def buffered(self) -> int:
        """Messages in the open chunk."""
        return sum(len(flat) for flat in self._index.values()) // 2

    @property
    def position(self) -> int:
        """File offset of the next byte this writer emits."""
        return self._pos

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> bool:
        """Append a message to the open chunk; True when that closed (and emitted) the chunk. The hot
        path: one record pack and two appends; counts and time bounds are taken when the chunk closes."""
        buf = self._buf
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index += (log_time, len(buf))
        buf += _pack_msg(_OP_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        if len(buf) >= self._chunk_size:
            self.finish_chunk()
            return True
        return False

    def finish_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes."""
        if not self._index:
            return
        raw = self._buf
        packed = self._zstd.compress(raw)
        start = min(min(flat[0::2]) for flat in self._index.values())
        end = max(max(flat[0::2]) for flat in self._index.values())
        compression = b"zstd"
        body_len = 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(packed)
        chunk_offset = self._pos
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, body_len, start, end, len(raw), zlib.crc32(raw))
        self._emit(head + struct.pack("<I", len(compression)) + compression + struct.pack("<Q", len(packed)))
        self._emit(packed)
        chunk_length = self._pos - chunk_offset
        offsets = {}
        parts = []
        index_start = self._pos
        for channel_id, flat in self._index.items():
            offsets[channel_id] = index_start + sum(len(p) for p in parts)
            n = len(flat) // 2
            parts.append(struct.pack(f"<BQHI{2 * n}Q", Opcode.MESSAGE_INDEX, 2 + 4 + 16 * n, channel_id, 16 * n, *flat))
        self._emit(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=self._pos - index_start,
            compression="zstd", compressed_size=len(packed), uncompressed_size=len(raw),
        ))
        per_channel = {channel_id: len(flat) // 2 for channel_id, flat in self._index.items()}
        self._chunk_counts.append(per_channel)
        for channel_id, n in per_channel.items():
            self._counts[channel_id] += n
        self._message_count += sum(per_channel.values())
        self._start = start if self._start is None else min(self._start, start)
        self._end = max(self._end, end)
        self._reset_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rb = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(rb)
        record = rb.end()
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record), name=name))
        self._emit(record)

    def rollback(self, pos: int) -> None:
        """Forget everything emitted at or after file offset `pos` (a write that did not reach the
        file), and the open chunk: their chunks, metadata and messages leave the summary."""
        keep = [i for i, c in enumerate(self._chunk_indexes) if c.chunk_start_offset < pos]
        self._chunk_indexes = [self._chunk_indexes[i] for i in keep]
        self._chunk_counts = [self._chunk_counts[i] for i in keep]
        self._reported = min(self._reported, len(self._chunk_counts))
        self._metadata_indexes = [m for m in self._metadata_indexes if m.offset < pos]
        self._counts = defaultdict(int)
        for per_channel in self._chunk_counts:
            for channel_id, n in per_channel.items():
                self._counts[channel_id] += n
        self._message_count = sum(self._counts.values())
        self._start = min((c.message_start_time for c in self._chunk_indexes), default=None)
        self._end = max((c.message_end_time for c in self._chunk_indexes), default=0)
        self._pos = pos
        self._reset_chunk()

    def finish(self, *, summary: bool = True) -> None:
        """Close the last chunk; write the data end, the summary (schemas, channels, statistics,
        chunk and metadata indexes, summary offsets), the footer and the closing magic. Without
        `summary`, a footer that points to none (50 bytes: still a complete MCAP file)."""
        self.finish_chunk()
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._emit(rb.end())
        if not summary:
            rb = RecordBuilder()
            Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(rb)
            self._emit(rb.end() + MAGIC)
            return
        summary_start = self._pos
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records) -> None:
            begin = rb.count
            for r in records:
                r.write(rb)
            if rb.count > begin:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                             group_length=rb.count - begin))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._message_count, schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=0, metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start or 0, message_end_time=self._end,
            channel_message_counts=dict(self._counts),
        )])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                         zlib.crc32(summary))
        rb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(rb)
        self._emit(summary + rb.end() + MAGIC)
