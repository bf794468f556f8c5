"""The 4D cloud in every viewer's own terms: a foxglove.PointCloud with xyz, a pseudo-colour, the count and
the reflectance per band as fields; point clouds whose pose has a position."""

from pathlib import Path

import numpy as np

from prospect_flow.messages.geometry import cloud_colors, cloud_field, cloud_points
from prospect_flow.spectral.colour import band_field_name, pseudo_colour, to_point_cloud
from prospect_flow.spectral.storage import load_mcap

SCAN = Path(__file__).resolve().parents[1] / "recordings" / "scan-boulder.mcap"


def test_the_4d_cloud_as_a_foxglove_point_cloud_keeps_every_band():
    cloud = load_mcap(SCAN)
    msg = to_point_cloud(cloud, stamp_ns=42, frame_id="base")
    assert msg.frame_id == "base" and msg.timestamp.nanos == 42
    assert np.array_equal(cloud_points(msg), cloud.points)
    assert np.array_equal(cloud_field(msg, "count"), cloud.count)
    refl = np.asarray(cloud.reflectance)
    for b in (0, 100, refl.shape[1] - 1):
        name = band_field_name(float(cloud.wavelengths_nm[b]))
        assert np.array_equal(cloud_field(msg, name), refl[:, b].astype(np.float64), equal_nan=True)
    assert np.array_equal(cloud_colors(msg), pseudo_colour(refl, cloud.wavelengths_nm, cloud.count))
    assert len(msg.fields) == 3 + 4 + 1 + refl.shape[1]
    few = to_point_cloud(cloud, bands=[10, 20])
    assert [f.name for f in few.fields][-2:] == [band_field_name(float(cloud.wavelengths_nm[b])) for b in (10, 20)]
    assert few.point_stride == 24 + 4 + 4 * 3


def test_the_annotator_publishes_the_4d_cloud_for_viewers_beside_the_spectral_cloud():
    from prospect_flow import topics
    from prospect_flow.runtime.recording.reader import RecordingReader

    with RecordingReader(SCAN) as r:
        (points,) = [m.envelope.decode() for m in r.messages([topics.SPECTRAL_POINTS.key])]
    cloud = load_mcap(SCAN)
    assert np.array_equal(cloud_points(points), cloud.points)
    names = [f.name for f in points.fields]
    bands = [n for n in names if n.startswith("r_")]
    assert len(bands) == 32 and bands[0] == band_field_name(float(cloud.wavelengths_nm[0]))
    assert bands[-1] == band_field_name(float(cloud.wavelengths_nm[-1]))
    assert np.array_equal(cloud_field(points, "count"), cloud.count)
    assert points.pose.HasField("position")  # Rerun's MCAP loader wants a position (rerun rrd verify)


def test_a_point_clouds_pose_has_a_position():
    from prospect_flow.messages.geometry import point_cloud

    msg = point_cloud(np.zeros((2, 3)), stamp_ns=0, frame_id="camera")
    assert msg.HasField("pose") and msg.pose.HasField("position") and msg.pose.orientation.w == 1.0
    assert msg.point_stride == 24  # x y z only
