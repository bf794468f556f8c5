"""numpy <-> message helpers. Every conversion round-trips bit-exactly."""

from __future__ import annotations

import numpy as np

from prospect_flow.errors import MessageError
from prospect_flow.messages import prospect_pb2 as pb

_ALLOWED = {"<f8", "<f4", "<i8", "<i4", "<u8", "<u4", "<i2", "<u2", "|u1", "|i1", "|b1"}


def to_ndarray(array: np.ndarray, out: pb.NdArray | None = None) -> pb.NdArray:
    """Pack an array as little-endian bytes with dtype and shape."""
    a = np.asarray(array, order="C")  # (ascontiguousarray would turn a 0-d array into 1-d)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    dtype = a.dtype.str
    if dtype not in _ALLOWED:
        raise MessageError(f"cannot pack dtype {a.dtype} into NdArray (allowed: {sorted(_ALLOWED)})")
    msg = out if out is not None else pb.NdArray()
    msg.dtype = dtype
    del msg.shape[:]
    msg.shape.extend(a.shape)
    msg.data = a.tobytes()
    return msg


def from_ndarray(msg: pb.NdArray) -> np.ndarray:
    """Unpack an NdArray (a read-only view on the message bytes is copied to a writable array)."""
    if msg.dtype not in _ALLOWED:
        raise MessageError(f"NdArray has unsupported dtype {msg.dtype!r}")
    dtype = np.dtype(msg.dtype)
    shape = tuple(int(s) for s in msg.shape)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(msg.data) != expected:
        raise MessageError(f"NdArray holds {len(msg.data)} bytes, shape {shape} of {msg.dtype} needs {expected}")
    return np.frombuffer(msg.data, dtype=dtype).reshape(shape).copy()


def set_repeated(field, values) -> None:
    """Replace the contents of a repeated numeric field with a 1-D array."""
    del field[:]
    field.extend(np.asarray(values).ravel().tolist())


def repeated_array(field, dtype=np.float64) -> np.ndarray:
    """A repeated numeric field as a 1-D numpy array."""
    return np.fromiter(field, dtype=dtype, count=len(field))
