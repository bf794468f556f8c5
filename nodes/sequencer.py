"""Sequencer: runs a scan, one acquisition cycle per viewpoint (DESIGN.md):

references (dark: lamps off, fiber capped; white: lamps on, Spectralon) -> depth frame -> plan ->
for each viewpoint: move arm -> platform pose (IK, refused if unreachable) -> lamps off -> ToF ->
correct the pose to the target offset along the measured normal -> ToF again -> lamps on ->
integrate a raw spectrum -> publish the acquisition (measured probe pose + ToF) for the annotator.

Written as a coroutine: each step yields the requests to publish and what reply it waits for; the
node feeds replies in and turns a missed deadline (on its clock) into a skipped viewpoint with a
reason. Every path out of a viewpoint, and out of the scan, leaves the lamps off.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field

import numpy as np

from prospect_flow import topics
from prospect_flow.clock import NS_PER_S
from prospect_flow.errors import KinematicsError
from prospect_flow.kinematics.chain import probe_in_base
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.tof import match_surface
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose, to_pose
from prospect_flow.node import Node

KINEMATICS_EVENTS = topics.NODE_EVENT.key_for("kinematics")
PLANNER_EVENTS = topics.NODE_EVENT.key_for("planner")


@dataclass(frozen=True, slots=True)
class Params:
    scan_id: str = "scan"
    integration_time_us: int = 10_000
    references: int = 10  # captures per dark/white reference (paper: median of 10)
    target_offset_m: float = 0.03  # fiber tip to surface along the normal (paper: 3 cm)
    corrections: int = 1  # ToF normal-matching iterations per viewpoint
    timeout_s: float = 30.0  # per step, on the sim/wall clock
    max_viewpoints: int = 0  # 0: every feasible viewpoint of the plan
    epsilon_m: float = 0.005  # recorded with the acquisition: cone depth = max ToF + epsilon
    # live watchdog: a step unanswered while the recorder sent this many heartbeats (1 Hz wall clock)
    # fails, so a dead device node is noticed even though sim time stops with it
    heartbeat_timeout: int = 5
    resume_timeout: int = 60  # heartbeats to wait for a device node that stopped answering to come back


class StepFailed(Exception):
    """A step of one viewpoint failed: the viewpoint is skipped with this reason."""


class DeviceLost(StepFailed):
    """The node that answers a step stopped sending heartbeats: wait for it, then retry."""

    def __init__(self, node: str, what: str) -> None:
        super().__init__(f"{node} stopped answering (waiting for {what})")
        self.node = node


@dataclass
class Step:
    """Publish `outputs`, then wait until `accept` has taken `count` replies (or none to wait for)."""

    outputs: list = field(default_factory=list)
    accept: Callable[[str, object], bool] | None = None
    count: int = 1
    what: str = ""
    replies: list = field(default_factory=list)
    heartbeats: int | None = None  # watchdog budget in recorder heartbeats (None: Params.heartbeat_timeout)
    depends_on: tuple[str, ...] = ()  # topics whose publishers must be alive for the reply to come


class Sequencer(Node):
    name = "sequencer"
    inputs = (
        topics.SCAN_COMMAND.key, topics.CLOCK.key, topics.PLAN.key, topics.ARM_STATE.key, topics.SERVO_STATE.key,
        topics.STEWART_MEASURED.key, topics.LAMP_STATE.key, topics.TOF_RANGES.key, topics.SPECTRUM_RAW.key,
        KINEMATICS_EVENTS, PLANNER_EVENTS, topics.HEALTH.key, topics.NODE_INFO.key,
    )
    outputs = (
        topics.SCAN_EVENT.key, topics.ARM_COMMAND.key, topics.STEWART_TARGET.key, topics.LAMP_COMMAND.key,
        topics.TOF_REQUEST.key, topics.SPECTRUM_REQUEST.key, topics.CAMERA_REQUEST.key, topics.ACQUISITION.key,
    )
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.script: Generator[Step, list, None] | None = None
        self.step: Step | None = None
        self.deadline_ns = 0
        self.ended = False
        self.beats = 0
        self.recorder_beats = 0
        self.last_seen: dict[str, int] = {}  # node -> recorder heartbeat count when last heard
        self.pids: dict[str, int] = {}
        self.restarted: dict[str, int] = {}  # node -> recorder heartbeat count when it came back as a new process
        self.step_beat0 = 0
        self.owners: dict[str, str] = {}  # output pattern -> node (from NodeInfo)
        self.next_id = 0
        self.summary: dict[str, int] = {"planned": 0, "done": 0, "skipped": 0}
        self.reasons: list[str] = []

    # -- the node ------------------------------------------------------------------------------
    def on_message(self, topic, msg):
        if topic == topics.SCAN_COMMAND.key:
            if msg.state == pb.SCAN_STARTED and self.script is None:
                self.script, self.step, self.ended = self._scan(), None, False
                return self._advance(None)
            if msg.state == pb.SCAN_ABORTED and self.script is not None:
                return self._throw(StepFailed(f"aborted: {msg.reason or 'operator'}"), abort=True)
            return []
        if topics.intersects(topics.NODE_INFO.key, topic):  # who publishes what: for the watchdog's reasons
            for pattern in msg.outputs:
                self.owners[pattern] = msg.name
            if self.pids.setdefault(msg.name, msg.pid) != msg.pid:  # the node was restarted
                self.pids[msg.name] = msg.pid
                self.restarted[msg.name] = self.recorder_beats
            return []
        watchdog = None
        if topic.startswith("prospect/health/"):
            self.last_seen[msg.source] = self.recorder_beats
            if msg.source == "recorder":
                self.recorder_beats += 1
                self.beats += 1
                budget = self.step.heartbeats if self.step and self.step.heartbeats else self.params.heartbeat_timeout
                watchdog = self.step is not None and self.beats >= budget
        if self.step is None:
            return []
        if self.step.accept is not None and self.step.accept(topic, msg):
            self.step.replies.append((topic, msg))
            if len(self.step.replies) >= self.step.count:
                return self._advance(self.step.replies)
            return []
        if watchdog:
            return self._throw(self._silent(self.step))
        if watchdog is not None:
            return []
        if self.ctx.clock.now_ns() > self.deadline_ns:
            return self._throw(StepFailed(f"timed out after {self.params.timeout_s:g} s waiting for {self.step.what}"))
        return []

    def _advance(self, replies, *, error: Exception | None = None):
        """Run the script to its next wait, publishing what each step asks for."""
        out = []
        while self.script is not None:
            try:
                if error is not None:
                    step, error = self.script.throw(error), None
                elif self.step is None:
                    step = next(self.script)
                else:
                    step = self.script.send(replies)
            except StopIteration:
                self.script, self.step = None, None
                break
            except (StepFailed, _Abort) as e:  # the script could not even clean up: end the scan here
                self.script, self.step = None, None
                if not self.ended:
                    out.append(self._event(pb.SCAN_ABORTED, str(e)))
                break
            self.step = step
            out.extend(step.outputs)
            if step.accept is not None:
                self.deadline_ns = self.ctx.clock.now_ns() + int(self.params.timeout_s * NS_PER_S)
                self.beats = 0
                self.step_beat0 = self.recorder_beats
                break
            replies = []
        return out

    def _throw(self, error: Exception, *, abort: bool = False):
        return self._advance([], error=_Abort(str(error)) if abort else error)

    def _silent(self, step: Step) -> StepFailed:
        """Why a step got no answer for its heartbeat budget: a node gone silent (or restarted, which
        lost the request), or just no answer."""
        owners = [node for topic in step.depends_on for pattern, node in self.owners.items()
                  if topics.intersects(pattern, topic)]
        silent = [n for n in owners if self.recorder_beats - self.last_seen.get(n, -10**9)
                  >= self.params.heartbeat_timeout or self.restarted.get(n, -1) >= self.step_beat0]
        if step.heartbeats is None and silent:
            return DeviceLost(silent[0], step.what)
        return StepFailed(f"no answer for {step.what} during {self.beats} recorder heartbeats: "
                          "is its device node running?")

    # -- messages ------------------------------------------------------------------------------
    def _id(self) -> int:
        self.next_id += 1
        return self.next_id

    def _header(self, viewpoint: int | None = None, acquisition: int = 0) -> pb.Header:
        h = pb.Header(stamp_ns=self.ctx.clock.now_ns(), scan_id=self.params.scan_id, acquisition_id=acquisition)
        if viewpoint is not None:
            h.viewpoint_index = viewpoint
        return h

    def _event(self, state: int, reason: str = "", viewpoint: int | None = None):
        if state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED):
            self.ended = True
        event = pb.ScanEvent(state=state, reason=reason, source=self.name)
        event.header.CopyFrom(self._header(viewpoint))
        return topics.SCAN_EVENT.key, event

    def _lamps(self, on: bool, header: pb.Header) -> Step:
        cmd = pb.LampCommand(command_id=self._id(), on=on)
        cmd.header.CopyFrom(header)
        return Step([(topics.LAMP_COMMAND.key, cmd)],
                    lambda t, m: t == topics.LAMP_STATE.key and m.command_id == cmd.command_id,
                    what=f"lamps {'on' if on else 'off'}", depends_on=(topics.LAMP_STATE.key,))

    def _capture(self, kind: int, count: int, header: pb.Header) -> Step:
        req = pb.CaptureRequest(request_id=self._id(), kind=kind, count=count,
                                integration_time_us=self.params.integration_time_us)
        req.header.CopyFrom(header)
        return Step([(topics.SPECTRUM_REQUEST.key, req)],
                    lambda t, m: t == topics.SPECTRUM_RAW.key and m.request_id == req.request_id,
                    count=count, what=f"{count} {pb.SpectrumKind.Name(kind).lower()} spectra",
                    depends_on=(topics.SPECTRUM_RAW.key,))

    def _tof(self, header: pb.Header) -> Step:
        req = pb.ToFRequest(request_id=self._id())
        req.header.CopyFrom(header)
        return Step([(topics.TOF_REQUEST.key, req)],
                    lambda t, m: t == topics.TOF_RANGES.key and m.request_id == req.request_id, what="ToF ranges",
                    depends_on=(topics.TOF_RANGES.key,))

    def _platform(self, translation, rotation, header: pb.Header) -> Step:
        """Command a platform pose; wait for the servos to settle and the measured pose (or a refusal)."""
        target = pb.StewartPose()
        target.header.CopyFrom(header)
        to_pose(translation, rotation, out=target.pose)
        acq = header.acquisition_id

        def accept(t, m) -> bool:  # the first of: the measured pose, or the kinematics node's refusal
            return t in (KINEMATICS_EVENTS, topics.STEWART_MEASURED.key) and m.header.acquisition_id == acq

        return Step([(topics.STEWART_TARGET.key, target)], accept, what="platform pose",
                    depends_on=(topics.STEWART_MEASURED.key, topics.SERVO_STATE.key))

    # -- the scan ------------------------------------------------------------------------------
    def _scan(self) -> Generator[Step, list, None]:
        p = self.params
        try:
            yield Step([self._event(pb.SCAN_STARTED)])
            yield Step([self._event(pb.SCAN_REFERENCES)])
            header = self._header()
            yield self._lamps(False, header)
            yield self._capture(pb.SPECTRUM_DARK, p.references, header)
            yield self._lamps(True, header)
            yield self._capture(pb.SPECTRUM_WHITE, p.references, header)
            yield self._lamps(False, header)
            yield Step([self._event(pb.SCAN_PLANNING)])
            req = pb.CameraRequest(request_id=self._id())
            req.header.CopyFrom(self._header())
            (topic, plan), = yield Step([(topics.CAMERA_REQUEST.key, req)],
                                        lambda t, m: t in (topics.PLAN.key, PLANNER_EVENTS), what="the plan")
            if topic == PLANNER_EVENTS:
                raise _Abort(plan.reason)
            feasible = [vp for vp in plan.viewpoints if vp.feasible]
            if p.max_viewpoints:
                feasible = feasible[: p.max_viewpoints]
            self.summary["planned"] = len(feasible)
            yield Step([self._event(pb.SCAN_ACQUIRING, f"{len(feasible)} viewpoints")])
            for vp in feasible:
                yield from self._acquire(vp)
            yield self._lamps(False, self._header())
            done = self.summary
            yield Step([self._event(pb.SCAN_FINISHED, f"{done['done']} done, {done['skipped']} skipped")])
        except (_Abort, StepFailed) as e:
            yield Step([self._event(pb.SCAN_ABORTED, str(e)), self._safe_pose()])
            yield self._lamps(False, self._header())

    def _acquire(self, vp: pb.Viewpoint) -> Generator[Step, list, None]:
        """One viewpoint: skipped with a reason if a step fails; if a device node went silent, wait
        for it to come back and retry once (a node that does not come back ends the scan)."""
        for attempt in (1, 2):
            try:
                yield from self._viewpoint(vp)
                return
            except DeviceLost as e:
                if attempt == 2:
                    raise
                yield from self._wait_for(e.node, vp.index)
            except StepFailed as e:
                self.summary["skipped"] += 1
                self.reasons.append(str(e))
                try:
                    yield self._lamps(False, self._header(vp.index))
                except DeviceLost as lost:
                    yield from self._wait_for(lost.node, vp.index)
                yield Step([self._event(pb.SCAN_VIEWPOINT_SKIPPED, str(e), vp.index)])
                return

    def _wait_for(self, node: str, viewpoint: int) -> Generator[Step, list, None]:
        """Lamps off and the platform to its safe pose (sent, not awaited), then wait for `node`."""
        cmd = pb.LampCommand(command_id=self._id(), on=False)
        cmd.header.CopyFrom(self._header(viewpoint))
        reason = f"{node} stopped answering: lamps off, waiting up to {self.params.resume_timeout} s for it"
        yield Step([self._event(pb.SCAN_ERROR, reason, viewpoint), (topics.LAMP_COMMAND.key, cmd), self._safe_pose()],
                   lambda t, m: t == topics.HEALTH.key_for(node), what=f"{node} to come back",
                   heartbeats=self.params.resume_timeout)
        yield Step([self._event(pb.SCAN_ACQUIRING, f"{node} is back: retrying viewpoint {viewpoint}", viewpoint)])

    def _viewpoint(self, vp: pb.Viewpoint) -> Generator[Step, list, None]:
        p = self.params
        acq = self._id()
        header = self._header(vp.index, acq)
        cmd = pb.ArmCommand(command_id=self._id())
        cmd.header.CopyFrom(header)
        cmd.target.CopyFrom(vp.arm_pose)
        (_, arm), = yield Step([(topics.ARM_COMMAND.key, cmd)],
                               lambda t, m: t == topics.ARM_STATE.key and m.command_id == cmd.command_id,
                               what="the arm", depends_on=(topics.ARM_STATE.key,))
        if not arm.reached:
            raise StepFailed(f"arm: {arm.error or 'target not reached'}")
        measured = yield from self._settle(*from_pose(vp.stewart_pose), header)
        yield self._lamps(False, header)
        (_, tof), = yield self._tof(header)
        notes = []
        for _ in range(p.corrections):
            try:
                corrected = match_surface(Pose(*measured), np.asarray(tof.distance_m), p.target_offset_m,
                                          status=np.asarray(tof.status))
            except KinematicsError as e:
                if not any(s == pb.TOF_VALID for s in tof.status):
                    raise StepFailed(f"ToF: {e}") from None
                notes.append(f"no normal correction ({e})")  # some range is valid: acquire at the planned pose
                break
            (topic, reply), = yield self._platform(corrected.translation, corrected.rotation, header)
            if topic == KINEMATICS_EVENTS:  # the corrected pose is out of reach: acquire at the planned one
                notes.append(f"normal correction refused ({reply.reason.split(':')[0]})")
                break
            measured = from_pose(reply.pose)
            (_, tof), = yield self._tof(header)
        if tof.lamps_on:
            raise StepFailed("ToF ranged with lamps on")
        yield self._lamps(True, header)
        (_, raw), = yield self._capture(pb.SPECTRUM_SAMPLE, 1, header)
        yield self._lamps(False, header)
        tip, rotation = probe_in_base(*from_pose(arm.pose), *measured)
        acquisition = pb.Acquisition(tof_distance_m=list(tof.distance_m), tof_status=list(tof.status))
        acquisition.header.CopyFrom(header)
        valid = [d for d, s in zip(tof.distance_m, tof.status, strict=False) if s == pb.TOF_VALID]
        acquisition.depth_m = (max(valid) if valid else 0.0) + p.epsilon_m
        to_pose(tip, rotation, out=acquisition.probe_pose)
        acquisition.arm_pose.CopyFrom(arm.pose)
        to_pose(*measured, out=acquisition.stewart_pose)
        self.summary["done"] += 1
        done = self._event(pb.SCAN_VIEWPOINT_DONE, "; ".join(notes), vp.index)
        yield Step([(topics.ACQUISITION.key, acquisition), done])

    def _safe_pose(self):
        """The platform's neutral pose (horns horizontal), sent without waiting: the device may be gone."""
        from prospect_flow.kinematics.stewart import neutral_pose

        target = pb.StewartPose()
        target.header.CopyFrom(self._header())
        to_pose(*neutral_pose(), out=target.pose)
        return topics.STEWART_TARGET.key, target

    def _settle(self, translation, rotation, header: pb.Header):
        (topic, reply), = yield self._platform(translation, rotation, header)
        if topic == KINEMATICS_EVENTS:
            raise StepFailed(reply.reason)
        return from_pose(reply.pose)


class _Abort(Exception):
    """The scan cannot go on: lamps off, SCAN_ABORTED."""
