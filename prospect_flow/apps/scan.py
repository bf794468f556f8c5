"""`prospect scan`: one scan from its document — recorder + nodes, SCAN_STARTED, wait for the end,
the summary, then the Rerun view.

A stop signal (with a Stop from stop_on_signals) aborts the scan in order: SCAN_ABORT (lamps off, safe
pose), the annotator's partial 4D cloud, the recording closed, the partial view built. A sample that
does not decode is counted and skipped, never the end of the summary; a view that cannot be built is
one line, the recording stays."""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow import topics
from prospect_flow.apps import graph
from prospect_flow.errors import ConfigError, MessageError, ProspectError, RecordingError
from prospect_flow.messages import pb
from prospect_flow.rig.document import ScanDocument, default_document
from prospect_flow.runtime.outputs import live_output, live_outputs, make_directory
from prospect_flow.runtime.supervisor import Stop

SCENES = ("boulder", "checker", "slab")
MODES = ("normal", "three-axis", "no-rotation", "arm-assisted")
ABORT_S = 15.0  # a stop request: how long the sequencer has to confirm the abort
ANSWER_S = 30.0  # after the scan's end: how long the annotator has to answer with the (partial) 4D cloud


@dataclass
class ScanResult:
    recording: Path
    view: Path | None
    planned: int = 0
    done: int = 0
    skipped: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    coverage_planned: float = 0.0
    observed_fraction: float = 0.0
    sim_duration_s: float = 0.0  # the scan on the rig's clock: simulated time, or wall time on (emulated) hardware
    wall_s: float = 0.0
    finished: bool = False
    crashed: list[str] = field(default_factory=list)
    segments: list[Path] = field(default_factory=list)  # the recording's files in order (a restarted recorder)
    views: list[Path] = field(default_factory=list)  # one .rrd per segment; `view` is the first
    view_error: str = ""  # why a view could not be built
    stopped_by: str = ""  # the signal that stopped the scan ("SIGTERM"), or ""
    abort_reason: int = pb.SKIP_NONE  # SCAN_ABORTED: its SkipReason (SKIP_ESTOP, SKIP_RECORDER, ...)
    abort_detail: str = ""
    estop_reason: str = ""  # the first engaged EStop's reason during the scan
    cloud: bool = False  # the recording holds the (partial) 4D cloud
    acquisitions: int = 0  # in the recording (fewer than `done`: some were made while no recorder wrote)
    undecodable: dict[str, int] = field(default_factory=dict)  # samples skipped, by topic
    unreadable: list[str] = field(default_factory=list)  # segments the summary could not read, and why

    def __post_init__(self) -> None:
        if not self.segments:
            self.segments = [self.recording]


def scan_document(
    base: ScanDocument | None = None,
    *,
    scene: str | None = None,
    mode: str | None = None,
    voxel_m: float | None = None,
    seed: int | None = None,
    camera_scale: float | None = None,
) -> ScanDocument:
    """The scan to run: `base` (default: the built-in simulated boulder) with the CLI's flags applied.
    With the built-in document the scan id follows the flags (`SCENE-MODE-SEED`)."""
    from dataclasses import replace

    doc = base if base is not None else default_document()
    if scene is not None:
        if scene not in SCENES:
            raise ConfigError(f"--scene: expected one of {', '.join(SCENES)}, got {scene!r}")
        doc = replace(doc, rig=replace(doc.rig, sim=replace(doc.rig.sim, scene=scene)))
    if camera_scale is not None:
        sim = doc.rig.sim
        doc = replace(doc, rig=replace(doc.rig, sim=replace(sim, camera=replace(sim.camera, scale=camera_scale))))
    planner: dict[str, str] = {}
    if mode is not None:
        if mode not in MODES:
            raise ConfigError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
        planner["mode"] = f'"{mode}"'
    if voxel_m is not None:
        if not voxel_m > 0:
            raise ConfigError(f"--voxel: must be > 0 m, got {voxel_m}")
        planner["voxel_m"] = repr(float(voxel_m))
    if planner:
        doc = doc.with_overrides({"planner": planner})
    if seed is not None:
        doc = doc.with_scan(seed=int(seed))
    if base is None:
        plan = doc.node("planner").params
        doc = doc.with_scan(id=f"{doc.rig.sim.scene}-{plan.mode}-{doc.seed}")
    return doc.resolved()


def run_scan(
    out: Path,
    *,
    document: ScanDocument | None = None,
    scene: str | None = None,
    mode: str | None = None,
    voxel_m: float | None = None,
    seed: int | None = None,
    camera_scale: float | None = None,
    in_process: bool = False,
    view: bool = True,
    timeout_s: float = 900.0,
    live: bool = False,
    viewer_url: str | None = None,
    connect: str | None = None,
    prefixes: Mapping[str, Sequence[str]] | None = None,
    zenoh_config: Path | None = None,
    log=print,
    progress=None,
    stop: Stop | None = None,
    force: bool = False,
) -> ScanResult:
    """One scan from its document: recorder + nodes, SCAN_START, wait for the end, then the Rerun view.

    `live` (or a `viewer_url`) streams the view to a Rerun viewer as the scan happens, spawned here or at the
    URL; where none can open, one line says so and points at the .rrd written after the scan.
    `stop` set during the scan (a stop signal) aborts it in order and returns the partial result
    (`stopped_by`); a signal outside the scan, or a second one, raises Stopped."""
    from prospect_flow.runtime.recording.reader import RecordingReader

    doc = scan_document(document, scene=scene, mode=mode, voxel_m=voxel_m, seed=seed, camera_scale=camera_scale)
    live_outputs([out / "scan.mcap", out / "scan.rrd"], force=force)  # refused unless force; never followed
    for path in _segment_files(out):  # an earlier scan's further segments: never mixed with this scan's
        live_output(path, force=force)
    make_directory(out)
    recording = out / "scan.mcap"
    wall0 = time.monotonic()
    ended = threading.Event()
    result = ScanResult(recording, None)

    undecodable: Counter[str] = Counter()  # seen live (the recorder may quarantine them, off the file)

    def on_event(env) -> None:
        try:
            msg = env.decode()
        except MessageError:
            undecodable[env.topic] += 1
            return
        if msg.state == pb.SCAN_ACQUIRING and not msg.node and progress is not None:
            progress.start(msg.planned)
        elif msg.state in (pb.SCAN_VIEWPOINT_DONE, pb.SCAN_VIEWPOINT_SKIPPED) and progress is not None:
            progress.advance()
        elif msg.state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED) and not ended.is_set():
            result.finished = msg.state == pb.SCAN_FINISHED
            if msg.state == pb.SCAN_ABORTED:
                result.abort_reason, result.abort_detail = msg.skip, msg.detail
                if not (stop is not None and stop.is_set()):  # a stop signal is reported by the caller
                    log(f"scan aborted ({pb.SkipReason.Name(msg.skip)}): {msg.detail}")
            ended.set()

    def on_estop(env) -> None:
        try:
            msg = env.decode()
        except MessageError:
            undecodable[env.topic] += 1
            return
        if msg.engaged and not result.estop_reason:  # (it may come after the abort it caused: no order across keys)
            result.estop_reason = msg.reason or "no reason given"

    start = pb.ScanCommand(action=pb.SCAN_START, source="prospect scan")
    handlers = [(topics.SCAN_PROGRESS.key, on_event), (topics.ESTOP.key, on_estop)]
    live_view, no_viewer = _live_view(doc, live=live, viewer_url=viewer_url)
    if live_view is not None:
        handlers += live_view.handlers()
    try:
        with emulated(doc, log=log):
            result.crashed, result.segments = _drive(
                doc, recording, start, ended, handlers, stop=stop, in_process=in_process, log=log, connect=connect,
                prefixes=prefixes, zenoh_config=zenoh_config, timeout_s=timeout_s)
    finally:
        if live_view is not None:
            live_view.close()
    result.stopped_by = stop.name if stop is not None and stop.is_set() else ""
    if not ended.is_set() and not result.stopped_by:
        raise ProspectError("the scan ended without a SCAN_FINISHED or SCAN_ABORTED progress message")
    result.wall_s = time.monotonic() - wall0
    _summarize(result.segments, result, RecordingReader)
    for topic, n in undecodable.items():  # the same samples the files hold, unless the recorder kept them off
        result.undecodable[topic] = max(n, result.undecodable.get(topic, 0))
    if view:
        _views(result, log=log)
    if no_viewer:
        from prospect_flow.viz.rerun_live import no_viewer_line

        log(no_viewer_line(no_viewer, result.views))
    return result


def _live_view(doc: ScanDocument, *, live: bool, viewer_url: str | None):
    """The live Rerun view of the scan (None without `live` or a URL), and why there is none if no viewer can
    open here ("no display"): checked before the scan starts, said after it."""
    if not live and viewer_url is None:
        return None, ""
    from prospect_flow.viz.rerun_live import LiveView, NoViewer, viewer_sink

    try:
        return LiveView(viewer_sink(viewer_url), scan_id=doc.scan.id), ""
    except NoViewer as e:
        return None, str(e)


def _segment_files(out: Path) -> list[Path]:
    """scan.1.mcap, scan.1.rrd, scan.2.mcap, ...: what a restarted recorder and its views write."""
    if not out.is_dir():
        return []
    return sorted(p for p in out.iterdir() if p.suffix in (".mcap", ".rrd") and p.stem.startswith("scan.")
                  and p.stem.removeprefix("scan.").isdigit())


def _views(result: ScanResult, *, log) -> None:
    """One Rerun view per segment (scan.rrd, scan.1.rrd, ...); one that cannot be built is one line."""
    from prospect_flow.viz.rerun_view import build_view

    for segment in result.segments:
        rrd = segment.with_suffix(".rrd")
        try:
            build_view(segment, rrd)
        except ProspectError as e:
            result.view_error = result.view_error or f"{segment}: {e}"
            log(f"no Rerun view of {segment}: {e} (the recording is complete; try `prospect view` later)")
            continue
        result.views.append(rrd)
    result.view = result.views[0] if result.views else None


@contextlib.contextmanager
def emulated(doc: ScanDocument, *, log=print) -> Iterator[None]:
    """The rig's hardware emulators around the scan when the document has an [emulator] section (HIL)."""
    if not doc.rig.emulator.enabled:
        yield
        return
    from prospect_flow.sim.emulated import EmulatedRig

    with EmulatedRig(doc.rig, seed=doc.seed) as rig:
        log("emulated rig up: " + ", ".join(f"{device} on {port}" for device, port in rig.ports.items()))
        yield


def _abort(stop: Stop) -> pb.ScanCommand:
    return pb.ScanCommand(action=pb.SCAN_ABORT, source="prospect scan", detail=f"stopped by {stop.name}")


def _drive(doc: ScanDocument, recording: Path, start: pb.ScanCommand, ended: threading.Event,
           handlers: Sequence[tuple[str, Callable]], *, stop: Stop | None, in_process: bool, log, connect, prefixes,
           zenoh_config, timeout_s: float) -> tuple[list[str], list[Path]]:
    """Start the nodes, send SCAN_START, wait for the end (and the 4D cloud), aborting the scan if `stop`
    is set; the nodes that crashed and the recording's segments. `handlers` are (key, handler) subscriptions
    made before SCAN_START (scan events, the live view)."""
    graceful = stop.graceful() if stop is not None else contextlib.nullcontext()
    if in_process:
        with graph.in_process(doc, recording) as group:
            for key, handler in handlers:
                group.bus.subscribe(key, handler)
            group.bus.publish(topics.SCAN_COMMAND.key, start)
            with graceful:
                if not group.pump(stop=stop):
                    group.bus.publish(topics.SCAN_COMMAND.key, _abort(stop))
                    group.pump()
        return [], list(group.segments)
    with graph.processes(doc, recording, log=log, connect=connect, prefixes=prefixes,
                         zenoh_config=zenoh_config) as group:
        # the annotator answers the scan's end with the 4D cloud in both its forms, or says why not
        answered = threading.Event()
        answers: set[str] = set()
        cloud_keys = {topics.SPECTRAL_CLOUD.key, topics.SPECTRAL_POINTS.key}

        def on_answer(env):
            answers.add(env.topic)
            if env.topic not in cloud_keys or cloud_keys <= answers:
                answered.set()

        for key in (*sorted(cloud_keys), topics.NODE_ERROR.key_for("annotator")):
            group.bus.subscribe(key, on_answer)
        for key, handler in handlers:
            group.bus.subscribe(key, handler)
        group.bus.publish(topics.SCAN_COMMAND.key, start)
        deadline = time.monotonic() + timeout_s
        with graceful:
            _wait_for_end(group, ended, stop, deadline=deadline, timeout_s=timeout_s, log=log)
            until = min(deadline, time.monotonic() + ANSWER_S)
            while ended.is_set() and not answered.wait(0.2) and time.monotonic() < until:
                group.pump()
                if group.exited("annotator"):
                    break
            if answered.is_set():
                with contextlib.suppress(ProspectError):
                    group.counts()  # a barrier: the recorder has written it
            group.pump()
        crashed = sorted(group.names[p] for p in group.reported)
    return crashed, list(group.segments)


def _wait_for_end(group, ended: threading.Event, stop: Stop | None, *, deadline: float, timeout_s: float,
                  log) -> None:
    """Until SCAN_FINISHED or SCAN_ABORTED, restarting a recorder that dies; a stop request aborts the scan
    (lamps off, safe pose) and waits up to ABORT_S for the sequencer to confirm it."""
    aborting = None
    while not ended.wait(0.2):
        group.pump()
        if group.exited("sequencer"):
            raise ProspectError(f"the sequencer exited with code {group.process('sequencer').returncode}: nothing "
                                f"can end the scan; the partial recording is {', '.join(map(str, group.segments))}")
        now = time.monotonic()
        if stop is not None and stop.is_set() and aborting is None:
            group.bus.publish(topics.SCAN_COMMAND.key, _abort(stop))
            aborting = now + ABORT_S
        if aborting is not None and now > aborting:
            log(f"the sequencer did not confirm the abort within {ABORT_S:g} s")
            return
        if now > deadline:
            raise ProspectError(f"the scan did not finish within {timeout_s:g} s")


def _summarize(segments: Sequence[Path], result: ScanResult, reader_cls) -> None:
    """The scan's counts from its recording, every segment in order. A sample that does not decode is
    counted (`undecodable`) and skipped; a segment that cannot be read is noted (`unreadable`)."""
    from prospect_flow.messages import from_ndarray

    reasons: Counter[str] = Counter()
    undecodable: Counter[str] = Counter()
    first = last = None  # the sim clock's span; a rig without a sim node: the scan progress stamps' (rig clock)
    progress: list[int] = []
    final = None  # the sequencer's last progress: its counts hold what a recorder outage left out of the files
    for segment in segments:
        try:
            with reader_cls(segment) as reader:
                for rec in reader.messages([topics.SCAN_PROGRESS.key, topics.PLAN.key, topics.SPECTRAL_CLOUD.key,
                                            topics.CLOCK.key, topics.ACQUISITION.key]):
                    env = rec.envelope
                    if env.topic == topics.CLOCK.key:
                        first = env.stamp_ns if first is None else first
                        last = env.stamp_ns
                        continue
                    if env.topic == topics.ACQUISITION.key:
                        result.acquisitions += 1
                        continue
                    try:
                        msg = env.decode()
                    except MessageError:
                        undecodable[env.topic] += 1
                        continue
                    if env.topic == topics.PLAN.key:
                        result.coverage_planned = msg.coverage
                        result.planned = sum(1 for v in msg.viewpoints if v.feasible)
                        for v in msg.viewpoints:
                            if not v.feasible:
                                reasons[f"planner: {pb.DropReason.Name(v.drop)}"] += 1
                    elif env.topic == topics.SPECTRAL_CLOUD.key:
                        count = from_ndarray(msg.observation_count)
                        result.observed_fraction = float((count > 0).mean()) if count.size else 0.0
                        result.cloud = True
                    else:
                        if env.stamp_ns > 0:  # before its first input the sequencer has no time yet
                            progress.append(env.stamp_ns)
                        final = msg
                        if msg.state == pb.SCAN_VIEWPOINT_DONE:
                            result.done += 1
                        elif msg.state == pb.SCAN_VIEWPOINT_SKIPPED:
                            result.skipped += 1
                            reasons[f"sequencer: {pb.SkipReason.Name(msg.skip)}"] += 1
        except RecordingError as e:
            result.unreadable.append(str(e))
    if final is not None:
        result.done, result.skipped = max(result.done, final.done), max(result.skipped, final.skipped)
        for s in final.skips:
            key = f"sequencer: {pb.SkipReason.Name(s.reason)}"
            reasons[key] = max(reasons[key], s.count)
    result.reasons = dict(reasons)
    result.undecodable = dict(undecodable)
    if first is None and progress:
        first, last = min(progress), max(progress)
    result.sim_duration_s = (last - first) / 1e9 if first is not None else 0.0
