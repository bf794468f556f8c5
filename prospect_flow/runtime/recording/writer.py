"""The MCAP writer behind the recorder and replay: protobuf schemas embedded, zstd chunks, a flush
policy that bounds what a SIGKILL can lose."""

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


def create_private(path: Path):
    """Open `path` for writing (truncating it) with mode FILE_MODE & ~umask: never world-writable."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, FILE_MODE)
    os.fchmod(fd, FILE_MODE & ~_umask())
    return os.fdopen(fd, "wb")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
LIBRARY = "prospect_flow"


class McapWriter:
    """Write envelopes to an MCAP file. A context manager; closing writes the summary.

    Chunks are closed when they reach `chunk_size` bytes or are `flush_interval_s` old (checked on
    every write and by `tick()`), then flushed to the OS, so a killed process loses at most the
    open chunk: under `flush_interval_s` of data. `flush_interval_s=None` closes chunks by size
    only, so the same messages always give the same bytes (replay output).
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
            self._file = create_private(self.path)
        except OSError as e:
            raise RecordingError(f"cannot write {self.path}: {e.strerror}") from e
        self._writer = ChunkedWriter(self._file, chunk_size=chunk_size, profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._flush_interval_ns = None if flush_interval_s is None else int(flush_interval_s * 1e9)
        self._fsync = fsync
        self._chunk_opened_ns: int | None = None
        self.counts: Counter[str] = Counter()
        self.unknown_schemas: set[str] = set()
        self.closed = False
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, data)

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def written(self) -> int:
        return sum(self.counts.values())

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
        return channel

    def write(self, env: Envelope, log_time_ns: int) -> None:
        """Append one envelope; `publish_time` is the sample's own stamp, `log_time` when it was logged."""
        channel = self._channel(env.topic, env.schema)
        self._writer.add_message(channel, log_time_ns, env.payload, env.stamp_ns, env.sequence & 0xFFFFFFFF)
        self.counts[env.topic] += 1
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
        if self._flush_interval_ns is None:
            return
        if self._chunk_opened_ns is not None and time.monotonic_ns() - self._chunk_opened_ns >= self._flush_interval_ns:
            self.flush()

    def flush(self) -> None:
        self._writer.finish_chunk()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._chunk_opened_ns = None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._file.close()
