"""The Rerun view is built from a recording and read back with rerun.chunk.RrdReader."""

from collections import Counter

import numpy as np
import rerun.chunk as rc
from conftest import ROOT, prospect

from prospect_flow import topics
from prospect_flow.messages import pb, set_repeated
from prospect_flow.messages.geometry import point_cloud, to_pose
from prospect_flow.runtime.recording import McapWriter
from prospect_flow.spectral.cloud4d import SpectralCloud, to_message
from prospect_flow.viz.rerun_view import UNOBSERVED_RGB, build_view, pseudo_colour


def _rows(rrd) -> Counter:
    rows: Counter = Counter()
    for chunk in rc.RrdReader(rrd).store().stream():
        rows[str(chunk.entity_path)] += chunk.num_rows
    return rows


def test_view_of_a_scan_like_recording(tmp_path):
    mcap, rrd = tmp_path / "scan.mcap", tmp_path / "scan.rrd"
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3)) * 0.05
    wl = np.linspace(500, 1100, 32)
    cloud = SpectralCloud(pts, wavelengths_nm=wl)
    with McapWriter(mcap) as w:
        w.write_message(topics.OBJECT_CLOUD.key, point_cloud(pts, stamp_ns=1, frame_id="base"), 1)
        plan = pb.ViewpointPlan(scan_distance_m=0.03)
        for i in range(4):
            vp = plan.viewpoints.add(index=i)
            to_pose(pts[i], np.eye(3), out=vp.probe_pose)
        w.write_message(topics.PLAN.key, plan, 2)
        for i in range(4):
            stamp = 10 + i
            tof = pb.ToFRanges(distance_m=[0.03, 0.031, 0.029], status=[0, 0, pb.TOF_SIGNAL_FAIL])
            tof.header.stamp_ns, tof.header.viewpoint_index = stamp, i
            w.write_message(topics.TOF_RANGES.key, tof, stamp)
            servo = pb.ServoState(present_rad=[0.1] * 6)
            servo.header.stamp_ns = stamp
            w.write_message(topics.SERVO_STATE.key, servo, stamp)
            spec = pb.CalibratedSpectrum()
            spec.header.stamp_ns, spec.header.viewpoint_index = stamp, i
            set_repeated(spec.reflectance, rng.random(32))
            set_repeated(spec.wavelengths_nm, wl)
            w.write_message(topics.SPECTRUM_CALIBRATED.key, spec, stamp)
            cloud.annotate(np.arange(i * 10, i * 10 + 10), rng.random(32).astype(np.float32), acquisition_id=i + 1)
            w.write_message(topics.SPECTRAL_CLOUD.key, to_message(cloud, stamp_ns=stamp), stamp)
    stats = build_view(mcap, rrd)
    rows = _rows(rrd)
    assert rows["/world/object"] == 1 and rows["/world/viewpoints"] == 1
    assert rows["/spectra/calibrated"] == 4 and rows["/world/cloud4d"] == 4
    assert rows["/tof/sensor_0"] == 4 and "/tof/sensor_2" not in rows  # invalid ranges are not plotted
    assert all(rows[f"/servo/{i}"] == 4 for i in range(1, 7))
    assert {k: v for k, v in rows.items() if not k.startswith("/__")} == stats.logged
    timelines = {t for chunk in rc.RrdReader(rrd).store().stream() for t in chunk.timeline_names}
    assert {"sim_time", "viewpoint"} <= timelines


def test_pseudo_colour_marks_unobserved_points_grey():
    wl = np.linspace(500, 1100, 64)
    refl = np.full((3, 64), 0.5, dtype=np.float32)
    refl[2] = np.nan
    colours = pseudo_colour(refl, wl, np.array([1, 1, 0]))
    assert tuple(colours[2]) == UNOBSERVED_RGB
    assert tuple(colours[0]) == (127, 127, 127)


def test_view_cli_writes_an_rrd_of_the_committed_recording(tmp_path):
    out = prospect("view", str(ROOT / "recordings" / "demo.mcap"), "--save", str(tmp_path / "d.rrd"), check=True)
    assert "entities" in out.stdout
    rows = _rows(tmp_path / "d.rrd")
    assert rows["/spectra/calibrated"] == 12 and rows["/spectra/raw/dark"] == 10
