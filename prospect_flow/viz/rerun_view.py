"""A Rerun view built from a recording (never from live state): `prospect view FILE.mcap`.

Entities: /world/object (object cloud, grey), /world/cloud4d (4D cloud in pseudo-colour from three
bands, unobserved grey), /world/viewpoints (probe axes as arrows), /world/arm and
/world/arm/stewart (frames over time), /world/probe (probe axis per acquisition), /tof/<sensor>
and /servo/<id> (time series), /spectra/calibrated and /spectra/raw/<kind> (spectrum vs
wavelength), /health/<source>/<counter>, /events. Timelines: `sim_time` (each sample's own stamp)
and `viewpoint` (the viewpoint index a message carries).
"""

from __future__ import annotations

import hashlib
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import MessageError, RecordingError
from prospect_flow.messages import from_ndarray, pb, repeated_array
from prospect_flow.messages.geometry import cloud_points, from_pose
from prospect_flow.runtime.outputs import check_output, write_atomic
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.spectral.colour import PSEUDO_RGB_NM, UNOBSERVED_RGB, pseudo_colour  # noqa: F401 (re-exported)


@dataclass
class ViewStats:
    """What was logged, per entity path: tests read the .rrd back and compare."""

    logged: dict[str, int] = field(default_factory=dict)
    skipped: int = 0  # messages that did not decode or hold impossible values (e.g. an NdArray's shape)
    first_skipped: str = ""

    def count(self, entity: str) -> None:
        self.logged[entity] = self.logged.get(entity, 0) + 1


def _spectrum_strip(wl: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([wl, values], axis=1)


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="scene"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/spectra", name="spectra (nm, reflectance)"),
                rrb.TimeSeriesView(origin="/tof", name="ToF ranges (m)"),
                rrb.TimeSeriesView(origin="/servo", name="servo angles (rad)"),
                rrb.TimeSeriesView(origin="/health", name="health"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class _Logger:
    def __init__(self, rec) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.stats = ViewStats()

    def log(self, entity: str, archetype, *, static: bool = False) -> None:
        self.rec.log(entity, archetype, static=static)
        self.stats.count(entity)

    def object_cloud(self, msg) -> None:
        pts = cloud_points(msg)
        self.log("/world/object", self.rr.Points3D(pts, colors=[UNOBSERVED_RGB], radii=0.0015))

    def camera_points(self, msg) -> None:
        from prospect_flow.messages.geometry import cloud_colors

        self.log("/world/camera_points", self.rr.Points3D(cloud_points(msg), colors=cloud_colors(msg), radii=0.001))

    def spectral_cloud(self, msg: pb.SpectralCloud) -> None:
        pts = from_ndarray(msg.points)
        colours = pseudo_colour(from_ndarray(msg.reflectance), repeated_array(msg.wavelengths_nm),
                                from_ndarray(msg.observation_count))
        self.log("/world/cloud4d", self.rr.Points3D(pts, colors=colours, radii=0.002))

    def plan(self, msg: pb.ViewpointPlan) -> None:
        tips, axes = [], []
        for vp in msg.viewpoints:
            t, r = from_pose(vp.probe_pose)
            tips.append(t)
            axes.append(r[:, 2] * msg.scan_distance_m)
        if tips:
            self.log("/world/viewpoints", self.rr.Arrows3D(origins=np.array(tips), vectors=np.array(axes)))

    def _frame(self, entity: str, pose) -> None:
        t, r = from_pose(pose)
        self.log(entity, self.rr.Transform3D(translation=t, mat3x3=r))

    def arm_pose(self, msg) -> None:
        self._frame("/world/arm", msg.pose)

    def acquisition(self, msg: pb.Acquisition) -> None:
        tip, rot = from_pose(msg.probe_pose)
        self.log("/world/probe", self.rr.Arrows3D(origins=[tip], vectors=[rot[:, 2] * msg.depth_m]))

    def stewart(self, msg: pb.StewartPose) -> None:
        self._frame("/world/arm/stewart", msg.pose)

    def tof(self, msg: pb.ToFRanges) -> None:
        for i, (d, status) in enumerate(zip(msg.distance_m, msg.status, strict=False)):
            if status == pb.TOF_VALID:
                self.log(f"/tof/sensor_{i}", self.rr.Scalars(d))

    def servo(self, msg: pb.ServoState) -> None:
        for i, a in enumerate(msg.present_rad):
            self.log(f"/servo/{i + 1}", self.rr.Scalars(a))

    def calibrated(self, msg: pb.CalibratedSpectrum) -> None:
        strip = _spectrum_strip(repeated_array(msg.wavelengths_nm), repeated_array(msg.reflectance))
        self.log("/spectra/calibrated", self.rr.LineStrips2D([strip]))

    def raw(self, msg: pb.RawSpectrum) -> None:
        counts = repeated_array(msg.counts)
        scale = msg.max_count if msg.max_count > 0 else max(float(counts.max()), 1.0)
        strip = _spectrum_strip(repeated_array(msg.wavelengths_nm), counts / scale)
        kind = pb.SpectrumKind.Name(msg.kind).removeprefix("SPECTRUM_").lower()
        self.log(f"/spectra/raw/{kind}", self.rr.LineStrips2D([strip]))

    def health(self, msg: pb.Health) -> None:
        for name in ("received", "processed", "dropped", "decode_errors", "gaps"):
            self.log(f"/health/{msg.source}/{name}", self.rr.Scalars(float(getattr(msg, name))))

    def scan_progress(self, msg: pb.ScanProgress) -> None:
        state = pb.ScanState.Name(msg.state)
        why = f" {pb.SkipReason.Name(msg.skip)}" if msg.skip else ""
        text = f"{state}{why} ({msg.done} done, {msg.skipped} skipped of {msg.planned}) {msg.detail}".strip()
        level = "WARN" if msg.state in (pb.SCAN_ABORTED, pb.SCAN_WAITING, pb.SCAN_VIEWPOINT_SKIPPED) else "INFO"
        self.log("/events", self.rr.TextLog(text, level=level))

    def node_error(self, msg: pb.NodeError) -> None:
        text = f"{msg.node}: {pb.ErrorCode.Name(msg.code)}: {msg.detail}"
        self.log("/events", self.rr.TextLog(text, level="ERROR"))


def _handlers(log: _Logger) -> list[tuple[str, Callable]]:
    return [
        (topics.OBJECT_CLOUD.key, log.object_cloud),
        (topics.CAMERA_POINTS.key, log.camera_points),
        (topics.SPECTRAL_CLOUD.key, log.spectral_cloud),
        (topics.PLAN.key, log.plan),
        (topics.ARM_STATE.key, log.arm_pose),
        (topics.ACQUISITION.key, log.acquisition),
        (topics.STEWART_MEASURED.key, log.stewart),
        (topics.TOF_RANGES.key, log.tof),
        (topics.SERVO_STATE.key, log.servo),
        (topics.SPECTRUM_CALIBRATED.key, log.calibrated),
        (topics.SPECTRUM_RAW.key, log.raw),
        (topics.HEALTH.key, log.health),
        (topics.SCAN_PROGRESS.key, log.scan_progress),
        (topics.NODE_ERROR.key, log.node_error),
    ]


def _messages(reader: RecordingReader, stream):
    """The recording's messages; on a read error the unread Rerun stream is dropped quietly."""
    try:
        yield from reader.messages()
    except RecordingError:
        if stream is not None:
            stream.read(flush=True)
        raise


def build_view(mcap: str | Path, rrd: str | Path | None = None, *, spawn: bool = False,
               force: bool = True) -> ViewStats:
    """Log a recording to Rerun: into `rrd` (a file, written when complete; an existing one is replaced
    unless `force` is False), or a spawned viewer."""
    import rerun as rr

    mcap = Path(mcap)
    reader = RecordingReader(mcap)  # a file refused (corrupt, over a limit, mistyped) fails before Rerun starts
    try:
        reader.require_catalogue_types()
    except RecordingError:
        reader.close()
        raise
    digest = hashlib.sha256(mcap.name.encode()).digest()[:16]
    rec = rr.RecordingStream("prospect_flow", recording_id=uuid.UUID(bytes=digest))
    stream = None
    if rrd is not None:
        # Encoded in memory and written by us: Rerun's own file sink (rec.save) hangs in flush() when a
        # write fails (a full disk) and leaves a partial file; an OSError here is one line.
        check_output(rrd, inputs=[mcap], force=force)
        stream = rr.binary_stream(recording=rec)
        rec.send_blueprint(blueprint(), make_active=False, make_default=True)
    elif spawn:
        rec.spawn(default_blueprint=blueprint())
    log = _Logger(rec)
    handlers = _handlers(log)
    with reader:
        for recd in _messages(reader, stream):
            env = recd.envelope
            handler = next((h for pattern, h in handlers if topics.intersects(pattern, env.topic)), None)
            if handler is None:
                continue
            try:
                msg = env.decode()
                rec.set_time("sim_time", duration=np.timedelta64(env.stamp_ns, "ns"))
                header = getattr(msg, "header", None)
                if header is not None and header.HasField("viewpoint_index"):
                    rec.set_time("viewpoint", sequence=header.viewpoint_index)
                handler(msg)
            except MessageError as e:  # one bad message is skipped and counted, never the whole view
                log.stats.skipped += 1
                log.stats.first_skipped = log.stats.first_skipped or str(e)
    if log.stats.skipped:
        print(f"prospect: warning: view skipped {log.stats.skipped} message(s) it could not show "
              f"(first: {log.stats.first_skipped})", file=sys.stderr)
    if stream is not None:
        write_atomic(rrd, stream.read(flush=True) or b"", inputs=[mcap], force=force)
        return log.stats
    rec.flush()
    rec.disconnect()
    return log.stats
