"""Depth-camera backends (implement protocols.DepthCamera): a user's point-cloud file or directory of
frames, the Azure Kinect through pyk4a and Intel RealSense cameras through pyrealsense2.

Every backend returns (N, 3) float64 points in metres in the camera frame (OpenCV: x right, y down,
z forward) with invalid pixels dropped; ``capture_colored()`` adds (N, 3) uint8 RGB. The vendor SDKs'
own calibration turns depth into points. Open3D, pyk4a and pyrealsense2 are imported only when a
backend needs them. pyrealsense2 is in the ``hardware`` extra; pyk4a is not (it builds against the
Azure Kinect Sensor SDK): install that SDK, then ``pip install pyk4a`` by hand.
"""

from __future__ import annotations

import abc
import importlib
import logging
import math
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from prospect_flow.drivers._common import Device, MissingSDKError, import_sdk, requires_open
from prospect_flow.drivers.protocols import DepthCamera
from prospect_flow.errors import ConfigError, DriverError
from prospect_flow.runtime.config import Bound, check_bounds

__all__ = [
    "BACKENDS",
    "AzureKinect",
    "AzureKinectConfig",
    "ColoredDepthCamera",
    "FileCamera",
    "FileCameraConfig",
    "RealSense",
    "RealSenseConfig",
    "read_cloud",
]

log = logging.getLogger(__name__)


@runtime_checkable
class ColoredDepthCamera(DepthCamera, Protocol):
    """A depth camera that can also colour its points."""

    def capture_colored(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3) float64 m, rgb (N, 3) uint8), the same points as ``capture()``."""


class _Camera(Device, abc.ABC):
    """The shared logic: ``_grab`` returns one frame with invalid pixels dropped; the checks, the
    finite filter and the colour contract live here."""

    @requires_open
    def capture(self) -> np.ndarray:
        """(N, 3) float64 points in the camera frame, metres."""
        return self._checked(*self._grab(colored=False))[0]

    @requires_open
    def capture_colored(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3) float64 m, rgb (N, 3) uint8); DriverError if this source has no colour."""
        points, rgb = self._checked(*self._grab(colored=True))
        assert rgb is not None  # _grab(colored=True) raises instead
        return points, rgb

    @abc.abstractmethod
    def _grab(self, *, colored: bool) -> tuple[np.ndarray, np.ndarray | None, str]:
        """(points (N, 3) m, rgb (N, 3) uint8 or None, where they came from); colours if ``colored``."""

    @staticmethod
    def _checked(points: np.ndarray, rgb: np.ndarray | None, source: str) -> tuple[np.ndarray, np.ndarray | None]:
        if len(points) == 0:
            raise DriverError(f"{source}: no valid depth in the frame (is the object within range, the lens clear?)")
        keep = np.all(np.isfinite(points), axis=1)
        if not keep.any():
            raise DriverError(f"{source}: no finite points (all {len(points)} have NaN or inf coordinates)")
        if not keep.all():
            points = points[keep]
            rgb = rgb[keep] if rgb is not None else None
        return np.ascontiguousarray(points, dtype=np.float64), rgb


_CAPTURE_TIMEOUT_MS = Bound(hi=600_000, why="ten minutes")


def _positive(config: object, *names: str) -> None:
    for name in names:
        value = getattr(config, name)
        if not value > 0:
            raise ConfigError(f"{name}: must be positive, got {value!r}")


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


# --- a user's point cloud: a file, or a directory of frames ------------------------------------------

# suffix -> Open3D's format name; None: read with numpy
CLOUD_FORMATS: Mapping[str, str | None] = {
    ".ply": "ply",
    ".pcd": "pcd",
    ".xyz": "xyz",
    ".xyzn": "xyzn",
    ".xyzrgb": "xyzrgb",
    ".pts": "pts",
    ".npz": None,
    ".npy": None,
}


def _rgb8(colors: np.ndarray) -> np.ndarray:
    if colors.dtype == np.uint8:
        return colors
    return np.round(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.uint8)  # Open3D's colours: floats 0..1


def _read_open3d(path: Path, fmt: str) -> tuple[np.ndarray, np.ndarray | None]:
    import open3d as o3d  # a heavy import: only when a file is read

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(str(path), format=fmt)
    points = np.asarray(cloud.points, dtype=np.float64)
    if len(points) == 0:
        # Open3D returns an empty cloud rather than raising for a corrupt or foreign file.
        raise DriverError(f"{path}: Open3D read no points (not a valid {fmt.upper()} file, or a cloud without points)")
    rgb = _rgb8(np.asarray(cloud.colors)) if cloud.has_colors() else None
    return points, rgb


def _read_numpy(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.ndarray):
            points, colors = loaded, None
        else:
            with loaded:
                names = list(loaded.files)
                if "points" in names:
                    key = "points"
                elif len(names) == 1:
                    key = names[0]
                else:
                    raise DriverError(f"{path}: no array named 'points' among {names}")
                points = loaded[key]
                colors = loaded["colors"] if "colors" in names else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DriverError(f"{path}: not a readable {path.suffix.upper()[1:]} file ({_one_line(e)})") from e
    if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.number):
        raise DriverError(f"{path}: points have shape {points.shape} ({points.dtype}), expected (N, 3) numbers")
    if len(points) == 0:
        raise DriverError(f"{path}: the cloud has no points")
    rgb = None
    if colors is not None:
        if colors.shape != points.shape or not np.issubdtype(colors.dtype, np.number):
            raise DriverError(f"{path}: colors have shape {colors.shape}, expected {points.shape} like the points")
        rgb = _rgb8(colors)
    return points.astype(np.float64), rgb


def read_cloud(path: str | Path, *, scale_m: float = 1.0) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3) float64 × ``scale_m``, rgb (N, 3) uint8 or None) from a PLY, PCD, XYZ, XYZN,
    XYZRGB, PTS (Open3D), NPZ or NPY file (numpy: an array ``points`` (N, 3), or the file's only array;
    optional ``colors`` uint8 0..255 or floats 0..1). Points are as stored (NaN included); any
    unreadable, empty or wrongly shaped file is a one-line DriverError naming the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_FORMATS:
        raise DriverError(f"{path}: unknown point-cloud format {path.suffix!r} (readable: {', '.join(CLOUD_FORMATS)})")
    try:
        size = path.stat().st_size
    except OSError as e:
        raise DriverError(f"{path}: cannot read it ({e.strerror or _one_line(e)})") from e
    if not path.is_file():
        raise DriverError(f"{path}: not a file")
    if size == 0:
        raise DriverError(f"{path}: the file is empty")
    fmt = CLOUD_FORMATS[suffix]
    points, rgb = _read_numpy(path) if fmt is None else _read_open3d(path, fmt)
    return points * float(scale_m), rgb


@dataclass(frozen=True, slots=True)
class FileCameraConfig:
    """A point cloud from a file, or a directory of frames (a rig's ``[camera.file]``). Errors name
    the field; a rig prefixes its section."""

    path: str = ""  # a cloud file, or a directory of them; empty: must be set before the camera opens
    frames: str = "*"  # in a directory: the files matching this pattern, by name, one per capture
    scale_m: float = 1.0  # metres per file unit (a cloud in millimetres: 0.001)
    color: bool = False  # publish the file's colours with the cloud (an error if it has none)

    def __post_init__(self) -> None:
        if not self.frames or "/" in self.frames or "\\" in self.frames:
            raise ConfigError(f"frames: expected a file-name pattern such as '*.ply', got {self.frames!r}")
        if not (math.isfinite(self.scale_m) and self.scale_m > 0):
            raise ConfigError(f"scale_m: must be a positive number (metres per file unit), got {self.scale_m!r}")
        Bound(hi=1000.0, why="metres per file unit").check("scale_m", self.scale_m)


class FileCamera(_Camera):
    """A DepthCamera replaying a user's cloud: every capture returns the file's cloud again, or, for a
    directory, the next frame (files matching ``frames`` with a point-cloud suffix, sorted by name:
    zero-pad the numbers); after the last frame capture raises. Non-finite points are dropped."""

    def __init__(self, config: FileCameraConfig) -> None:
        self.config = config
        if not config.path:
            raise ConfigError("path: empty; set it to a point-cloud file or a directory of them")
        root = Path(config.path).expanduser()
        self._name = f"file camera {root}"
        self._frames: list[Path] | None = None
        self._cloud: tuple[np.ndarray, np.ndarray | None] | None = None
        self._taken = 0
        if root.is_dir():
            matches = sorted(p for p in root.glob(config.frames) if p.is_file())
            self._frames = [p for p in matches if p.suffix.lower() in CLOUD_FORMATS]
            if not self._frames:
                found = f" ({len(matches)} other files)" if matches else ""
                raise DriverError(f"{root}: no point-cloud files match {config.frames!r}{found}")
        else:
            self._cloud = read_cloud(root, scale_m=config.scale_m)  # read once: errors show at open
        self._root = root
        self._closed = False

    @property
    def frames_taken(self) -> int:
        """How many frames of the directory the captures have used (0 for a single file)."""
        return self._taken

    def _grab(self, *, colored: bool) -> tuple[np.ndarray, np.ndarray | None, str]:
        if self._frames is None:
            assert self._cloud is not None
            points, rgb = self._cloud
            source = self._root
        else:
            if self._taken >= len(self._frames):
                raise DriverError(f"no more frames in {self._root} ({self._taken} taken)")
            source = self._frames[self._taken]
            self._taken += 1
            points, rgb = read_cloud(source, scale_m=self.config.scale_m)
        if colored and rgb is None:
            raise DriverError(f"{source}: the cloud has no colours")
        return points.copy(), (rgb.copy() if colored and rgb is not None else None), str(source)

    def close(self) -> None:
        self._closed = True
        self._cloud = None


# --- Azure Kinect (pyk4a) -----------------------------------------------------------------------------

# depth modes that give depth, and their highest frame rate (Azure Kinect DK: WFOV unbinned tops at 15 fps)
AZURE_DEPTH_MODES: Mapping[str, int] = {
    "NFOV_2X2BINNED": 30,
    "NFOV_UNBINNED": 30,
    "WFOV_2X2BINNED": 30,
    "WFOV_UNBINNED": 15,
}
AZURE_COLOR_RESOLUTION = "RES_720P"  # colour is resampled into the depth image: 720p suffices


class K4ACapture(Protocol):
    """``pyk4a.PyK4ACapture``: the images used here (None when the capture lacks them)."""

    @property
    def depth_point_cloud(self) -> np.ndarray | None:
        """(H, W, 3) int16 millimetres in the depth camera frame, zeros where depth is invalid."""

    @property
    def transformed_color(self) -> np.ndarray | None:
        """(H, W, 4) uint8 BGRA, the colour image resampled into the depth camera."""


class K4ADevice(Protocol):
    """``pyk4a.PyK4A``."""

    def start(self) -> None: ...
    def stop(self) -> None: ...
    def get_capture(self, timeout: int = -1) -> K4ACapture: ...


class K4AAPI(Protocol):
    """The ``pyk4a`` module as used here (enums are looked up by member name)."""

    PyK4A: Callable[..., K4ADevice]
    Config: Callable[..., object]
    DepthMode: Mapping[str, object]
    ColorResolution: Mapping[str, object]
    ImageFormat: Mapping[str, object]
    FPS: Mapping[str, object]
    K4AException: type[Exception]
    K4ATimeoutException: type[Exception]


def _pyk4a() -> K4AAPI:
    try:
        return importlib.import_module("pyk4a")  # type: ignore[return-value]
    except ImportError as e:  # also when pyk4a is there but libk4a is not
        raise MissingSDKError(
            f"the Azure Kinect backend needs pyk4a, which is not installed or cannot load the Azure Kinect "
            f"Sensor SDK ({_one_line(e)}): install the SDK (libk4a1.4), then `pip install pyk4a` (not part of "
            "the hardware extra)"
        ) from e


@dataclass(frozen=True, slots=True)
class AzureKinectConfig:
    """An Azure Kinect DK (a rig's ``[camera.azure_kinect]``). Errors name the field; a rig prefixes
    its section."""

    device_id: int = 0  # index among the connected devices
    depth_mode: str = "NFOV_UNBINNED"  # one of AZURE_DEPTH_MODES
    color: bool = False  # also stream colour (for capture_colored)
    timeout_ms: int = 2000  # for one capture

    def __post_init__(self) -> None:
        if self.device_id < 0:
            raise ConfigError(f"device_id: must be 0 or more, got {self.device_id!r}")
        if self.depth_mode not in AZURE_DEPTH_MODES:
            raise ConfigError(f"depth_mode: expected one of {', '.join(AZURE_DEPTH_MODES)}, got {self.depth_mode!r}")
        _positive(self, "timeout_ms")
        check_bounds(self, {"device_id": Bound(hi=255), "timeout_ms": _CAPTURE_TIMEOUT_MS})


class AzureKinect(_Camera):
    """An Azure Kinect DK through pyk4a; a context manager. ``sdk`` replaces the pyk4a module (tests)."""

    def __init__(self, config: AzureKinectConfig, *, sdk: K4AAPI | None = None) -> None:
        self.config = config
        self._sdk = sdk if sdk is not None else _pyk4a()
        k4a = self._sdk
        self._name = f"Azure Kinect {config.device_id}"
        color = config.color
        fps = AZURE_DEPTH_MODES[config.depth_mode]
        settings = k4a.Config(
            depth_mode=k4a.DepthMode[config.depth_mode],
            color_resolution=k4a.ColorResolution[AZURE_COLOR_RESOLUTION if color else "OFF"],
            color_format=k4a.ImageFormat["COLOR_BGRA32"],  # transformed_color needs BGRA
            camera_fps=k4a.FPS[f"FPS_{fps}"],
            synchronized_images_only=color,  # the SDK refuses it with one camera off
        )
        self._dev = k4a.PyK4A(settings, device_id=config.device_id)
        try:
            self._dev.start()
        except k4a.K4AException as e:
            # pyk4a closes a half-opened device itself when the object goes.
            raise DriverError(
                f"cannot start {self._name} ({_one_line(e)}): check that it is plugged into USB 3 and powered, "
                "and that no other program (k4aviewer) holds it"
            ) from e
        self._closed = False

    def _grab(self, *, colored: bool) -> tuple[np.ndarray, np.ndarray | None, str]:
        if colored and not self.config.color:
            raise DriverError(f"{self._name}: colour is off; set color = true in its config")
        k4a, timeout = self._sdk, self.config.timeout_ms
        try:
            capture = self._dev.get_capture(timeout=timeout)
            cloud = capture.depth_point_cloud
            bgra = capture.transformed_color if colored else None
        except k4a.K4ATimeoutException as e:
            raise DriverError(f"{self._name}: no capture within {timeout} ms; check the cable and power") from e
        except k4a.K4AException as e:
            raise DriverError(f"{self._name}: capture failed ({_one_line(e)})") from e
        if cloud is None:
            raise DriverError(f"{self._name}: the capture has no depth image")
        cloud = np.asarray(cloud)
        if cloud.ndim != 3 or cloud.shape[2] != 3:
            raise DriverError(f"{self._name}: depth point cloud has shape {cloud.shape}, expected (H, W, 3)")
        flat = cloud.reshape(-1, 3)
        valid = flat[:, 2] != 0  # the SDK writes (0, 0, 0) where depth is invalid
        points = flat[valid].astype(np.float64) * 1e-3  # millimetres -> metres
        rgb = None
        if colored:
            if bgra is None:
                raise DriverError(f"{self._name}: the capture has no colour image")
            bgra = np.asarray(bgra)
            want = (*cloud.shape[:2], 4)
            if bgra.shape != want:
                raise DriverError(f"{self._name}: colour image has shape {bgra.shape}, expected {want}")
            rgb = np.ascontiguousarray(bgra.reshape(-1, 4)[valid][:, 2::-1], dtype=np.uint8)  # BGRA -> RGB
        return points, rgb, self._name

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._dev.stop()
        except self._sdk.K4AException as e:
            raise DriverError(f"{self._name}: stopping failed ({_one_line(e)})") from e


# --- Intel RealSense (pyrealsense2) -------------------------------------------------------------------


class RSFrame(Protocol):
    """``pyrealsense2.frame`` (depth or video); false when the frameset lacks it."""

    def __bool__(self) -> bool: ...
    def get_data(self) -> object: ...


class RSFrameset(Protocol):
    def get_depth_frame(self) -> RSFrame: ...
    def get_color_frame(self) -> RSFrame: ...


class RSPoints(Protocol):
    def get_vertices(self) -> object:
        """A buffer of N float3 (x, y, z) in metres, (0, 0, 0) where depth is invalid."""

    def get_texture_coordinates(self) -> object:
        """A buffer of N float2 (u, v) into the mapped colour frame, 0..1."""


class RSPointCloud(Protocol):
    def calculate(self, depth: RSFrame) -> RSPoints: ...
    def map_to(self, mapped: RSFrame) -> None: ...


class RSConfig(Protocol):
    def enable_device(self, serial: str) -> None: ...
    def enable_stream(self, stream: object, width: int, height: int, format: object, framerate: int) -> None: ...


class RSPipeline(Protocol):
    def start(self, config: RSConfig) -> object: ...
    def wait_for_frames(self, timeout_ms: int) -> RSFrameset: ...
    def stop(self) -> None: ...


class RSStreams(Protocol):
    depth: object
    color: object


class RSFormats(Protocol):
    z16: object
    rgb8: object


class RealSenseAPI(Protocol):
    """The ``pyrealsense2`` module as used here; its errors are RuntimeError."""

    pipeline: Callable[[], RSPipeline]
    config: Callable[[], RSConfig]
    pointcloud: Callable[[], RSPointCloud]
    stream: RSStreams
    format: RSFormats


def _pyrealsense2() -> RealSenseAPI:
    return import_sdk("pyrealsense2", package="pyrealsense2", device="RealSense camera")  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class RealSenseConfig:
    """An Intel RealSense depth camera (D4xx; a rig's ``[camera.realsense]``); the colour stream, if
    on, uses the same size and rate. Errors name the field; a rig prefixes its section."""

    serial: str = ""  # empty: the first RealSense found
    width: int = 640  # depth stream, pixels
    height: int = 480
    fps: int = 30
    color: bool = False  # also stream colour (for capture_colored)
    timeout_ms: int = 2000  # for one frameset

    def __post_init__(self) -> None:
        _positive(self, "width", "height", "fps", "timeout_ms")
        check_bounds(self, {"width": Bound(hi=4096), "height": Bound(hi=4096),
                            "fps": Bound(hi=1000, why="D4xx: 300 fps at most"), "timeout_ms": _CAPTURE_TIMEOUT_MS})


class RealSense(_Camera):
    """An Intel RealSense camera through pyrealsense2; a context manager. ``sdk`` replaces the
    pyrealsense2 module (tests). In ``capture_colored`` points outside the colour image are black."""

    def __init__(self, config: RealSenseConfig, *, sdk: RealSenseAPI | None = None) -> None:
        self.config = config
        rs = self._sdk = sdk if sdk is not None else _pyrealsense2()
        self._name = f"RealSense {config.serial}" if config.serial else "the first RealSense found"
        c = config
        try:
            settings = rs.config()
            if c.serial:
                settings.enable_device(c.serial)
            settings.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
            if c.color:
                settings.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
            self._pipeline = rs.pipeline()
            self._pipeline.start(settings)
        except RuntimeError as e:
            raise DriverError(
                f"cannot start {self._name} at {c.width}x{c.height} {c.fps} fps ({_one_line(e)}): check the USB 3 "
                "cable, the serial (rs-enumerate-devices) and that the camera supports this mode"
            ) from e
        self._pc = rs.pointcloud()
        self._closed = False

    def _grab(self, *, colored: bool) -> tuple[np.ndarray, np.ndarray | None, str]:
        if colored and not self.config.color:
            raise DriverError(f"{self._name}: colour is off; set color = true in its config")
        timeout = self.config.timeout_ms
        try:
            frames = self._pipeline.wait_for_frames(timeout)
        except RuntimeError as e:
            raise DriverError(f"{self._name}: no frames within {timeout} ms ({_one_line(e)})") from e
        try:
            depth = frames.get_depth_frame()
            if not depth:
                raise DriverError(f"{self._name}: the frameset has no depth frame")
            color = frames.get_color_frame() if colored else None
            if colored and not color:
                raise DriverError(f"{self._name}: the frameset has no colour frame")
            if color is not None:
                self._pc.map_to(color)
            cloud = self._pc.calculate(depth)
            vertices = np.asanyarray(cloud.get_vertices()).view(np.float32).reshape(-1, 3)
            uv = np.asanyarray(cloud.get_texture_coordinates()).view(np.float32).reshape(-1, 2) if colored else None
            image = np.asanyarray(color.get_data()) if color is not None else None
        except RuntimeError as e:
            raise DriverError(f"{self._name}: computing the point cloud failed ({_one_line(e)})") from e
        valid = vertices[:, 2] != 0  # (0, 0, 0) where depth is invalid
        points = vertices[valid].astype(np.float64)  # already metres: the SDK applies the depth scale
        rgb = None
        if uv is not None and image is not None:
            rgb = _sample(image, uv[valid], self._name)
        return points, rgb, self._name

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._pipeline.stop()
        except RuntimeError as e:
            raise DriverError(f"{self._name}: stopping the pipeline failed ({_one_line(e)})") from e


def _sample(image: np.ndarray, uv: np.ndarray, name: str) -> np.ndarray:
    """RGB at texture coordinates (u, v) 0..1 of an (H, W, 3) image; black outside it."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise DriverError(f"{name}: colour frame has shape {image.shape}, expected (H, W, 3) RGB")
    h, w = image.shape[:2]
    uv = np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)
    col = np.floor(uv[:, 0] * w).astype(np.int64)
    row = np.floor(uv[:, 1] * h).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    rgb = np.zeros((len(uv), 3), dtype=np.uint8)
    rgb[inside] = image[row[inside], col[inside]]
    return rgb


BACKENDS: Mapping[str, Callable[..., DepthCamera]] = {
    "file": FileCamera,
    "azure_kinect": AzureKinect,
    "realsense": RealSense,
}
