"""`prospect scan`: one scan from its document — recorder + nodes, SCAN_STARTED, wait for the end,
the summary, then the Rerun view."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow import topics
from prospect_flow.apps import graph
from prospect_flow.errors import ConfigError, ProspectError
from prospect_flow.messages import pb
from prospect_flow.rig.document import ScanDocument, default_document

SCENES = ("boulder", "checker", "slab")
MODES = ("normal", "three-axis", "no-rotation", "arm-assisted")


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
    connect: str | None = None,
    prefixes: Mapping[str, Sequence[str]] | None = None,
    zenoh_config: Path | None = None,
    log=print,
    progress=None,
) -> ScanResult:
    """One scan from its document: recorder + nodes, SCAN_START, wait for the end, then the Rerun view."""
    from prospect_flow.runtime.recording.reader import RecordingReader

    doc = scan_document(document, scene=scene, mode=mode, voxel_m=voxel_m, seed=seed, camera_scale=camera_scale)
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "scan.mcap"
    wall0 = time.monotonic()
    ended = threading.Event()
    result = ScanResult(recording, None)

    def on_event(env) -> None:
        msg = env.decode()
        if msg.state == pb.SCAN_ACQUIRING and not msg.node and progress is not None:
            progress.start(msg.planned)
        elif msg.state in (pb.SCAN_VIEWPOINT_DONE, pb.SCAN_VIEWPOINT_SKIPPED) and progress is not None:
            progress.advance()
        elif msg.state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED):
            result.finished = msg.state == pb.SCAN_FINISHED
            if msg.state == pb.SCAN_ABORTED:
                log(f"scan aborted ({pb.SkipReason.Name(msg.skip)}): {msg.detail}")
            ended.set()

    start = pb.ScanCommand(action=pb.SCAN_START, source="prospect scan")
    with emulated(doc, log=log):
        result.crashed = _drive(doc, recording, start, ended, on_event, in_process=in_process, log=log,
                                connect=connect, prefixes=prefixes, zenoh_config=zenoh_config, timeout_s=timeout_s)
    if not ended.is_set():
        raise ProspectError("the scan ended without a SCAN_FINISHED or SCAN_ABORTED progress message")
    result.wall_s = time.monotonic() - wall0
    _summarize(recording, result, RecordingReader)
    if view:
        from prospect_flow.viz.rerun_view import build_view

        result.view = out / "scan.rrd"
        build_view(recording, result.view)
    return result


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


def _drive(doc: ScanDocument, recording: Path, start: pb.ScanCommand, ended: threading.Event, on_event, *,
           in_process: bool, log, connect, prefixes, zenoh_config, timeout_s: float) -> list[str]:
    """Start the nodes, send SCAN_START, wait for the end (and the 4D cloud); the nodes that crashed."""
    if in_process:
        with graph.in_process(doc, recording) as group:
            group.bus.subscribe(topics.SCAN_PROGRESS.key, on_event)
            group.bus.publish(topics.SCAN_COMMAND.key, start)
            group.pump()
        return []
    with graph.processes(doc, recording, log=log, connect=connect, prefixes=prefixes,
                         zenoh_config=zenoh_config) as group:
        group.bus.subscribe(topics.SCAN_PROGRESS.key, on_event)
        group.bus.publish(topics.SCAN_COMMAND.key, start)
        deadline = time.monotonic() + timeout_s
        while not ended.wait(0.2):
            group.pump()
            if time.monotonic() > deadline:
                raise ProspectError(f"the scan did not finish within {timeout_s:g} s")
        # the annotator answers the scan's end with the (partial) 4D cloud, or says why there is none
        answers = (topics.SPECTRAL_CLOUD.key, topics.NODE_ERROR.key_for("annotator"))
        while not any(group.counts().get(k, 0) for k in answers) and time.monotonic() < deadline:
            group.pump()
            time.sleep(0.05)
        group.pump()
        return sorted(group.names[p] for p in group.reported)


def _summarize(recording: Path, result: ScanResult, reader_cls) -> None:
    from collections import Counter

    from prospect_flow.messages import from_ndarray

    reasons: Counter[str] = Counter()
    first = last = None  # the sim clock's span; a rig without a sim node: the scan progress stamps' (rig clock)
    progress: list[int] = []
    with reader_cls(recording) as reader:
        for rec in reader.messages([topics.SCAN_PROGRESS.key, topics.PLAN.key, topics.SPECTRAL_CLOUD.key,
                                    topics.CLOCK.key]):
            env = rec.envelope
            if env.topic == topics.CLOCK.key:
                first = env.stamp_ns if first is None else first
                last = env.stamp_ns
                continue
            msg = env.decode()
            if env.topic == topics.SCAN_PROGRESS.key:
                if env.stamp_ns > 0:  # before its first input the sequencer has no time yet
                    progress.append(env.stamp_ns)
            if env.topic == topics.PLAN.key:
                result.coverage_planned = msg.coverage
                result.planned = sum(1 for v in msg.viewpoints if v.feasible)
                for v in msg.viewpoints:
                    if not v.feasible:
                        reasons[f"planner: {pb.DropReason.Name(v.drop)}"] += 1
            elif env.topic == topics.SPECTRAL_CLOUD.key:
                count = from_ndarray(msg.observation_count)
                result.observed_fraction = float((count > 0).mean()) if count.size else 0.0
            elif msg.state == pb.SCAN_VIEWPOINT_DONE:
                result.done += 1
            elif msg.state == pb.SCAN_VIEWPOINT_SKIPPED:
                result.skipped += 1
                reasons[f"sequencer: {pb.SkipReason.Name(msg.skip)}"] += 1
    result.reasons = dict(reasons)
    if first is None and progress:
        first, last = min(progress), max(progress)
    result.sim_duration_s = (last - first) / 1e9 if first is not None else 0.0
