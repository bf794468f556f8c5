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


MAX_ARRAY_ELEMENTS = 1 << 28  # 2 GiB of float64: more than any message of this project carries
MAX_ARRAY_DIMS = 32


def from_ndarray(msg: pb.NdArray, *, max_elements: int = MAX_ARRAY_ELEMENTS) -> np.ndarray:
    """Unpack an NdArray (a read-only view on the message bytes is copied to a writable array).

    The shape is checked before anything is allocated: its element count (exact, never wrapping)
    must be what the payload holds and at most `max_elements`."""
    if msg.dtype not in _ALLOWED:
        raise MessageError(f"NdArray has unsupported dtype {msg.dtype!r}")
    dtype = np.dtype(msg.dtype)
    shape = tuple(int(s) for s in msg.shape)
    if len(shape) > MAX_ARRAY_DIMS:
        raise MessageError(f"NdArray has {len(shape)} dimensions, at most {MAX_ARRAY_DIMS} are supported")
    count = 1
    for s in shape:
        count *= s  # Python ints: [2**32, 2**32] is 2**64 elements, not 0
    if count > max_elements:
        raise MessageError(f"NdArray shape {list(shape)} holds {count} elements, over the limit of {max_elements}")
    expected = count * dtype.itemsize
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
