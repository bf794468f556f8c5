"""Foxglove's own TypeScript stack reads our recordings: @mcap/core's indexed reader and protobufjs
(from the schema the channel embeds), in Node — the 4D cloud's foxglove.PointCloud with its
reflectance fields, value for value as Python reads them. The packages are pinned in
tests/ts_reader/package-lock.json; scripts/setup.sh --dev installs them (npm ci)."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
from conftest import ROOT

from prospect_flow import topics
from prospect_flow.runtime.recording.reader import RecordingReader

READER = ROOT / "tests" / "ts_reader"
NUMPY = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}


def _node_read(path, topic: str) -> list[dict]:
    node = shutil.which("node")
    assert node, "Node.js is needed (scripts/setup.sh --dev installs it)"
    assert (READER / "node_modules" / "@mcap" / "core").is_dir(), "run `bash scripts/setup.sh --dev` (npm ci)"
    out = subprocess.run([node, str(READER / "read_messages.mjs"), str(path), topic], capture_output=True, text=True,
                         timeout=120, cwd=READER)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_the_typescript_reader_decodes_the_4d_point_cloud_with_its_reflectance_fields():
    path = ROOT / "recordings" / "scan-boulder.mcap"
    ts = _node_read(path, topics.SPECTRAL_POINTS.key)
    with RecordingReader(path) as r:
        ours = [rec.envelope.decode() for rec in r.messages([topics.SPECTRAL_POINTS.key])]
    assert len(ts) == len(ours) >= 1
    for got, msg in zip(ts, ours, strict=True):
        assert got["schema"] == "foxglove.PointCloud" and got["encoding"] == "protobuf"
        assert got["frame_id"] == msg.frame_id and got["stride"] == msg.point_stride
        assert [(f["name"], f["offset"], f["type"]) for f in got["fields"]] == [
            (f.name, f.offset, f.type) for f in msg.fields]
        bands = [f["name"] for f in got["fields"] if f["name"].startswith("r_")]
        assert len(bands) >= 8 and all(b.endswith("nm") for b in bands)
        rows = np.frombuffer(msg.data, dtype=np.dtype({"names": [f.name for f in msg.fields],
                                                        "formats": [NUMPY[f.type] for f in msg.fields],
                                                        "offsets": [f.offset for f in msg.fields],
                                                        "itemsize": msg.point_stride}))
        assert len(got["points"]) == len(rows) > 100
        for name in rows.dtype.names:
            theirs = np.array([np.nan if p[name] == "NaN" else p[name] for p in got["points"]], dtype=np.float64)
            np.testing.assert_array_equal(theirs, rows[name].astype(np.float64), err_msg=name)
        observed = rows["count"] > 0
        assert 0 < observed.sum() < len(rows)  # some points carry spectra, the rest NaN
        assert np.isfinite(rows[bands[0]][observed]).all() and np.isnan(rows[bands[0]][~observed]).all()
        position = got["pose"]["position"]
        assert (position["x"], position["y"], position["z"]) == (msg.pose.position.x, msg.pose.position.y,
                                                                 msg.pose.position.z)


def test_the_typescript_reader_decodes_a_prospect_message_from_its_embedded_schema():
    path = ROOT / "recordings" / "scan-checker.mcap"
    ts = _node_read(path, topics.PLAN.key)
    with RecordingReader(path) as r:
        plan = next(rec.envelope.decode() for rec in r.messages([topics.PLAN.key]))
    assert ts[0]["schema"] == "prospect.ViewpointPlan"
    got = ts[0]["message"]
    assert got["mode"] == plan.mode and len(got["viewpoints"]) == len(plan.viewpoints)
    assert got["viewpoints"][0]["probe_pose"]["position"]["x"] == plan.viewpoints[0].probe_pose.position.x
