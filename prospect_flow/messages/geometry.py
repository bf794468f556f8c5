"""numpy <-> Foxglove geometry: point clouds (packed float64 xyz), poses, transforms. Bit-exact."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from scipy.spatial.transform import Rotation

from prospect_flow.errors import MessageError

_TYPES = {PackedElementField.FLOAT32: "<f4", PackedElementField.FLOAT64: "<f8"}


def set_stamp(timestamp, stamp_ns: int) -> None:
    timestamp.seconds, timestamp.nanos = divmod(int(stamp_ns), 1_000_000_000)


_RGBA = ("red", "green", "blue", "alpha")


def point_cloud(points: np.ndarray, *, stamp_ns: int, frame_id: str, colors: np.ndarray | None = None,
                fields: Mapping[str, np.ndarray] | None = None) -> PointCloud:
    """(N, 3) metres -> foxglove.PointCloud with float64 x, y, z (Foxglove and Rerun render it); with
    `colors` ((N, 3) uint8 RGB) uint8 red, green, blue, alpha fields (Foxglove's separate-field RGBA
    colour mode); with `fields` (name -> (N,) values) a float32 field each, after them (Foxglove colours
    a point by any of them)."""
    pts = np.ascontiguousarray(points, dtype="<f8")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MessageError(f"point cloud must be (N, 3), got {pts.shape}")
    layout = [("xyz", "<f8", 3)]
    if colors is not None:
        rgb = np.asarray(colors)
        if rgb.shape != pts.shape or rgb.dtype != np.uint8:
            raise MessageError(f"point colours must be (N, 3) uint8 like the points {pts.shape}, got {rgb.dtype} "
                               f"{rgb.shape}")
        layout.append(("rgba", "u1", 4))
    extra = dict(fields or {})
    for name, values in extra.items():
        if np.shape(values) != (len(pts),):
            raise MessageError(f"point field {name!r} must be ({len(pts)},), got {np.shape(values)}")
        if name in ("x", "y", "z", *_RGBA) or not name:
            raise MessageError(f"point field name {name!r} is taken or empty")
    layout += [(f"f{i}", "<f4") for i in range(len(extra))]
    packed = np.zeros(len(pts), dtype=layout)
    packed["xyz"] = pts
    if colors is not None:
        packed["rgba"][:, :3], packed["rgba"][:, 3] = rgb, 255
    for i, values in enumerate(extra.values()):
        packed[f"f{i}"] = np.asarray(values, dtype=np.float32)
    msg = PointCloud(frame_id=frame_id, point_stride=packed.dtype.itemsize, data=packed.tobytes())
    set_stamp(msg.timestamp, stamp_ns)
    msg.pose.position.SetInParent()  # the origin, present: a pose without a position is no pose (rerun rrd verify)
    msg.pose.orientation.w = 1.0
    for i, name in enumerate("xyz"):
        msg.fields.add(name=name, offset=8 * i, type=PackedElementField.FLOAT64)
    if colors is not None:
        for i, name in enumerate(_RGBA):
            msg.fields.add(name=name, offset=24 + i, type=PackedElementField.UINT8)
    for i, name in enumerate(extra):
        msg.fields.add(name=name, offset=packed.dtype.fields[f"f{i}"][1], type=PackedElementField.FLOAT32)
    return msg


def cloud_field(msg: PointCloud, name: str) -> np.ndarray:
    """One float32 or float64 field of a foxglove.PointCloud as (N,) float64."""
    fields = {f.name: f for f in msg.fields}
    f = fields.get(name)
    dtype = _TYPES.get(f.type) if f is not None else None
    if dtype is None or msg.point_stride <= 0 or f.offset + np.dtype(dtype).itemsize > msg.point_stride:
        raise MessageError(f"point cloud has no float field {name!r}")
    n = len(msg.data) // msg.point_stride
    raw = np.frombuffer(msg.data, dtype=np.uint8)[: n * msg.point_stride].reshape(n, msg.point_stride)
    return raw[:, f.offset:f.offset + np.dtype(dtype).itemsize].copy().view(dtype)[:, 0].astype(np.float64)


def cloud_colors(msg: PointCloud) -> np.ndarray | None:
    """The (N, 3) uint8 RGB of a foxglove.PointCloud with uint8 red, green, blue fields, else None."""
    fields = {f.name: f for f in msg.fields}
    if not all(name in fields and fields[name].type == PackedElementField.UINT8 for name in _RGBA[:3]):
        return None
    n = len(msg.data) // msg.point_stride if msg.point_stride > 0 else 0
    raw = np.frombuffer(msg.data, dtype=np.uint8)[: n * msg.point_stride].reshape(n, msg.point_stride)
    offsets = [fields[name].offset for name in _RGBA[:3]]
    if max(offsets) >= msg.point_stride:
        raise MessageError("point cloud colour field beyond the point stride")
    return raw[:, offsets].copy()


def cloud_points(msg: PointCloud) -> np.ndarray:
    """x, y, z of a foxglove.PointCloud (float32 or float64 fields, any stride) as (N, 3) float64."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields) or msg.point_stride <= 0:
        raise MessageError("point cloud needs x, y, z fields and a positive point_stride")
    n, rest = divmod(len(msg.data), msg.point_stride)
    if rest:
        raise MessageError(f"point cloud data ({len(msg.data)} B) is not a multiple of its stride {msg.point_stride}")
    raw = np.frombuffer(msg.data, dtype=np.uint8).reshape(n, msg.point_stride)
    out = np.empty((n, 3))
    for i, name in enumerate("xyz"):
        f = fields[name]
        dtype = _TYPES.get(f.type)
        if dtype is None or f.offset + np.dtype(dtype).itemsize > msg.point_stride:
            raise MessageError(f"point cloud field {name}: unsupported type {f.type} or offset {f.offset}")
        out[:, i] = raw[:, f.offset:f.offset + np.dtype(dtype).itemsize].copy().view(dtype)[:, 0]
    return out


def cloud_points_in_frame(msg: PointCloud) -> np.ndarray:
    """The points expressed in `frame_id`: `msg.pose` (the cloud's origin in that frame) applied."""
    translation, rotation = from_pose(msg.pose)
    return cloud_points(msg) @ rotation.T + translation


def to_pose(translation: np.ndarray, rotation: np.ndarray, out: Pose | None = None) -> Pose:
    """(3,) metres and a (3, 3) rotation -> foxglove.Pose."""
    pose = out if out is not None else Pose()
    t = np.asarray(translation, dtype=float)
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in t)
    x, y, z, w = Rotation.from_matrix(np.asarray(rotation, dtype=float)).as_quat()
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w
    return pose


def from_pose(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """foxglove.Pose -> ((3,) metres, (3, 3) rotation); an all-zero quaternion is identity."""
    p, q = pose.position, pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w])
    if not np.any(quat):
        quat = np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([p.x, p.y, p.z]), Rotation.from_quat(quat).as_matrix()


def frame_transform(parent: str, child: str, translation, rotation, *, stamp_ns: int) -> FrameTransform:
    msg = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    set_stamp(msg.timestamp, stamp_ns)
    pose = to_pose(translation, rotation)
    msg.translation.CopyFrom(pose.position)
    msg.rotation.CopyFrom(pose.orientation)
    return msg
