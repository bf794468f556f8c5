"""Reading recordings: messages in file order as envelopes, metadata, node infos, summaries."""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Schema

from prospect_flow.errors import MessageError, RecordingError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics as topic_catalogue
from prospect_flow.runtime.bus.base import Envelope

# what a truncated, bit-flipped or spliced file makes the mcap reader raise
_READ_ERRORS = (McapError, struct.error, ValueError, EOFError, OSError, KeyError, IndexError, zstandard.ZstdError)


@dataclass(frozen=True, slots=True)
class Recorded:
    """One message as stored: the envelope plus the recorder's log time."""

    envelope: Envelope
    log_time_ns: int

    @property
    def topic(self) -> str:
        return self.envelope.topic


def _schema_name(schema: Schema | None) -> str:
    return schema.name if schema is not None else ""


class RecordingReader:
    """Open an MCAP recording; a file without its summary is refused with a pointer to `recover`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")
        except OSError as e:
            raise RecordingError(f"cannot open {self.path}: {e.strerror}") from e
        try:
            self._reader = SeekingReader(self._file, validate_crcs=True)
            self.summary = self._reader.get_summary()
        except _READ_ERRORS as e:
            self._file.close()
            raise RecordingError(
                f"{self.path} is truncated or corrupt ({type(e).__name__}: {e}); "
                f"salvage it with `prospect recover {self.path} OUT.mcap`"
            ) from None
        if self.summary is None:
            self._file.close()
            raise RecordingError(f"{self.path} has no summary; salvage it with `prospect recover {self.path} OUT.mcap`")

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def topics(self) -> dict[str, str]:
        """topic -> schema name, for every channel."""
        s = self.summary
        return {c.topic: _schema_name(s.schemas.get(c.schema_id)) for c in s.channels.values()}

    def messages(self, patterns: Sequence[str] | None = None) -> Iterator[Recorded]:
        """Messages in file order (= the order the recorder wrote them), optionally filtered by key patterns."""
        wanted = None
        if patterns:
            wanted = [t for t in self.topics if any(topic_catalogue.intersects(p, t) for p in patterns)]
            if not wanted:
                return
        try:
            for schema, channel, message in self._reader.iter_messages(topics=wanted, log_time_order=False):
                name = _schema_name(schema)
                env = Envelope(channel.topic, name, message.data, message.publish_time, message.sequence)
                yield Recorded(env, message.log_time)
        except _READ_ERRORS as e:
            raise RecordingError(
                f"{self.path}: corrupt data ({type(e).__name__}: {e}); "
                f"salvage it with `prospect recover {self.path} OUT.mcap`"
            ) from None

    def metadata(self) -> dict[str, dict[str, str]]:
        try:
            return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except _READ_ERRORS as e:
            raise RecordingError(f"{self.path}: corrupt metadata ({e})") from None

    def node_infos(self) -> dict[str, pb.NodeInfo]:
        """The first NodeInfo each node published, by node name."""
        infos: dict[str, pb.NodeInfo] = {}
        for rec in self.messages([topic_catalogue.NODE_INFO.key]):
            try:
                info = pb.NodeInfo.FromString(rec.envelope.payload)
            except Exception:
                raise MessageError(f"{self.path}: garbage NodeInfo on {rec.topic}") from None
            infos.setdefault(info.name, info)
        return infos
