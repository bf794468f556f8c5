"""`info` and `recover`: what a recording holds, and salvaging one that was cut short."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from prospect_flow.errors import RecordingError
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.runtime.recording.salvage import (
    ChannelRec,
    MessageRec,
    MetadataRec,
    SalvageReport,
    SchemaRec,
    salvage,
)
from prospect_flow.runtime.recording.writer import LIBRARY, PROFILE, create_private


@dataclass(frozen=True, slots=True)
class TopicInfo:
    topic: str
    schema: str
    count: int
    rate_hz: float


@dataclass(frozen=True, slots=True)
class RecordingInfo:
    path: str
    size_bytes: int
    start_ns: int
    end_ns: int
    message_count: int
    chunk_count: int
    topics: tuple[TopicInfo, ...]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = True
    salvage: str = ""

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    def as_dict(self) -> dict:
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "complete": self.complete,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "message_count": self.message_count,
            "chunk_count": self.chunk_count,
            "topics": [
                {"topic": t.topic, "schema": t.schema, "count": t.count, "rate_hz": t.rate_hz} for t in self.topics
            ],
            "metadata": self.metadata,
            **({"salvage": self.salvage} if self.salvage else {}),
        }


def _topics(counts: Counter, schemas: dict[str, str], duration_s: float) -> tuple[TopicInfo, ...]:
    return tuple(
        TopicInfo(t, schemas.get(t, ""), n, n / duration_s if duration_s > 0 else 0.0)
        for t, n in sorted(counts.items())
    )


def info(path: str | Path) -> RecordingInfo:
    """Summarize a recording; a file without a footer is scanned record by record (complete=False)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        with RecordingReader(path) as reader:
            s = reader.summary
            st = s.statistics
            if st is None:
                raise RecordingError(f"{path}: summary has no statistics record")
            counts = Counter({s.channels[c].topic: n for c, n in st.channel_message_counts.items() if c in s.channels})
            duration = max(0, st.message_end_time - st.message_start_time) / 1e9
            return RecordingInfo(
                str(path), path.stat().st_size, st.message_start_time, st.message_end_time, st.message_count,
                st.chunk_count, _topics(counts, reader.topics, duration), reader.metadata(),
            )
    except RecordingError:
        pass
    report = SalvageReport(path)
    counts: Counter[str] = Counter()
    schemas: dict[int, str] = {}
    channel_topic: dict[int, tuple[str, str]] = {}
    start = end = None
    metadata = {}
    for rec in salvage(path, report):
        if isinstance(rec, SchemaRec):
            schemas[rec.id] = rec.name
        elif isinstance(rec, ChannelRec):
            channel_topic[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
        elif isinstance(rec, MessageRec):
            counts[channel_topic[rec.channel_id][0]] += 1
            start = rec.log_time if start is None else min(start, rec.log_time)
            end = rec.log_time if end is None else max(end, rec.log_time)
        elif isinstance(rec, MetadataRec):
            metadata[rec.name] = rec.metadata
    start, end = start or 0, end or 0
    duration = max(0, end - start) / 1e9
    topic_schema = dict(channel_topic.values())
    return RecordingInfo(
        str(path), report.size, start, end, sum(counts.values()), report.chunks_ok,
        _topics(counts, topic_schema, duration), metadata, complete=False, salvage=report.summary_line(),
    )


def recover(src: str | Path, dst: str | Path) -> SalvageReport:
    """Copy every intact record of `src` into a new, complete recording `dst`; report what was lost."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover writes a new file: give an output path different from the input")
    report = SalvageReport(src)
    records = salvage(src, report)  # opens and checks magic lazily
    first = next(records, None)
    try:
        out = create_private(dst)
    except OSError as e:
        raise RecordingError(f"cannot write {dst}: {e.strerror}") from e
    with out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE, library=LIBRARY)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for rec in ([first] if first is not None else []):
            _copy(rec, writer, schema_ids, channel_ids)
        for rec in records:
            _copy(rec, writer, schema_ids, channel_ids)
        writer.add_metadata("prospect.recovered", {"source": src.name, "report": report.summary_line()})
        writer.finish()
    return report


def _copy(rec, writer: Writer, schema_ids: dict[int, int], channel_ids: dict[int, int]) -> None:
    if isinstance(rec, SchemaRec):
        if rec.id not in schema_ids:
            schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
    elif isinstance(rec, ChannelRec):
        if rec.id not in channel_ids:
            channel_ids[rec.id] = writer.register_channel(
                rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), rec.metadata
            )
    elif isinstance(rec, MessageRec):
        writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
    elif isinstance(rec, MetadataRec):
        writer.add_metadata(rec.name, rec.metadata)
