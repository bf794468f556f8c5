"""Messages: protobuf schemas (generated `prospect_pb2`, never edited), the codec seam, numpy helpers."""

from prospect_flow.messages import prospect_pb2 as pb
from prospect_flow.messages.arrays import from_ndarray, repeated_array, set_repeated, to_ndarray
from prospect_flow.messages.codec import (
    decode,
    encode,
    encoding_for,
    message_class,
    schema_data,
    schema_from_encoding,
    schema_name,
    stamp_ns,
)

__all__ = [
    "pb",
    "decode",
    "encode",
    "encoding_for",
    "from_ndarray",
    "message_class",
    "repeated_array",
    "schema_data",
    "schema_from_encoding",
    "schema_name",
    "set_repeated",
    "stamp_ns",
    "to_ndarray",
]
