"""`prospect plan CLOUD`: Algorithm 1 on a user's point cloud, no robot needed.

The cloud is read by the `file` camera driver (PLY, PCD, XYZ, NPZ; metres, camera frame) and placed
in the arm base frame by the document's `camera.to_base` (or `--to-base`), then planned by the same
planner node a scan runs, with the document's Stewart geometry: so a `file` camera scan of the same
file plans the same viewpoints. Writes the camera cloud, the object cloud and the plan (viewpoints,
dropped ones with their reasons, coverage) to an MCAP file holding the document, and a Rerun view.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from prospect_flow import topics
from prospect_flow.errors import PlanningError, ProspectError
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import cloud_points
from prospect_flow.rig.config import CameraBackend
from prospect_flow.rig.document import ScanDocument
from prospect_flow.runtime.bus.base import Envelope
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.runtime.outputs import atomic_output
from prospect_flow.runtime.recording.writer import McapWriter


@dataclass(frozen=True, slots=True)
class PlanResult:
    recording: Path
    view: Path | None
    points: int
    object_points: int
    planned: int
    dropped: Counter
    coverage: float


def file_document(doc: ScanDocument, cloud: Path) -> ScanDocument:
    """`doc` with its camera reading `cloud` (its `to_base`, its other settings kept)."""
    camera = doc.rig.camera
    if camera.to_base is None:
        raise ProspectError("prospect plan: the cloud's camera -> arm base transform is unknown: give --to-base "
                            "or a --config whose [camera] has to_base")
    camera = dataclasses.replace(camera, backend=CameraBackend.FILE,
                                 file=dataclasses.replace(camera.file, path=str(cloud)))
    return dataclasses.replace(doc, rig=dataclasses.replace(doc.rig, camera=camera))


def plan_cloud(doc: ScanDocument, out: Path, *, view: bool = True) -> PlanResult:
    """Run the camera and planner nodes of `doc` once, in process; write what they published."""
    doc = doc.with_nodes(("camera", "planner")).resolved()
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "plan.mcap"
    bus = InProcessBus()
    collected: list[Envelope] = []
    bus.subscribe("prospect/**", collected.append)
    camera, planner = doc.host("camera", bus), doc.host("planner", bus)
    try:
        request = pb.CameraRequest(request_id=1)
        request.header.scan_id = doc.scan.id
        bus.publish(topics.CAMERA_REQUEST.key, request)
        bus.run_until_idle()
    finally:
        camera.close()
        planner.close()
    by_topic = {env.topic: env for env in collected}
    for key in (topics.NODE_ERROR.key_for("camera"), topics.NODE_ERROR.key_for("planner")):
        if key in by_topic:
            raise PlanningError(f"{key.split('/')[2]}: {by_topic[key].decode().detail}")
    if topics.PLAN.key not in by_topic:
        raise PlanningError("the planner published no plan")
    with atomic_output(recording, force=True) as staged:  # appears only when complete (cmd_plan checked --force)
        with McapWriter(staged, flush_interval_s=None, metadata=doc.metadata()) as writer:
            for env in collected:
                writer.write(env, env.stamp_ns)
    plan = by_topic[topics.PLAN.key].decode()
    points = len(cloud_points(by_topic[topics.CAMERA_POINTS.key].decode()))
    object_points = len(cloud_points(by_topic[topics.OBJECT_CLOUD.key].decode()))
    dropped = Counter(pb.DropReason.Name(v.drop) for v in plan.viewpoints if not v.feasible)
    rrd = None
    if view:
        from prospect_flow.viz.rerun_view import build_view

        rrd = out / "plan.rrd"
        build_view(recording, rrd)
    return PlanResult(recording, rrd, points, object_points, sum(1 for v in plan.viewpoints if v.feasible), dropped,
                      plan.coverage)
