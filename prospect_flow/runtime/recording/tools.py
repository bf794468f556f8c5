"""`info` and `recover`: what a recording holds, and salvaging one that was cut short."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, Writer

from prospect_flow.errors import RecordingError
from prospect_flow.runtime.outputs import atomic_output, same_file
from prospect_flow.runtime.recording.reader import RecordingReader, is_quarantine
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
    schema: str  # '' for a schemaless channel
    count: int
    rate_hz: float
    encoding: str = ""  # the channel's message encoding


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    name: str
    media_type: str
    size_bytes: int
    log_time_ns: int
    create_time_ns: int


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
    attachments: tuple[AttachmentInfo, ...] = ()
    quarantined: int = 0  # messages on prospect/quarantine/** (samples that were not their topic's type)
    problems: tuple[str, ...] = ()  # one line each: e.g. a catalogued topic recorded with another type

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) / 1e9

    def detail_lines(self) -> list[str]:
        """What `prospect info` prints after the topic table: schemaless channels, attachments,
        metadata and problems, one line each."""
        lines = [f"schemaless: {t.topic} (message encoding {t.encoding or 'none'})" for t in self.topics
                 if not t.schema]
        lines += [f"attachment: {a.name} ({a.media_type or 'no media type'}, {a.size_bytes} bytes)"
                  for a in self.attachments]
        lines += [f"metadata:  {name} ({len(data)} keys)" for name, data in self.metadata.items()]
        lines += [f"WARNING:   {p}" for p in self.problems]
        return lines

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
                {"topic": t.topic, "schema": t.schema, "count": t.count, "rate_hz": t.rate_hz, "encoding": t.encoding}
                for t in self.topics
            ],
            "metadata": self.metadata,
            "attachments": [
                {"name": a.name, "media_type": a.media_type, "size_bytes": a.size_bytes, "log_time_ns": a.log_time_ns,
                 "create_time_ns": a.create_time_ns} for a in self.attachments
            ],
            "quarantined": self.quarantined,
            "problems": list(self.problems),
            **({"salvage": self.salvage} if self.salvage else {}),
        }


def _topics(counts: Counter, schemas: dict[str, str], duration_s: float,
            encodings: dict[str, str] | None = None) -> tuple[TopicInfo, ...]:
    encodings = encodings or {}
    return tuple(
        TopicInfo(t, schemas.get(t, ""), n, n / duration_s if duration_s > 0 else 0.0, encodings.get(t, ""))
        for t, n in sorted(counts.items())
    )


def info(path: str | Path) -> RecordingInfo:
    """Summarize a recording: every channel (schemaless and quarantine ones too), metadata and
    attachments. A file is complete when it ends in a footer, whatever optional records its writer
    chose; one without a footer is scanned record by record (complete=False)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        reader = RecordingReader(path)
    except RecordingError as e:
        refused = str(e)
    else:
        with reader:
            return _complete_info(path, reader)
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
        problems=(refused,),
    )


def _complete_info(path: Path, reader: RecordingReader) -> RecordingInfo:
    st = reader.statistics()
    counts: Counter[str] = Counter()
    schemas: dict[str, str] = {}
    encodings: dict[str, str] = {}
    for channel, schema in reader.channels():
        counts[channel.topic] += st.channel_message_counts.get(channel.id, 0)
        schemas.setdefault(channel.topic, schema)
        encodings.setdefault(channel.topic, channel.message_encoding)
    quarantined = sum(n for t, n in counts.items() if is_quarantine(t))
    attachments = tuple(AttachmentInfo(a.name, a.media_type, a.size_bytes, a.log_time, a.create_time)
                        for a in reader.attachments())
    duration = max(0, st.message_end_time - st.message_start_time) / 1e9
    problems = reader.schema_mismatches()
    if quarantined:
        problems.append(f"{quarantined} sample(s) quarantined: not of their topic's type (prospect/quarantine/**)")
    return RecordingInfo(
        str(path), path.stat().st_size, st.message_start_time, st.message_end_time, st.message_count,
        st.chunk_count, _topics(counts, schemas, duration, encodings), reader.metadata(),
        attachments=attachments, quarantined=quarantined, problems=tuple(problems),
    )


def recover(src: str | Path, dst: str | Path, *, force: bool = True) -> SalvageReport:
    """Copy every intact record of `src` into a new, complete recording `dst`; report what was lost.

    `dst` appears only when complete (runtime.outputs); an existing one is replaced unless `force` is False
    (the CLI's default)."""
    src, dst = Path(src), Path(dst)
    if same_file(src, dst):  # a hard link too: truncating it would pull the file from under the salvage
        raise RecordingError(f"recover writes a new file: {dst} is the same file as the input {src}; "
                             "give a different output path")
    report = SalvageReport(src)
    records = salvage(src, report)  # opens and checks magic lazily
    first = next(records, None)
    with atomic_output(dst, inputs=[src], force=force) as tmp, create_private(tmp) as out:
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
