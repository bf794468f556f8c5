"""Our readers on the MCAP conformance corpus: every spec of foxglove/mcap `tests/conformance`
(vendored in tests/data/mcap-conformance) written by the installed `mcap` Python writer with the
options the official Python writer runner derives from the variant's features (chunked or not;
message, chunk, attachment and metadata indexes; repeated schemas and channels; statistics; summary
offsets). For each file, RecordingReader and `info` must call it complete and agree with mcap's own
readers and with the spec: messages (topic, log and publish time, sequence, data), metadata,
attachments, schemaless channels."""

import io
import json
from pathlib import Path

import pytest
from conftest import ROOT, prospect
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Attachment, Channel, Header, McapRecord, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from prospect_flow.runtime.recording import RecordingReader, info

CORPUS = ROOT / "tests" / "data" / "mcap-conformance"
SPECS = sorted(CORPUS.rglob("*.json"))


def _value(klass: type[McapRecord], name: str, value):
    kind = klass.__dataclass_fields__[name].type
    if kind in (int, "int"):
        return int(value)
    if kind in (bytes, "bytes"):
        return bytes(int(v) for v in value)
    if kind in ("Dict[int, int]",):
        return {int(k): int(v) for k, v in value.items()}
    return value


def _record(kind: str, fields) -> McapRecord:
    klass = next(c for c in McapRecord.__subclasses__() if c.__name__ == kind)
    return klass(**{k: _value(klass, k, v) for k, v in fields})


def _index_types(features: list[str]) -> IndexType:
    types = IndexType.NONE
    for feature, flag in (("ax", IndexType.ATTACHMENT), ("chx", IndexType.CHUNK), ("mx", IndexType.MESSAGE),
                          ("mdx", IndexType.METADATA)):
        if feature in features:
            types |= flag
    return types


def write_spec(spec: dict) -> bytes:
    """The file the official runner's Python writer makes of `spec` (python/mcap/tests/run_writer_test.py)."""
    features = spec["meta"]["variant"]["features"]
    out = io.BytesIO()
    writer = Writer(out, index_types=_index_types(features), compression=CompressionType.NONE,
                    repeat_channels="rch" in features, repeat_schemas="rsh" in features,
                    use_chunking="ch" in features, use_statistics="st" in features,
                    use_summary_offsets="sum" in features, enable_crcs=True, enable_data_crcs=True)
    seen_channels, seen_schemas = set(), set()
    for line in spec["records"]:
        if line["type"] not in ("Header", "Attachment", "Channel", "Message", "Schema", "Metadata"):
            continue
        r = _record(line["type"], line["fields"])
        if isinstance(r, Header):
            writer.start(r.profile, r.library)
        elif isinstance(r, Attachment):
            writer.add_attachment(create_time=r.create_time, log_time=r.log_time, name=r.name,
                                  media_type=r.media_type, data=r.data)
        elif isinstance(r, Channel):
            if r.topic not in seen_channels:
                writer.register_channel(schema_id=r.schema_id, topic=r.topic, message_encoding=r.message_encoding,
                                        metadata=r.metadata)
            seen_channels.add(r.topic)
        elif isinstance(r, Message):
            writer.add_message(channel_id=r.channel_id, log_time=r.log_time, data=r.data,
                               publish_time=r.publish_time, sequence=r.sequence)
        elif isinstance(r, Schema):
            if r.name not in seen_schemas:
                writer.register_schema(name=r.name, encoding=r.encoding, data=r.data)
            seen_schemas.add(r.name)
        elif isinstance(r, Metadata):
            writer.add_metadata(r.name, r.metadata)
    writer.finish()
    return out.getvalue()


def _spec_messages(spec: dict) -> list[tuple]:
    channels = {}
    out = []
    for line in spec["records"]:
        if line["type"] == "Channel":
            c = _record("Channel", line["fields"])
            channels[c.id] = c.topic
        elif line["type"] == "Message":
            m = _record("Message", line["fields"])
            out.append((channels[m.channel_id], m.log_time, m.publish_time, m.sequence, m.data))
    return out


def _mcap_messages(reader) -> list[tuple]:
    return [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in reader.iter_messages(log_time_order=False)]


def test_the_corpus_is_the_one_the_python_runner_uses():
    assert len(SPECS) == 208
    assert not [s for s in SPECS if "-pad" in s.name]


def test_prospect_info_calls_a_file_without_statistics_complete(tmp_path):
    spec = json.loads((CORPUS / "TenMessages" / "TenMessages-ch-chx-mx.json").read_text())
    assert "st" not in spec["meta"]["variant"]["features"]
    path = tmp_path / "ten.mcap"
    path.write_bytes(write_spec(spec))
    out = prospect("info", str(path), check=True)
    assert "WARNING" not in out.stdout and "messages: 10" in out.stdout


@pytest.mark.parametrize("spec_path", SPECS, ids=[s.stem for s in SPECS])
def test_conformance_file_reads_complete_and_agrees_with_mcap(spec_path: Path, tmp_path):
    spec = json.loads(spec_path.read_text())
    path = tmp_path / f"{spec_path.stem}.mcap"
    path.write_bytes(write_spec(spec))
    data = path.read_bytes()

    with RecordingReader(path) as r:
        ours = [(m.topic, m.log_time_ns, m.envelope.stamp_ns, m.envelope.sequence, m.envelope.payload)
                for m in r.messages(quarantined=True)]
        metadata = r.metadata()
        attachments = [(a.name, a.media_type, a.log_time, a.create_time, a.size_bytes) for a in r.attachments()]
        topics = dict(r.topics)
        statistics = r.statistics()

    expected = _spec_messages(spec)
    assert ours == expected
    assert ours == _mcap_messages(NonSeekingReader(io.BytesIO(data)))
    features = spec["meta"]["variant"]["features"]
    try:
        seeking = _mcap_messages(make_reader(io.BytesIO(data)))
    except KeyError:
        # mcap's seeking reader takes channels and schemas from the summary alone: it fails on a chunk
        # index without repeated channels or schemas (ours reads them from the data section)
        assert "chx" in features and not {"rch", "rsh"} <= set(features)
    else:
        assert ours == seeking
    assert metadata == {m.name: m.metadata for m in NonSeekingReader(io.BytesIO(data)).iter_metadata()}
    assert attachments == [(a.name, a.media_type, a.log_time, a.create_time, len(a.data))
                           for a in NonSeekingReader(io.BytesIO(data)).iter_attachments()]
    assert statistics.message_count == len(expected)

    res = info(path)
    assert res.complete, res.salvage
    assert res.message_count == len(expected)
    assert {t.topic: t.count for t in res.topics if t.count} == {t: sum(1 for m in expected if m[0] == t)
                                                                 for t in {m[0] for m in expected}}
    assert res.metadata == metadata
    assert [(a.name, a.media_type, a.size_bytes) for a in res.attachments] == [a[:2] + a[4:] for a in attachments]
    lines = res.detail_lines()
    assert [line for line in lines if line.startswith("attachment: ")] == [
        f"attachment: {a[0]} ({a[1] or 'no media type'}, {a[4]} bytes)" for a in attachments]
    assert sum(line.startswith("metadata: ") for line in lines) == len(metadata)
    if spec_path.parent.name == "OneSchemalessMessage":
        (t,) = res.topics
        assert t.schema == "" and topics[t.topic] == ""
        assert f"schemaless: {t.topic} (message encoding {t.encoding})" in lines
