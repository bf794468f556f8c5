"""Messages: schemas, numpy helpers, MCAP round trips, decoding without project code, stale gencode."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import zenoh
from conftest import ROOT
from google.protobuf.message import Message
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from prospect_flow import topics
from prospect_flow.errors import MessageError
from prospect_flow.messages import codec, from_ndarray, pb, repeated_array, set_repeated, to_ndarray
from prospect_flow.runtime.bus import Envelope
from prospect_flow.runtime.recording import McapWriter, RecordingReader


def _populated(cls: type[Message], i: int) -> Message:
    """A message of `cls` with every scalar and nested field set to something non-default."""
    msg = cls()
    _fill(msg, i)
    return msg


def _fill(msg: Message, i: int) -> None:
    from google.protobuf.descriptor import FieldDescriptor as F

    for f in msg.DESCRIPTOR.fields:
        repeated = f.is_repeated
        if f.message_type is not None:
            if f.message_type.GetOptions().map_entry:
                getattr(msg, f.name)["k"] = "v" if f.message_type.fields_by_name["value"].type == F.TYPE_STRING else 7
            elif repeated:
                _fill(getattr(msg, f.name).add(), i)
            elif f.message_type.full_name == "google.protobuf.Timestamp":
                getattr(msg, f.name).FromNanoseconds(1_700_000_000_123_456_789 + i)
            else:
                _fill(getattr(msg, f.name), i)
            continue
        if f.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
            v = [0.1 * (i + 1), -3.25e-7] if repeated else 1.5 + i
        elif f.type == F.TYPE_BOOL:
            v = [True, False] if repeated else True
        elif f.type == F.TYPE_STRING:
            v = ["a", "b"] if repeated else f"s{i}"
        elif f.type == F.TYPE_BYTES:
            v = [b"\x00\x01"] if repeated else b"\x00\xff" * 3
        elif f.type == F.TYPE_ENUM:
            v = [f.enum_type.values[-1].number] if repeated else f.enum_type.values[-1].number
        else:
            v = [1, 2, 3] if repeated else 42 + i
        if repeated:
            getattr(msg, f.name).extend(v)
        else:
            setattr(msg, f.name, v)


def test_every_catalogued_topic_resolves_and_has_a_stamp_and_ids():
    for topic in topics.CATALOGUE:
        concrete = topic.key_for("x")
        assert topics.lookup(concrete) is topic
        fields = topic.type.DESCRIPTOR.fields_by_name
        assert "header" in fields or "stamp_ns" in fields or "timestamp" in fields, topic.key
        msg = _populated(topic.type, 3)
        assert codec.stamp_ns(msg) != 0, topic.key


def test_prospect_messages_carry_join_ids():
    header = pb.Header.DESCRIPTOR.fields_by_name
    assert {"stamp_ns", "scan_id", "viewpoint_index", "acquisition_id"} <= set(header)
    for msg in pb.DESCRIPTOR.message_types_by_name.values():
        if msg.name not in ("Header", "NdArray", "SkipCount", "Clock"):  # values inside messages; time itself
            assert "header" in msg.fields_by_name, msg.name


def test_every_message_type_round_trips_through_mcap(tmp_path):
    path = tmp_path / "all.mcap"
    sent = []
    with McapWriter(path) as w:
        for i, topic in enumerate(topics.CATALOGUE):
            msg = _populated(topic.type, i)
            sent.append((topic.key_for("n"), msg))
            w.write(Envelope.of(topic.key_for("n"), msg, sequence=i + 1), log_time_ns=1000 + i)
    with RecordingReader(path) as r:
        got = [(rec.topic, rec.envelope.decode(), rec.envelope.sequence) for rec in r.messages()]
        schemas = r.topics
    assert [(t, m) for t, m, _ in got] == sent
    assert [s for *_, s in got] == list(range(1, len(sent) + 1))
    assert schemas["prospect/cloud/object"] == "foxglove.PointCloud"
    assert schemas["prospect/spectrometer/raw"] == "prospect.RawSpectrum"


def test_recording_decodes_with_plain_mcap_and_no_project_code(tmp_path):
    path = tmp_path / "plain.mcap"
    with McapWriter(path) as w:
        raw = _populated(pb.RawSpectrum, 1)
        w.write_message(topics.SPECTRUM_RAW.key, raw, 10)
        w.write_message(topics.OBJECT_CLOUD.key, _populated(topics.OBJECT_CLOUD.type, 2), 11)
    script = textwrap.dedent(f"""
        import sys
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory
        with open({str(path)!r}, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                print(channel.topic, schema.name, type(decoded).__name__, len(decoded.ListFields()))
        assert not any(m.startswith("prospect_flow") for m in sys.modules), "project code was imported"
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd="/", timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert lines[0].startswith("prospect/spectrometer/raw prospect.RawSpectrum RawSpectrum")
    assert lines[1].startswith("prospect/cloud/object foxglove.PointCloud PointCloud")
    assert int(lines[0].split()[-1]) == len(raw.ListFields())


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.uint32, np.uint8, ">f8", ">i4"]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=6),
))
def test_ndarray_round_trip_is_bit_exact(a):
    back = from_ndarray(pb.NdArray.FromString(to_ndarray(a).SerializeToString()))
    assert back.shape == a.shape
    assert back.dtype == a.dtype.newbyteorder("<") or back.dtype == a.dtype
    assert back.tobytes() == a.astype(back.dtype).tobytes()


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.float64, st.integers(0, 300), elements=st.floats(allow_nan=True, allow_infinity=True)))
def test_repeated_double_round_trip_is_bit_exact(a):
    msg = pb.RawSpectrum()
    set_repeated(msg.counts, a)
    back = repeated_array(pb.RawSpectrum.FromString(msg.SerializeToString()).counts)
    assert back.tobytes() == a.tobytes()


def test_ndarray_refuses_inconsistent_payload():
    msg = to_ndarray(np.arange(6.0).reshape(2, 3))
    msg.data = msg.data[:-1]
    with pytest.raises(MessageError, match="needs 48"):
        from_ndarray(msg)


def test_garbage_payload_is_a_message_error_naming_the_topic():
    with pytest.raises(MessageError, match="prospect/spectrometer/raw"):
        codec.decode("prospect.RawSpectrum", b"\xff\xff\xff\xff garbage", topic="prospect/spectrometer/raw")
    with pytest.raises(MessageError, match="unknown schema"):
        codec.message_class("nope.Nothing")


KEYS = st.lists(st.sampled_from(["prospect", "a", "b", "*", "**", "x1"]), min_size=1, max_size=5).map("/".join)


@settings(max_examples=300, deadline=None)
@given(KEYS, KEYS)
def test_key_matching_agrees_with_zenoh(pattern, key):
    try:
        zp, zk = zenoh.KeyExpr(pattern), zenoh.KeyExpr(key)
    except zenoh.ZError:
        return  # not canonical (e.g. `**/**`): zenoh refuses it too
    assert topics.intersects(pattern, key) == zp.intersects(zk)


def test_generated_code_is_not_stale(tmp_path):
    """Regenerating from the .proto must reproduce the committed *_pb2 files byte for byte."""
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_messages.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    committed = ROOT / "prospect_flow" / "messages"
    for fresh in sorted(tmp_path.glob("*_pb2.py*")):
        assert fresh.read_bytes() == (committed / fresh.name).read_bytes(), (
            f"{fresh.name} is stale: run `python scripts/gen_messages.py`"
        )
    assert len(list(tmp_path.glob("*_pb2.py*"))) == 2
