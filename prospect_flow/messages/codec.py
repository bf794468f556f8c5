"""The one codec seam: protobuf payloads on the bus and in MCAP, named by their full schema name.

The live bus carries `application/protobuf;<full name>` as the Zenoh encoding; MCAP channels carry
the same full name as their schema, with the FileDescriptorSet embedded. Both resolve classes here.
"""

from __future__ import annotations

import functools
import importlib
import pkgutil

from google.protobuf import descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.records import Schema
from mcap_protobuf.schema import build_file_descriptor_set

from prospect_flow.errors import MessageError
from prospect_flow.messages import prospect_pb2  # noqa: F401  (registers prospect.* in the pool)

ENCODING_PREFIX = "application/protobuf;"


@functools.cache
def _load_foxglove() -> None:
    import foxglove_schemas_protobuf

    for info in pkgutil.iter_modules(foxglove_schemas_protobuf.__path__):
        if info.name.endswith("_pb2"):
            importlib.import_module(f"foxglove_schemas_protobuf.{info.name}")


@functools.cache
def message_class(name: str) -> type[Message]:
    """The generated class of a full schema name such as `prospect.RawSpectrum`."""
    pool = descriptor_pool.Default()
    if name.startswith("foxglove."):
        _load_foxglove()
    try:
        descriptor = pool.FindMessageTypeByName(name)
    except KeyError:
        raise MessageError(f"unknown schema {name!r}: not a prospect or foxglove message") from None
    return message_factory.GetMessageClass(descriptor)


def schema_name(msg: Message | type[Message]) -> str:
    return msg.DESCRIPTOR.full_name


@functools.cache
def schema_data(name: str) -> bytes:
    """Serialized FileDescriptorSet for a schema, as MCAP embeds it."""
    return build_file_descriptor_set(message_class(name)).SerializeToString()


def encoding_for(name: str) -> str:
    return ENCODING_PREFIX + name


def schema_from_encoding(encoding: str) -> str | None:
    """The schema name in a Zenoh encoding string, or None when it is not one of ours."""
    if encoding.startswith(ENCODING_PREFIX):
        return encoding[len(ENCODING_PREFIX):]
    return None


def encode(msg: Message) -> bytes:
    return msg.SerializeToString(deterministic=True)


def decode(name: str, payload: bytes, *, topic: str = "") -> Message:
    """Parse a payload as schema `name`; a garbage payload is a MessageError naming the topic."""
    cls = message_class(name)
    try:
        return cls.FromString(payload)
    except (DecodeError, ValueError, RuntimeError) as e:
        where = f" on {topic}" if topic else ""
        raise MessageError(f"payload of {len(payload)} bytes{where} is not a valid {name}: {e}") from e


def stamp_ns(msg: Message) -> int:
    """The time the sample was taken: header.stamp_ns, stamp_ns, or a Foxglove timestamp."""
    fields = msg.DESCRIPTOR.fields_by_name
    if "header" in fields:
        return int(msg.header.stamp_ns)
    if "stamp_ns" in fields:
        return int(msg.stamp_ns)
    if "timestamp" in fields:
        ts = msg.timestamp
        return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)
    return 0


class DecoderFactory(McapDecoderFactory):
    """mcap decoder factory that resolves schemas through this codec (same classes as the live bus)."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        if message_encoding != "protobuf" or schema is None or schema.encoding != "protobuf":
            return None
        cls = message_class(schema.name)
        return cls.FromString
