"""The depth camera as a device of the scan document: its section and transform check, the graph the
backends give, a scan whose cloud comes from a user's file, and `prospect plan` on that file."""

import subprocess
import sys

import numpy as np
import pytest

from prospect_flow import topics
from prospect_flow.apps.scan import run_scan
from prospect_flow.errors import ConfigError
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import cloud_points
from prospect_flow.rig.document import ScanDocument, default_document, document_from_recording
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.runtime.recording.reader import RecordingReader

IDENTITY = "[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
CENTRE = np.array([0.30, 0.0])
RADIUS = 0.04


@pytest.mark.parametrize(
    ("to_base", "message"),
    [
        (None, "camera.to_base: required with backend 'file'"),
        ("[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", "not orthonormal"),
        ("[[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]", "reflection"),
        ("[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]", "last row must be [0, 0, 0, 1]"),
        ("[[1, 0, 0], [0, 1, 0], [0, 0, 1]]", "camera.to_base[0]: expected 4 values"),
    ],
)
def test_the_camera_transform_must_be_a_proper_rigid_transform(to_base, message):
    text = "[camera]\nbackend = 'file'\n" + (f"to_base = {to_base}\n" if to_base else "")
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        ScanDocument.from_toml(text, source="scan.toml")


def test_the_graph_follows_the_backends():
    assert default_document().names()[0] == "sim"
    doc = ScanDocument.from_toml(f"[camera]\nbackend = 'file'\nto_base = {IDENTITY}\n")
    assert doc.names() == ("camera", "sim", "kinematics", "planner", "calibrator", "annotator", "sequencer")
    host = doc.host("sim", InProcessBus())
    try:  # the sim node holds only the simulated devices: the camera request is the camera node's
        assert topics.CAMERA_REQUEST.key not in host.inputs and topics.CAMERA_POINTS.key not in host.outputs
        assert topics.SPECTRUM_REQUEST.key in host.inputs and topics.SERVO_COMMAND.key in host.inputs
        assert host.info().inputs == list(host.inputs)
    finally:
        host.close()
    hardware = ScanDocument.from_toml("[servo]\nbackend = 'dynamixel'\n")
    assert hardware.names()[:2] == ("servo", "sim")


def _dome(path, *, seed=0):
    """A 4 cm dome on a table, in the arm base frame (metres), written as PLY by Open3D."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.15, 0.15, size=(40_000, 2))
    table = xy[np.linalg.norm(xy, axis=1) > RADIUS]
    theta = rng.uniform(0, 2 * np.pi, 20_000)
    z = rng.uniform(0.0, 1.0, 20_000) * RADIUS  # uniform in z: uniform on the sphere's area
    r = np.sqrt(RADIUS**2 - z**2)
    dome = np.column_stack([r * np.cos(theta), r * np.sin(theta), z])
    points = np.vstack([np.column_stack([table, np.zeros(len(table))]), dome])
    points[:, :2] += CENTRE
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    assert o3d.io.write_point_cloud(str(path), cloud)
    return points


def _file_document(cloud):
    doc = ScanDocument.from_toml(
        f"[scan]\nid = 'file-camera'\n[sim]\nscene = 'checker'\nn_points = 100000\n"
        f"[camera]\nbackend = 'file'\nto_base = {IDENTITY}\n[camera.file]\npath = '{cloud}'\n"
    )
    return doc.with_overrides({"planner": {"voxel_m": "0.03"}, "sequencer": {"max_viewpoints": "3"}}).resolved()


@pytest.fixture(scope="module")
def file_scan(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("file-camera")
    cloud = tmp / "dome.ply"
    points = _dome(cloud)
    res = run_scan(tmp / "scan", document=_file_document(cloud), in_process=True, view=False, log=lambda s: None)
    return cloud, points, res


def _viewpoints(plan: pb.ViewpointPlan) -> list[bytes]:
    out = []
    for vp in plan.viewpoints:
        vp = pb.Viewpoint.FromString(vp.SerializeToString())
        vp.ClearField("header")
        out.append(vp.SerializeToString())
    return out


def test_a_file_camera_scan_plans_on_the_users_cloud(file_scan):
    cloud, points, res = file_scan
    assert res.finished and res.planned > 0
    with RecordingReader(res.recording) as reader:
        doc = document_from_recording(reader.metadata(), source="file scan")
        infos = reader.node_infos()
        plan = next(m.envelope.decode() for m in reader.messages([topics.PLAN.key]))
        camera = next(m.envelope.decode() for m in reader.messages([topics.CAMERA_POINTS.key]))
        tfs = [m.envelope.decode() for m in reader.messages([topics.TF.key])]
    assert doc.rig.camera.file.path == str(cloud)
    assert "camera" in infos and topics.CAMERA_REQUEST.key not in infos["sim"].inputs
    np.testing.assert_allclose(cloud_points(camera), points, atol=1e-6)  # PLY stores float64; the pose is identity
    assert any(t.parent_frame_id == "base" and t.child_frame_id == "camera" for t in tfs)
    surface = np.array([[v.surface_point.x, v.surface_point.y, v.surface_point.z] for v in plan.viewpoints])
    on_dome = np.linalg.norm(surface - [*CENTRE, 0.0], axis=1)
    assert np.all(np.abs(on_dome - RADIUS) < 0.01)  # the planner planned on the file's object, not the sim's


def test_prospect_plan_on_the_same_file_gives_the_same_plan(file_scan, tmp_path):
    cloud, _, res = file_scan
    config = tmp_path / "scan.toml"
    with RecordingReader(res.recording) as reader:
        doc = document_from_recording(reader.metadata(), source="file scan")
        scanned = next(m.envelope.decode() for m in reader.messages([topics.PLAN.key]))
    config.write_text(doc.to_toml())
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "plan", str(cloud), "--config", str(config),
                          "--out", str(tmp_path / "plan"), "--no-view"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"planned {scanned.viewpoints and sum(v.feasible for v in scanned.viewpoints)} viewpoints" in out.stdout
    with RecordingReader(tmp_path / "plan" / "plan.mcap") as reader:
        planned = next(m.envelope.decode() for m in reader.messages([topics.PLAN.key]))
    assert _viewpoints(planned) == _viewpoints(scanned) and planned.coverage == scanned.coverage


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.ply", "--to-base", "identity"], "missing.ply: no such file or directory"),
        (["EMPTY", "--to-base", "identity"], "empty"),
        (["EMPTY"], "camera -> arm base transform is unknown"),
        (["EMPTY", "--to-base", "1 2 3"], "--to-base: expected 16 numbers"),
    ],
)
def test_prospect_plan_gives_one_line_errors(tmp_path, args, message):
    empty = tmp_path / "empty.ply"
    empty.write_text("")
    args = [str(empty) if a == "EMPTY" else str(tmp_path / a) if a.endswith(".ply") else a for a in args]
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "plan", *args, "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    (line,) = out.stderr.strip().splitlines()
    assert message in line


def test_a_coloured_cloud_keeps_its_colours_on_the_bus(tmp_path):
    import open3d as o3d

    from prospect_flow.messages.geometry import cloud_colors

    rng = np.random.default_rng(1)
    points = rng.uniform(-0.1, 0.1, size=(500, 3))
    rgb = rng.integers(0, 256, size=(500, 3), dtype=np.uint8)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.colors = o3d.utility.Vector3dVector(rgb / 255.0)
    assert o3d.io.write_point_cloud(str(tmp_path / "c.ply"), cloud)
    for color in (True, False):
        doc = ScanDocument.from_toml(f"[camera]\nbackend = 'file'\nto_base = {IDENTITY}\n[camera.file]\n"
                                     f"path = '{tmp_path / 'c.ply'}'\ncolor = {str(color).lower()}\n")
        bus = InProcessBus()
        got = []
        bus.subscribe(topics.CAMERA_POINTS.key, lambda env, got=got: got.append(env.decode()))
        host = doc.host("camera", bus)
        try:
            bus.publish(topics.CAMERA_REQUEST.key, pb.CameraRequest(request_id=1))
            bus.run_until_idle()
        finally:
            host.close()
        (msg,) = got
        np.testing.assert_allclose(cloud_points(msg), points, atol=1e-9)
        if color:
            np.testing.assert_array_equal(cloud_colors(msg), rgb)
            assert {f.name for f in msg.fields} >= {"red", "green", "blue", "alpha"}
        else:
            assert cloud_colors(msg) is None and msg.point_stride == 24
