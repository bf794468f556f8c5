"""The MCAP writer behind the recorder and replay: protobuf schemas embedded, zstd chunks, a flush
policy that bounds what a SIGKILL can lose, counters of what is in the file, and a clean stop when
the OS refuses a write (a full disk).

Quarantine: a sample the recorder cannot file under its topic's type (it declares another schema, or
its payload does not parse) goes to the channel `prospect/quarantine/<its topic>` instead: no schema,
message encoding `application/octet-stream`, the payload as received, and in the channel metadata
the original `topic`, the `declared_schema`, the `expected_schema`, the sending session (`source`,
hex) and the `reason` (`wrong-schema` or `undecodable`); one channel per distinct set of those.
Readers skip these channels unless asked (RecordingReader.messages(quarantined=True)), so replay,
check, view and every node fed from a file never see them; `prospect info` lists them.
"""

from __future__ import annotations

import os
import sys
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

from google.protobuf.message import Message

from prospect_flow.errors import MessageError, RecordingError
from prospect_flow.messages import codec
from prospect_flow.runtime.bus.base import Envelope
from prospect_flow.runtime.recording.chunks import ChunkedWriter

PROFILE = "prospect"

FILE_MODE = 0o664  # the user's umask applies on top; never world-writable


def create_private(path: Path, *, buffering: int = -1):
    """Open `path` for writing (truncating it) with mode FILE_MODE & ~umask: never world-writable."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
    os.fchmod(fd, FILE_MODE & ~_umask())
    return os.fdopen(fd, "wb", buffering=buffering)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
LIBRARY = "prospect_flow"

QUARANTINE_PREFIX = "prospect/quarantine/"
QUARANTINE_ENCODING = "application/octet-stream"


def free_bytes(path: Path) -> int:
    """Free bytes an unprivileged writer may use on the filesystem holding `path` (0 if unknown)."""
    try:
        st = os.statvfs(path if path.is_dir() else path.parent)
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


class _Pending:
    """What the chunk writer emitted and McapWriter has not yet written to the file."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.parts.append(data)

    def take(self) -> list[bytes]:
        parts, self.parts = self.parts, []
        return parts


class McapWriter:
    """Write envelopes to an MCAP file. A context manager; closing writes the summary.

    Chunks are closed when they reach `chunk_size` bytes or are `flush_interval_s` old (checked on
    every write and by `tick()`), then written to the file, so a killed process loses at most the
    open chunk: under `flush_interval_s` of data. `flush_interval_s=None` closes chunks by size
    only, so the same messages always give the same bytes (replay output).

    `counts` (per topic) and `written` count the messages whose chunk is in the file; `buffered` those
    still in the open chunk. When the OS refuses a write (ENOSPC, EIO...) nothing more is attempted:
    the file is cut back to its last whole chunk and closed with the full summary if there is room,
    else with a 50-byte footer and no summary (still a complete file), else left for `prospect
    recover` (every whole chunk is kept); `error` says why and every later call raises RecordingError.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 4 * 1024 * 1024,
        flush_interval_s: float | None = 0.25,
        fsync: bool = False,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingError(f"{self.path} is a directory; give a file name such as scan.mcap")
        try:
            self._file = create_private(self.path, buffering=0)  # we write whole records, and know what landed
        except OSError as e:
            raise RecordingError(f"cannot write {self.path}: {e.strerror}") from e
        self._pending = _Pending()
        self._writer = ChunkedWriter(self._pending, chunk_size=chunk_size, profile=PROFILE, library=LIBRARY)
        self._in_file = 0  # everything emitted before this offset is in the file
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._quarantine: dict[tuple, int] = {}
        self._topics: dict[int, str] = {}  # channel -> the topic it counts under
        self._flush_interval_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._fsync = fsync
        self._chunk_opened_ns: int | None = None
        self.counts: Counter[str] = Counter()
        self.unknown_schemas: set[str] = set()
        self.error = ""
        self.closed = False
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, data)
        self._commit()  # the header and the scan document are in the file at once

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def written(self) -> int:
        """Messages in the file (their chunk was written)."""
        return sum(self.counts.values())

    @property
    def buffered(self) -> int:
        """Messages in the open chunk, not yet in the file."""
        return 0 if self.closed else self._writer.buffered

    def _channel(self, topic: str, schema: str) -> int:
        channel = self._channels.get(topic)
        if channel is not None:
            return channel
        schema_id = self._schemas.get(schema)
        if schema_id is None:
            try:
                data = codec.schema_data(schema)
                schema_id = self._writer.register_schema(name=schema, encoding="protobuf", data=data)
            except MessageError:
                # kept, but without a schema: nothing recorded is thrown away
                schema_id = 0
                if schema not in self.unknown_schemas:
                    self.unknown_schemas.add(schema)
                    print(f"prospect: {topic}: unknown schema {schema!r}, recorded without schema", file=sys.stderr)
            self._schemas[schema] = schema_id
        channel = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_id)
        self._channels[topic] = channel
        self._topics[channel] = topic
        return channel

    def _usable(self) -> None:
        if self.closed:
            raise RecordingError(self.error or f"{self.path} is closed")

    def write(self, env: Envelope, log_time_ns: int) -> None:
        """Append one envelope; `publish_time` is the sample's own stamp, `log_time` when it was logged."""
        if self.closed:
            self._usable()
        self._add(self._channels.get(env.topic) or self._channel(env.topic, env.schema), env, log_time_ns)

    def write_quarantined(self, env: Envelope, log_time_ns: int, *, expected: str, reason: str) -> None:
        """Keep a sample that is not its topic's type out of that topic's channel (see the module doc)."""
        self._usable()
        key = (env.topic, env.schema, env.source, expected, reason)
        channel = self._quarantine.get(key)
        if channel is None:
            metadata = {"topic": env.topic, "declared_schema": env.schema, "expected_schema": expected,
                        "source": f"{env.source:016x}", "reason": reason}
            channel = self._writer.register_channel(topic=QUARANTINE_PREFIX + env.topic,
                                                    message_encoding=QUARANTINE_ENCODING, schema_id=0,
                                                    metadata=metadata)
            self._quarantine[key] = channel
            self._topics[channel] = QUARANTINE_PREFIX + env.topic
        self._add(channel, env, log_time_ns)

    def _add(self, channel: int, env: Envelope, log_time_ns: int) -> None:
        if self._writer.add_message(channel, log_time_ns, env.payload, env.stamp_ns, env.sequence & 0xFFFFFFFF):
            self._commit()  # full: the next message opens a new chunk (and its flush clock)
            self._chunk_opened_ns = None
            return
        if self._flush_interval_ns is None:
            return
        now = time.monotonic_ns()
        if self._chunk_opened_ns is None:
            self._chunk_opened_ns = now
        elif now - self._chunk_opened_ns >= self._flush_interval_ns:
            self.flush()

    def write_message(self, topic: str, msg: Message, log_time_ns: int, *, sequence: int = 0) -> None:
        self.write(Envelope.of(topic, msg, sequence=sequence), log_time_ns)

    def tick(self) -> None:
        """Close the open chunk if it is older than the flush interval (call when idle)."""
        if self._flush_interval_ns is None or self.closed:
            return
        if self._chunk_opened_ns is not None and time.monotonic_ns() - self._chunk_opened_ns >= self._flush_interval_ns:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and write it to the file (then fsync, if asked)."""
        self._usable()
        self._writer.finish_chunk()
        self._commit()
        self._chunk_opened_ns = None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._usable()
        self._writer.add_metadata(name, data)
        self._commit()

    def _commit(self) -> None:
        """Write what the chunk writer emitted; the messages of the chunks it closed now count as written."""
        try:
            self._write_parts()
        except OSError as e:
            self._fail(e)
            raise RecordingError(self.error) from None
        self._in_file = self._writer.position
        for per_channel in self._writer.take_closed():
            for channel, n in per_channel.items():
                self.counts[self._topics[channel]] += n

    def _write_parts(self) -> None:
        parts = self._pending.take()
        for part in parts:
            view = memoryview(part)
            while view:
                view = view[self._file.write(view):]
        if parts and self._fsync:
            os.fsync(self._file.fileno())

    def _fail(self, e: OSError) -> None:
        """Stop at the first refused write: cut the file back to its last whole record and close it
        with a footer if one fits (the full summary, else one pointing to none)."""
        self.error = f"cannot write {self.path}: {e.strerror or e}"
        self.closed = True
        good = self._in_file
        try:
            for summary in (True, False):
                self._pending.take()
                self._writer.rollback(good)
                self._file.truncate(good)
                self._file.seek(good)
                self._writer.finish(summary=summary)
                try:
                    self._write_parts()
                    break
                except OSError:
                    continue
            else:
                self._file.truncate(good)
        except OSError:
            pass  # the whole chunks before `good` are what `prospect recover` keeps
        finally:
            self._pending.take()
            self._close_file()

    def _close_file(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass

    def close(self) -> None:
        """Write the open chunk, then the summary, footer and closing magic, and close the file."""
        if self.closed:
            return
        self._writer.finish_chunk()
        self._commit()  # the last messages are safe even if the summary does not fit
        self._writer.finish()
        self._commit()
        self.closed = True
        self._close_file()
