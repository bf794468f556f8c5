"""Depth-camera backends: FileCamera on files written here (Open3D's writer, numpy), the Azure Kinect
and RealSense drivers against stubs of pyk4a and pyrealsense2 (same attribute names and shapes)."""

from __future__ import annotations

import enum
import sys
import types

import numpy as np
import open3d as o3d
import pytest

from prospect_flow.drivers import protocols
from prospect_flow.drivers._common import DeviceClosedError, MissingSDKError
from prospect_flow.drivers.cameras import (
    BACKENDS,
    AzureKinect,
    AzureKinectConfig,
    ColoredDepthCamera,
    FileCamera,
    FileCameraConfig,
    RealSense,
    RealSenseConfig,
)
from prospect_flow.errors import ConfigError, DriverError

RNG = np.random.default_rng(7)
POINTS = RNG.uniform(-1.0, 1.0, (50, 3)) + [0.0, 0.0, 2.0]
RGB = RNG.integers(0, 256, (50, 3), dtype=np.uint8)


def write_o3d(path, points, rgb=None) -> None:
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if rgb is not None:
        cloud.colors = o3d.utility.Vector3dVector(rgb / 255.0)
    assert o3d.io.write_point_cloud(str(path), cloud)


def file_camera(path, **options) -> FileCamera:
    return FileCamera(FileCameraConfig(str(path), **options))


# --- FileCamera -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".xyzrgb", ".pts"])
def test_file_camera_reads_open3d_formats(tmp_path, suffix):
    path = tmp_path / f"cloud{suffix}"
    write_o3d(path, POINTS, RGB)  # XYZ stores no colours
    with file_camera(path) as cam:
        first = cam.capture()
        assert first.dtype == np.float64 and first.shape == POINTS.shape
        np.testing.assert_allclose(first, POINTS, atol=1e-6)  # ASCII formats keep 10 decimals, PCD float32
        first[:] = 0.0  # a single file gives the same cloud every time, never a view of the cache
        np.testing.assert_allclose(cam.capture(), POINTS, atol=1e-6)
        if suffix != ".xyz":
            np.testing.assert_array_equal(cam.capture_colored()[1], RGB)


def test_file_camera_reads_npz_and_scales_millimetres(tmp_path):
    np.savez(tmp_path / "named.npz", points=POINTS * 1000.0, other=np.zeros(4))
    np.savez(tmp_path / "single.npz", POINTS * 1000.0)  # one unnamed array (arr_0)
    np.save(tmp_path / "plain.npy", POINTS * 1000.0)
    for name in ("named.npz", "single.npz", "plain.npy"):
        with file_camera(tmp_path / name, scale_m=0.001) as cam:
            np.testing.assert_allclose(cam.capture(), POINTS, rtol=1e-12)
    write_o3d(tmp_path / "mm.ply", POINTS * 1000.0)
    with file_camera(tmp_path / "mm.ply", scale_m=0.001) as cam:
        np.testing.assert_allclose(cam.capture(), POINTS, atol=1e-9)


def test_file_camera_directory_gives_frames_in_name_order(tmp_path):
    # Written out of order, mixed formats, with a file that is not a cloud.
    np.savez(tmp_path / "frame_002.npz", points=POINTS[:30])
    write_o3d(tmp_path / "frame_000.ply", POINTS[:10])
    write_o3d(tmp_path / "frame_001.pcd", POINTS[:20])
    (tmp_path / "notes.txt").write_text("taken on the slab scene\n")
    with file_camera(tmp_path) as cam:
        assert [len(cam.capture()) for _ in range(3)] == [10, 20, 30]
        assert cam.frames_taken == 3
        with pytest.raises(DriverError, match=rf"^no more frames in {tmp_path} \(3 taken\)$"):
            cam.capture()
    with file_camera(tmp_path, frames="*.p?d") as cam:  # the pattern selects the PCD only
        assert len(cam.capture()) == 20
        with pytest.raises(DriverError, match=r"\(1 taken\)"):
            cam.capture()
    with pytest.raises(DriverError, match=r"no point-cloud files match '\*.txt' \(1 other files\)"):
        file_camera(tmp_path, frames="*.txt")


def test_file_camera_bad_files_are_one_line_driver_errors(tmp_path):
    (tmp_path / "empty.ply").write_bytes(b"")
    (tmp_path / "garbage.ply").write_bytes(RNG.integers(0, 256, 300, dtype=np.uint8).tobytes())
    (tmp_path / "garbage.npz").write_bytes(b"PK\x03\x04 not really a zip archive")
    (tmp_path / "text.xyz").write_text("hello world\nthis is not a cloud\n")
    (tmp_path / "cloud.txt").write_text("1 2 3\n")
    np.savez(tmp_path / "wide.npz", points=np.zeros((5, 4)))
    np.savez(tmp_path / "two.npz", a=POINTS, b=POINTS)
    np.savez(tmp_path / "none.npz", points=np.zeros((0, 3)))
    np.savez(tmp_path / "badrgb.npz", points=POINTS, colors=np.zeros((3, 3)))
    np.savez(tmp_path / "nan.npz", points=np.full((4, 3), np.nan))
    cases = {
        "missing.ply": "cannot read it \\(No such file or directory\\)",
        "empty.ply": "the file is empty",
        "garbage.ply": "Open3D read no points \\(not a valid PLY file",
        "text.xyz": "Open3D read no points \\(not a valid XYZ file",
        "garbage.npz": "not a readable NPZ file",
        "cloud.txt": "unknown point-cloud format '.txt'",
        "wide.npz": "points have shape \\(5, 4\\) \\(float64\\), expected \\(N, 3\\)",
        "two.npz": "no array named 'points' among \\['a', 'b'\\]",
        "none.npz": "the cloud has no points",
        "badrgb.npz": "colors have shape \\(3, 3\\), expected \\(50, 3\\)",
        "nan.npz": "no finite points \\(all 4 have NaN or inf coordinates\\)",
    }
    for name, message in cases.items():
        with pytest.raises(DriverError, match=message) as err:
            file_camera(tmp_path / name).capture()
        assert str(err.value).startswith(str(tmp_path / name)) and "\n" not in str(err.value), name
    # In a directory, a bad frame fails on its own capture, after the good ones.
    frames = tmp_path / "frames"
    frames.mkdir()
    np.savez(frames / "a.npz", points=POINTS)
    (frames / "b.ply").write_bytes(b"")
    with file_camera(frames) as cam:
        cam.capture()
        with pytest.raises(DriverError, match=rf"{frames / 'b.ply'}: the file is empty"):
            cam.capture()


def test_file_camera_drops_non_finite_points(tmp_path):
    bad = POINTS.copy()
    bad[[3, 17]] = np.nan
    bad[25, 1] = np.inf
    keep = np.ones(len(bad), bool)
    keep[[3, 17, 25]] = False
    np.savez(tmp_path / "holes.npz", points=bad, colors=RGB)
    write_o3d(tmp_path / "holes.ply", bad, RGB)
    for name in ("holes.npz", "holes.ply"):
        with file_camera(tmp_path / name) as cam:
            np.testing.assert_allclose(cam.capture(), POINTS[keep], atol=1e-6)
            points, rgb = cam.capture_colored()
            assert len(points) == len(rgb) == keep.sum()
            np.testing.assert_array_equal(rgb, RGB[keep])  # the colours stay with their points


def test_file_camera_colours(tmp_path):
    write_o3d(tmp_path / "coloured.ply", POINTS, RGB)
    np.savez(tmp_path / "floats.npz", points=POINTS, colors=RGB / 255.0)
    for name in ("coloured.ply", "floats.npz"):
        with file_camera(tmp_path / name) as cam:
            assert cam.capture().shape == (50, 3)  # capture() gives points only
            points, rgb = cam.capture_colored()
            assert rgb.dtype == np.uint8 and rgb.shape == (50, 3)
            np.testing.assert_allclose(points, POINTS, atol=1e-6)
            np.testing.assert_array_equal(rgb, RGB)
    write_o3d(tmp_path / "plain.xyz", POINTS)
    with file_camera(tmp_path / "plain.xyz") as cam:
        with pytest.raises(DriverError, match="plain.xyz: the cloud has no colours"):
            cam.capture_colored()


def test_file_camera_config_checks():
    assert FileCameraConfig() == FileCameraConfig("", "*", 1.0)
    with pytest.raises(ConfigError, match="^path: empty"):
        FileCamera(FileCameraConfig())
    with pytest.raises(ConfigError, match="^scale_m: must be a positive number"):
        FileCameraConfig("x.ply", scale_m=0.0)
    with pytest.raises(ConfigError, match="^scale_m:"):
        FileCameraConfig("x.ply", scale_m=float("nan"))
    with pytest.raises(ConfigError, match="^frames:"):
        FileCameraConfig("dir", frames="sub/*.ply")


# --- a stub of pyk4a ------------------------------------------------------------------------------------


def k4a_enum(name: str, *members: str) -> type[enum.IntEnum]:
    return enum.IntEnum(name, list(members), start=0)


class StubK4AException(Exception):
    pass


class StubK4ATimeoutException(StubK4AException):
    pass


class StubK4AConfig:
    def __init__(self, **settings) -> None:
        self.settings = settings


class StubK4ACapture:
    """pyk4a.PyK4ACapture: depth_point_cloud (H, W, 3) int16 mm, transformed_color (H, W, 4) BGRA."""

    def __init__(self, cloud_mm: np.ndarray, bgra: np.ndarray | None) -> None:
        self.depth_point_cloud = cloud_mm
        self.transformed_color = bgra


H, W = 4, 5


def kinect_frame(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cloud (H, W, 3) int16 mm with invalid pixels zeroed, bgra, valid mask)."""
    rng = np.random.default_rng(seed)
    cloud = rng.integers(-2000, 2000, (H, W, 3)).astype(np.int16)
    cloud[..., 2] = rng.integers(300, 4000, (H, W))
    valid = rng.random((H, W)) > 0.3
    cloud[~valid] = 0
    bgra = rng.integers(0, 256, (H, W, 4), dtype=np.uint8)
    return cloud, bgra, valid


class StubPyK4A:
    """pyk4a.PyK4A: start() opens (device 0 only), get_capture() hands out the queued captures."""

    made: list[StubPyK4A] = []

    def __init__(self, config: StubK4AConfig | None = None, device_id: int = 0, thread_safe: bool = True) -> None:
        self.config, self.device_id = config, device_id
        self.running = False
        self.stops = 0
        self.timeouts: list[int] = []
        self.queue: list[object] = []
        self.fail_stop = False
        StubPyK4A.made.append(self)

    def start(self) -> None:
        if self.device_id != 0:
            raise StubK4AException(f"Failed to open device {self.device_id}")
        self.running = True

    def stop(self) -> None:
        self.stops += 1
        self.running = False
        if self.fail_stop:
            raise StubK4AException("device_close failed")

    def get_capture(self, timeout: int = -1) -> StubK4ACapture:
        assert self.running
        self.timeouts.append(timeout)
        item = self.queue.pop(0) if self.queue else StubK4ATimeoutException()
        if isinstance(item, Exception):
            raise item
        return item


def stub_pyk4a() -> types.ModuleType:
    module = types.ModuleType("pyk4a")
    module.PyK4A, module.Config = StubPyK4A, StubK4AConfig
    module.K4AException, module.K4ATimeoutException = StubK4AException, StubK4ATimeoutException
    # member names as in pyk4a/config.py
    module.DepthMode = k4a_enum("DepthMode", "OFF", "NFOV_2X2BINNED", "NFOV_UNBINNED", "WFOV_2X2BINNED",
                                "WFOV_UNBINNED", "PASSIVE_IR")
    module.ColorResolution = k4a_enum("ColorResolution", "OFF", "RES_720P", "RES_1080P", "RES_1440P", "RES_1536P",
                                      "RES_2160P", "RES_3072P")
    module.ImageFormat = k4a_enum("ImageFormat", "COLOR_MJPG", "COLOR_NV12", "COLOR_YUY2", "COLOR_BGRA32", "DEPTH16")
    module.FPS = k4a_enum("FPS", "FPS_5", "FPS_15", "FPS_30")
    return module


def test_azure_kinect_points_in_metres_without_invalid_pixels():
    k4a = stub_pyk4a()
    with AzureKinect(AzureKinectConfig(timeout_ms=500), sdk=k4a) as cam:
        dev = StubPyK4A.made[-1]
        assert dev.running and dev.device_id == 0
        s = dev.config.settings
        assert s["depth_mode"] is k4a.DepthMode.NFOV_UNBINNED and s["camera_fps"] is k4a.FPS.FPS_30
        assert s["color_resolution"] is k4a.ColorResolution.OFF and s["synchronized_images_only"] is False
        cloud, _, valid = kinect_frame(1)
        dev.queue.append(StubK4ACapture(cloud, None))
        points = cam.capture()
        assert points.dtype == np.float64 and points.shape == (valid.sum(), 3)
        np.testing.assert_allclose(points, cloud[valid] / 1000.0)
        assert np.all(points[:, 2] > 0) and dev.timeouts == [500]
        with pytest.raises(DriverError, match="colour is off; set color = true"):
            cam.capture_colored()
    assert dev.stops == 1 and not dev.running
    cam.close()
    assert dev.stops == 1  # closing twice stops once
    with pytest.raises(DeviceClosedError):
        cam.capture()


def test_azure_kinect_colour_and_settings():
    k4a = stub_pyk4a()
    with AzureKinect(AzureKinectConfig(depth_mode="WFOV_UNBINNED", color=True), sdk=k4a) as cam:
        dev = StubPyK4A.made[-1]
        s = dev.config.settings
        assert s["depth_mode"] is k4a.DepthMode.WFOV_UNBINNED and s["camera_fps"] is k4a.FPS.FPS_15
        assert s["color_resolution"] is k4a.ColorResolution.RES_720P and s["synchronized_images_only"] is True
        assert s["color_format"] is k4a.ImageFormat.COLOR_BGRA32
        cloud, bgra, valid = kinect_frame(2)
        dev.queue.append(StubK4ACapture(cloud, bgra))
        points, rgb = cam.capture_colored()
        np.testing.assert_allclose(points, cloud[valid] / 1000.0)
        assert rgb.dtype == np.uint8
        np.testing.assert_array_equal(rgb, bgra[valid][:, [2, 1, 0]])  # BGRA -> RGB
        dev.queue.append(StubK4ACapture(cloud, None))
        with pytest.raises(DriverError, match="the capture has no colour image"):
            cam.capture_colored()


def test_azure_kinect_faults_are_driver_errors():
    k4a = stub_pyk4a()
    with pytest.raises(DriverError, match="cannot start Azure Kinect 3 \\(Failed to open device 3\\): check"):
        AzureKinect(AzureKinectConfig(device_id=3), sdk=k4a)
    with AzureKinect(AzureKinectConfig(timeout_ms=250), sdk=k4a) as cam:
        dev = StubPyK4A.made[-1]
        with pytest.raises(DriverError, match="Azure Kinect 0: no capture within 250 ms"):
            cam.capture()  # an empty queue: the stub times out
        dev.queue.append(StubK4AException("capture failed"))
        with pytest.raises(DriverError, match="capture failed \\(capture failed\\)"):
            cam.capture()
        dev.queue.append(StubK4ACapture(None, None))
        with pytest.raises(DriverError, match="the capture has no depth image"):
            cam.capture()
        dev.queue.append(StubK4ACapture(np.zeros((H, W, 3), np.int16), None))
        with pytest.raises(DriverError, match="Azure Kinect 0: no valid depth in the frame"):
            cam.capture()  # every pixel invalid: an error, never an empty cloud
    assert dev.stops == 1
    cam2 = AzureKinect(AzureKinectConfig(), sdk=k4a)
    StubPyK4A.made[-1].fail_stop = True
    with pytest.raises(DriverError, match="stopping failed \\(device_close failed\\)"):
        cam2.close()


def test_azure_kinect_config_checks():
    assert AzureKinectConfig() == AzureKinectConfig(0, "NFOV_UNBINNED", False, 2000)
    with pytest.raises(ConfigError, match="^depth_mode: expected one of NFOV_2X2BINNED, NFOV_UNBINNED"):
        AzureKinectConfig(depth_mode="PASSIVE_IR")
    with pytest.raises(ConfigError, match="^device_id:"):
        AzureKinectConfig(device_id=-1)
    with pytest.raises(ConfigError, match="^timeout_ms: must be positive"):
        AzureKinectConfig(timeout_ms=0)


# --- a stub of pyrealsense2 -----------------------------------------------------------------------------

FLOAT3 = np.dtype([("f0", "<f4"), ("f1", "<f4"), ("f2", "<f4")])  # rs.vertex as numpy sees its buffer
FLOAT2 = np.dtype([("f0", "<f4"), ("f1", "<f4")])  # rs.texture_coordinate


class StubFrame:
    def __init__(self, data: np.ndarray | None, uv: np.ndarray | None = None) -> None:
        self.data = data
        self.uv = uv  # a depth frame: where its pixels land in the colour image

    def __bool__(self) -> bool:
        return self.data is not None

    def get_data(self) -> np.ndarray:
        assert self.data is not None
        return self.data


class StubFrameset:
    def __init__(self, vertices: np.ndarray | None, uv: np.ndarray | None = None, image: np.ndarray | None = None):
        self.vertices, self.uv, self.image = vertices, uv, image

    def get_depth_frame(self) -> StubFrame:
        return StubFrame(self.vertices, self.uv)

    def get_color_frame(self) -> StubFrame:
        return StubFrame(self.image)


class StubPoints:
    def __init__(self, vertices: np.ndarray, uv: np.ndarray | None) -> None:
        self.vertices, self.uv = vertices, uv

    def get_vertices(self) -> np.ndarray:
        return np.ascontiguousarray(self.vertices, dtype=np.float32).view(FLOAT3).reshape(-1)

    def get_texture_coordinates(self) -> np.ndarray:
        assert self.uv is not None, "texture coordinates asked for without a colour frame"
        return np.ascontiguousarray(self.uv, dtype=np.float32).view(FLOAT2).reshape(-1)


class StubPointCloud:
    def __init__(self) -> None:
        self.mapped: StubFrame | None = None

    def map_to(self, mapped: StubFrame) -> None:
        self.mapped = mapped

    def calculate(self, depth: StubFrame) -> StubPoints:
        return StubPoints(depth.get_data(), depth.uv if self.mapped is not None else None)


class StubRSConfig:
    def __init__(self) -> None:
        self.device: str | None = None
        self.streams: list[tuple] = []

    def enable_device(self, serial: str) -> None:
        self.device = serial

    def enable_stream(self, stream, width, height, format, framerate) -> None:
        self.streams.append((stream, width, height, format, framerate))


class StubPipeline:
    made: list[StubPipeline] = []

    def __init__(self) -> None:
        self.config: StubRSConfig | None = None
        self.running = False
        self.stops = 0
        self.timeouts: list[int] = []
        self.queue: list[object] = []
        StubPipeline.made.append(self)

    def start(self, config: StubRSConfig) -> object:
        if config.device == "absent":
            raise RuntimeError("No device connected")
        self.config, self.running = config, True
        return object()

    def wait_for_frames(self, timeout_ms: int = 5000) -> StubFrameset:
        assert self.running
        self.timeouts.append(timeout_ms)
        item = self.queue.pop(0) if self.queue else RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        if isinstance(item, Exception):
            raise item
        return item

    def stop(self) -> None:
        if not self.running:
            raise RuntimeError("stop() cannot be called before start()")
        self.stops += 1
        self.running = False


def stub_pyrealsense2() -> types.ModuleType:
    module = types.ModuleType("pyrealsense2")
    module.pipeline, module.config, module.pointcloud = StubPipeline, StubRSConfig, StubPointCloud
    module.stream = types.SimpleNamespace(depth="stream.depth", color="stream.color")
    module.format = types.SimpleNamespace(z16="format.z16", rgb8="format.rgb8")
    return module


def realsense_frame(n: int = 40, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n, 3) float32 m with invalid ones zeroed, valid mask)."""
    rng = np.random.default_rng(seed)
    vertices = rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32)
    vertices[:, 2] += 1.0
    valid = rng.random(n) > 0.25
    vertices[~valid] = 0.0
    return vertices, valid


def test_realsense_points_without_invalid_vertices():
    rs = stub_pyrealsense2()
    config = RealSenseConfig(serial="123456789012", width=848, height=480, fps=15, timeout_ms=700)
    with RealSense(config, sdk=rs) as cam:
        pipe = StubPipeline.made[-1]
        assert pipe.config.device == "123456789012"
        assert pipe.config.streams == [("stream.depth", 848, 480, "format.z16", 15)]
        vertices, valid = realsense_frame()
        pipe.queue.append(StubFrameset(vertices))
        points = cam.capture()
        assert points.dtype == np.float64 and points.shape == (valid.sum(), 3)
        np.testing.assert_array_equal(points, vertices[valid].astype(np.float64))  # metres as the SDK gives them
        assert pipe.timeouts == [700]
        with pytest.raises(DriverError, match="colour is off"):
            cam.capture_colored()
    assert pipe.stops == 1 and not pipe.running
    cam.close()
    assert pipe.stops == 1
    with pytest.raises(DeviceClosedError):
        cam.capture()


def test_realsense_colour_from_texture_coordinates():
    rs = stub_pyrealsense2()
    with RealSense(RealSenseConfig(color=True, width=4, height=3), sdk=rs) as cam:
        pipe = StubPipeline.made[-1]
        assert pipe.config.device is None  # serial "": the first camera found
        assert pipe.config.streams[1] == ("stream.color", 4, 3, "format.rgb8", 30)
        image = np.arange(3 * 4 * 3, dtype=np.uint8).reshape(3, 4, 3)
        vertices = np.array([[0.1, 0.2, 1.0], [0.0, 0.0, 0.0], [0.3, 0.1, 2.0], [0.2, 0.2, 1.5]], np.float32)
        # pixel (row 0, col 0); an invalid vertex; pixel (row 2, col 3); outside the colour image
        uv = np.array([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9], [1.2, 0.5]], np.float32)
        pipe.queue.append(StubFrameset(vertices, uv, image))
        points, rgb = cam.capture_colored()
        np.testing.assert_allclose(points, vertices[[0, 2, 3]])
        np.testing.assert_array_equal(rgb, [image[0, 0], image[2, 3], [0, 0, 0]])
        assert rgb.dtype == np.uint8
        pipe.queue.append(StubFrameset(vertices, uv, None))
        with pytest.raises(DriverError, match="the frameset has no colour frame"):
            cam.capture_colored()


def test_realsense_faults_are_driver_errors():
    rs = stub_pyrealsense2()
    with pytest.raises(DriverError, match="cannot start RealSense absent at 640x480 30 fps \\(No device connected\\)"):
        RealSense(RealSenseConfig(serial="absent"), sdk=rs)
    with RealSense(RealSenseConfig(timeout_ms=100), sdk=rs) as cam:
        pipe = StubPipeline.made[-1]
        with pytest.raises(DriverError, match="the first RealSense found: no frames within 100 ms \\(Frame didn't"):
            cam.capture()
        pipe.queue.append(StubFrameset(None))
        with pytest.raises(DriverError, match="the frameset has no depth frame"):
            cam.capture()
        pipe.queue.append(StubFrameset(np.zeros((10, 3), np.float32)))
        with pytest.raises(DriverError, match="no valid depth in the frame"):
            cam.capture()
    assert pipe.stops == 1


def test_realsense_stop_failure_is_a_driver_error():
    cam = RealSense(RealSenseConfig(), sdk=stub_pyrealsense2())
    StubPipeline.made[-1].running = False
    with pytest.raises(DriverError, match="stopping the pipeline failed \\(stop\\(\\) cannot be called"):
        cam.close()


def test_realsense_config_checks():
    assert RealSenseConfig() == RealSenseConfig("", 640, 480, 30, False, 2000)
    for name in ("width", "height", "fps", "timeout_ms"):
        with pytest.raises(ConfigError, match=f"^{name}: must be positive"):
            RealSenseConfig(**{name: 0})


# --- every backend -------------------------------------------------------------------------------------


def test_missing_sdks_name_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyk4a", None)
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(MissingSDKError, match="needs pyk4a.*Azure Kinect Sensor SDK.*`pip install pyk4a`"):
        AzureKinect(AzureKinectConfig())
    with pytest.raises(MissingSDKError, match=r"needs pyrealsense2 .*pip install prospect-flow\[hardware\]"):
        RealSense(RealSenseConfig())
    # With modules of those names present, the drivers use them.
    monkeypatch.setitem(sys.modules, "pyk4a", stub_pyk4a())
    monkeypatch.setitem(sys.modules, "pyrealsense2", stub_pyrealsense2())
    with AzureKinect(AzureKinectConfig()), RealSense(RealSenseConfig()):
        assert StubPyK4A.made[-1].running and StubPipeline.made[-1].running


@pytest.fixture(params=sorted(BACKENDS))
def camera(request, tmp_path):
    if request.param == "file":
        write_o3d(tmp_path / "c.ply", POINTS, RGB)
        cam = FileCamera(FileCameraConfig(str(tmp_path / "c.ply")))
    elif request.param == "azure_kinect":
        cam = AzureKinect(AzureKinectConfig(color=True), sdk=stub_pyk4a())
        StubPyK4A.made[-1].queue = [StubK4ACapture(*kinect_frame(i)[:2]) for i in range(2)]
    else:
        cam = RealSense(RealSenseConfig(color=True), sdk=stub_pyrealsense2())
        vertices, _ = realsense_frame()
        image = np.zeros((2, 2, 3), np.uint8)
        uv = np.full((len(vertices), 2), 0.5, np.float32)
        StubPipeline.made[-1].queue = [StubFrameset(vertices, uv, image)] * 2
    yield cam
    cam.close()


def test_contract(camera):
    assert isinstance(camera, protocols.DepthCamera) and isinstance(camera, ColoredDepthCamera)
    points = camera.capture()
    assert points.dtype == np.float64 and points.ndim == 2 and points.shape[1] == 3 and len(points) > 0
    assert np.all(np.isfinite(points))
    points, rgb = camera.capture_colored()
    assert rgb.dtype == np.uint8 and rgb.shape == points.shape
    camera.close()
    camera.close()
    assert camera.closed
    with pytest.raises(DriverError):
        camera.capture()
