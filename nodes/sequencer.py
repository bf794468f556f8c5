"""Sequencer: runs a scan, one acquisition cycle per viewpoint (DESIGN.md):

references (dark: lamps off, fiber capped; white: lamps on, Spectralon) -> depth frame -> plan ->
for each viewpoint: move arm -> platform pose (IK, refused if unreachable) -> lamps off -> ToF ->
correct the pose to the target offset along the measured normal -> ToF again -> lamps on ->
integrate a raw spectrum -> publish the acquisition (measured probe pose + ToF) for the annotator.

Written as a coroutine: each step yields the requests to publish and what reply it waits for; the
node feeds replies in and turns a missed deadline (on its clock) into a skipped viewpoint with a
reason. Every path out of a viewpoint, and out of the scan, leaves the lamps off.

A contact (prospect/safety/contact: a motion touched the scene and stopped short) aborts the scan
(``on_contact = "abort"``, the default: a lab's sample is irreplaceable) without moving the platform
to its safe pose (moving while touching the rock could push into it), or fails the viewpoint it
happened at with SKIP_CONTACT (``on_contact = "skip"``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

import numpy as np

from prospect_flow import topics
from prospect_flow.errors import ConfigError, KinematicsError
from prospect_flow.kinematics.chain import probe_in_base
from prospect_flow.kinematics.collision import EndEffectorBodies, ObjectOccupancy, clearance
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.stewart import neutral_pose
from prospect_flow.kinematics.tof import match_surface
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose, to_pose
from prospect_flow.rig.document import node_document
from prospect_flow.runtime.clock import NS_PER_S
from prospect_flow.runtime.node import Node

KINEMATICS_ERRORS = topics.NODE_ERROR.key_for("kinematics")
PLANNER_ERRORS = topics.NODE_ERROR.key_for("planner")
ON_CONTACT = ("abort", "skip")
_DURING = {pb.MOTION_ARM: "an arm motion", pb.MOTION_PLATFORM: "a platform motion"}


def describe_contact(contact: pb.Contact) -> str:
    """E.g. "platform 1.2 mm into the scene at viewpoint 7 during a platform motion"."""
    h = contact.header
    where = f" at viewpoint {h.viewpoint_index}" if h.HasField("viewpoint_index") else ""
    return (f"{contact.body} {contact.depth_m * 1e3:.1f} mm into the {contact.obstacle}{where} "
            f"during {_DURING.get(contact.during, 'a motion')}")


@dataclass(frozen=True, slots=True)
class Params:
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
    plan_timeout: int = 120  # heartbeats to wait for the camera frame and the plan
    on_contact: str = "abort"  # a contact during the scan: "abort" it (lamps off, nothing moves) | "skip" the viewpoint

    def __post_init__(self) -> None:
        if self.on_contact not in ON_CONTACT:
            raise ConfigError(f"on_contact: expected 'abort' or 'skip', got {self.on_contact!r}")


class StepFailed(Exception):
    """A step of one viewpoint failed: the viewpoint is skipped with this reason (a SkipReason)."""

    def __init__(self, reason: int, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


class DeviceLost(StepFailed):
    """The node that answers a step stopped sending heartbeats: wait for it, then retry."""

    def __init__(self, node: str, what: str, detail: str = "") -> None:
        super().__init__(pb.SKIP_DEVICE_LOST, detail or f"{node} stopped answering (waiting for {what})")
        self.node = node


class _Abort(StepFailed):
    """The scan cannot go on: lamps off, SCAN_ABORTED."""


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


class Watchdog:
    """Who is alive, counted in recorder heartbeats (1 Hz, wall clock): a device node that died is
    noticed although sim time stops with it, and named from the outputs its NodeInfo declares."""

    def __init__(self, timeout: int) -> None:
        self.timeout = timeout
        self.recorder_beats = 0
        self.step_beats = 0  # recorder heartbeats since the current step began
        self.step_beat0 = 0
        self.last_seen: dict[str, int] = {}  # node -> recorder heartbeat count when last heard
        self.pids: dict[str, int] = {}
        self.restarted: dict[str, int] = {}  # node -> recorder heartbeat count when it came back as a new process
        self.owners: dict[str, str] = {}  # output pattern -> node (from NodeInfo)

    def on_info(self, info: pb.NodeInfo) -> None:
        for pattern in info.outputs:
            self.owners[pattern] = info.name
        if self.pids.setdefault(info.name, info.pid) != info.pid:  # the node was restarted
            self.pids[info.name] = info.pid
            self.restarted[info.name] = self.recorder_beats

    def on_health(self, health: pb.Health) -> bool:
        """Note a heartbeat; True when it is the recorder's (the watchdog's tick)."""
        self.last_seen[health.source] = self.recorder_beats
        if health.source != "recorder":
            return False
        self.recorder_beats += 1
        self.step_beats += 1
        return True

    def start_step(self) -> None:
        self.step_beats = 0
        self.step_beat0 = self.recorder_beats

    def silent(self, depends_on: tuple[str, ...]) -> list[str]:
        """The nodes publishing `depends_on` that went silent, or restarted (losing the request)."""
        owners = [node for topic in depends_on for pattern, node in self.owners.items()
                  if topics.intersects(pattern, topic)]
        return [n for n in owners if self.recorder_beats - self.last_seen.get(n, -10**9) >= self.timeout
                or self.restarted.get(n, -1) >= self.step_beat0]


class Sequencer(Node):
    name = "sequencer"
    inputs = (
        topics.SCAN_COMMAND.key, topics.CLOCK.key, topics.PLAN.key, topics.ARM_STATE.key, topics.SERVO_STATE.key,
        topics.STEWART_MEASURED.key, topics.LAMP_STATE.key, topics.TOF_RANGES.key, topics.SPECTRUM_RAW.key,
        KINEMATICS_ERRORS, PLANNER_ERRORS, topics.HEALTH.key, topics.NODE_INFO.key, topics.OCCUPANCY.key,
        topics.CONTACT.key,
    )
    outputs = (
        topics.SCAN_PROGRESS.key, topics.ARM_COMMAND.key, topics.STEWART_TARGET.key, topics.LAMP_COMMAND.key,
        topics.TOF_REQUEST.key, topics.SPECTRUM_REQUEST.key, topics.CAMERA_REQUEST.key, topics.ACQUISITION.key,
    )
    Params = Params

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        document = node_document(ctx)
        self.scan_id = document.scan.id
        self.geometry = document.rig.stewart  # the safe (neutral) pose
        self.script: Generator[Step, list, None] | None = None
        self.step: Step | None = None
        self.deadline_ns = 0
        self.ended = False
        self.watchdog = Watchdog(self.params.heartbeat_timeout)
        self.next_id = 0
        self.summary: dict[str, int] = {"planned": 0, "done": 0, "skipped": 0}
        self.occupancy = None  # the planner's (prospect/plan/occupancy): a correction is checked against it
        self.clearance_m = 0.0
        self.bodies = EndEffectorBodies.from_geometry(self.geometry)
        self.skips: Counter[int] = Counter()
        self.viewpoint: int | None = None  # the viewpoint being acquired
        self.failing: StepFailed | None = None  # why it is being skipped (a contact reported meanwhile replaces it)

    # -- the node ------------------------------------------------------------------------------
    def on_message(self, topic, msg):
        if topic == topics.SCAN_COMMAND.key:
            if msg.action == pb.SCAN_START and self.script is None:
                self.script, self.step, self.ended = self._scan(), None, False
                return self._advance(None)
            if msg.action == pb.SCAN_ABORT and self.script is not None:
                return self._throw(_Abort(pb.SKIP_OPERATOR_ABORT, f"aborted: {msg.detail or msg.source or 'operator'}"))
            return []
        if topics.intersects(topics.NODE_INFO.key, topic):  # who publishes what: for the watchdog's reasons
            self.watchdog.on_info(msg)
            return []
        if topic == topics.CONTACT.key:
            return self._on_contact(msg)
        if topic == topics.OCCUPANCY.key:  # what a normal correction must keep clear of
            self.occupancy, self.clearance_m = ObjectOccupancy.from_message(msg), msg.clearance_m
            return []
        expired = None
        if topics.intersects(topics.HEALTH.key, topic):
            if self.watchdog.on_health(msg):
                budget = self.step.heartbeats if self.step and self.step.heartbeats else self.params.heartbeat_timeout
                expired = self.step is not None and self.watchdog.step_beats >= budget
        if self.step is None:
            return []
        if self.step.accept is not None and self.step.accept(topic, msg):
            self.step.replies.append((topic, msg))
            if len(self.step.replies) >= self.step.count:
                return self._advance(self.step.replies)
            return []
        if expired:
            return self._throw(self._silent(self.step))
        if expired is not None:
            return []
        if self.ctx.clock.now_ns() > self.deadline_ns:
            return self._throw(StepFailed(pb.SKIP_TIMEOUT,
                                          f"timed out after {self.params.timeout_s:g} s waiting for {self.step.what}"))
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
            except StepFailed as e:  # the script could not even clean up: end the scan here
                self.script, self.step = None, None
                if not self.ended:
                    out.append(self._progress(pb.SCAN_ABORTED, skip=e.reason, detail=str(e)))
                break
            self.step = step
            out.extend(step.outputs)
            if step.accept is not None:
                self.deadline_ns = self.ctx.clock.now_ns() + int(self.params.timeout_s * NS_PER_S)
                self.watchdog.start_step()
                break
            replies = []
        return out

    def _throw(self, error: StepFailed):
        return self._advance([], error=error)

    def _on_contact(self, contact: pb.Contact):
        """A motion touched the scene and stopped short: abort the scan, or fail the viewpoint it happened
        at (joined by the viewpoint index; the arm's refusal of the move may have come first)."""
        if self.script is None or self.ended:
            return []  # not during a scan: the log has it (prospect check)
        h = contact.header
        at = h.viewpoint_index if h.HasField("viewpoint_index") else None
        detail = f"contact: {describe_contact(contact)}"
        failing = self.failing if at is not None and at == self.viewpoint else None
        if failing is not None:  # counted as skipped for the refusal: the contact is why
            self.summary["skipped"] -= 1
            self.skips[failing.reason] -= 1
            if not self.skips[failing.reason]:
                del self.skips[failing.reason]
        if self.params.on_contact == "abort":
            return self._throw(_Abort(pb.SKIP_CONTACT, detail))
        if failing is not None:
            self.summary["skipped"] += 1
            self.skips[pb.SKIP_CONTACT] += 1
            self.failing = StepFailed(pb.SKIP_CONTACT, detail)
            return []
        if at is not None and at == self.viewpoint:
            return self._throw(StepFailed(pb.SKIP_CONTACT, detail))
        return []  # not the viewpoint being acquired: nothing left to fail (the log has it)

    def _silent(self, step: Step) -> StepFailed:
        """Why a step got no answer for its heartbeat budget: a node gone silent (or restarted, which
        lost the request), or just no answer."""
        silent = self.watchdog.silent(step.depends_on)
        if step.heartbeats is None and silent:
            return DeviceLost(silent[0], step.what)
        return StepFailed(pb.SKIP_NO_ANSWER, f"no answer for {step.what} during {self.watchdog.step_beats} "
                          "recorder heartbeats: is its device node running?")

    # -- messages ------------------------------------------------------------------------------
    def _id(self) -> int:
        self.next_id += 1
        return self.next_id

    def _header(self, viewpoint: int | None = None, acquisition: int = 0) -> pb.Header:
        h = pb.Header(stamp_ns=self.ctx.clock.now_ns(), scan_id=self.scan_id, acquisition_id=acquisition)
        if viewpoint is not None:
            h.viewpoint_index = viewpoint
        return h

    def _progress(self, state: int, *, viewpoint: int | None = None, skip: int = pb.SKIP_NONE,
                  correction: int = pb.CORRECTION_NONE, node: str = "", detail: str = ""):
        if state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED):
            self.ended = True
        s = self.summary
        msg = pb.ScanProgress(state=state, planned=s["planned"], done=s["done"], skipped=s["skipped"], skip=skip,
                              correction=correction, node=node, detail=detail)
        msg.header.CopyFrom(self._header(viewpoint))
        for reason in sorted(self.skips):
            msg.skips.add(reason=reason, count=self.skips[reason])
        return topics.SCAN_PROGRESS.key, msg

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
            return t in (KINEMATICS_ERRORS, topics.STEWART_MEASURED.key) and m.header.acquisition_id == acq

        return Step([(topics.STEWART_TARGET.key, target)], accept, what="platform pose",
                    depends_on=(topics.STEWART_MEASURED.key, topics.SERVO_STATE.key))

    # -- the scan ------------------------------------------------------------------------------
    def _scan(self) -> Generator[Step, list, None]:
        p = self.params
        try:
            yield Step([self._progress(pb.SCAN_STARTED)])
            yield Step([self._progress(pb.SCAN_REFERENCES)])
            header = self._header()
            yield self._lamps(False, header)
            yield self._capture(pb.SPECTRUM_DARK, p.references, header)
            yield self._lamps(True, header)
            yield self._capture(pb.SPECTRUM_WHITE, p.references, header)
            yield self._lamps(False, header)
            yield Step([self._progress(pb.SCAN_PLANNING)])
            req = pb.CameraRequest(request_id=self._id())
            req.header.CopyFrom(self._header())
            # planning (occupancy, clearance at every roll and arm share, checked paths) takes seconds: it
            # gets its own watchdog budget, not a device step's
            (topic, plan), = yield Step([(topics.CAMERA_REQUEST.key, req)],
                                        lambda t, m: t in (topics.PLAN.key, PLANNER_ERRORS), what="the plan",
                                        heartbeats=self.params.plan_timeout)
            if topic == PLANNER_ERRORS:
                raise _Abort(pb.SKIP_PLAN_FAILED, plan.detail)
            feasible = [vp for vp in plan.viewpoints if vp.feasible]
            if p.max_viewpoints:
                feasible = feasible[: p.max_viewpoints]
            self.summary["planned"] = len(feasible)
            yield Step([self._progress(pb.SCAN_ACQUIRING)])
            for vp in feasible:
                yield from self._acquire(vp)
            yield self._lamps(False, self._header())
            yield Step([self._progress(pb.SCAN_FINISHED)])
        except StepFailed as e:
            node = e.node if isinstance(e, DeviceLost) else ""
            aborted = [self._progress(pb.SCAN_ABORTED, skip=e.reason, node=node, detail=str(e))]
            if e.reason != pb.SKIP_CONTACT:  # after a contact nothing moves: it could push into the rock
                aborted.append(self._safe_pose())
            yield Step(aborted)
            yield self._lamps(False, self._header())

    def _acquire(self, vp: pb.Viewpoint) -> Generator[Step, list, None]:
        """One viewpoint: skipped with a reason if a step fails; if a device node went silent, wait
        for it to come back and retry once (a node that does not come back ends the scan)."""
        self.viewpoint = vp.index
        try:
            for attempt in (1, 2):
                try:
                    yield from self._viewpoint(vp)
                    return
                except DeviceLost as e:
                    if attempt == 2:
                        raise
                    yield from self._wait_for(e.node, vp.index)
                except StepFailed as e:
                    if isinstance(e, _Abort):
                        raise
                    self.summary["skipped"] += 1
                    self.skips[e.reason] += 1
                    self.failing = e
                    try:
                        yield self._lamps(False, self._header(vp.index))
                    except DeviceLost as lost:
                        yield from self._wait_for(lost.node, vp.index)
                    finally:
                        e, self.failing = self.failing or e, None
                    skipped = self._progress(pb.SCAN_VIEWPOINT_SKIPPED, viewpoint=vp.index, skip=e.reason,
                                             detail=str(e))
                    yield Step([skipped])
                    return
        finally:
            self.viewpoint = None

    def _wait_for(self, node: str, viewpoint: int) -> Generator[Step, list, None]:
        """Lamps off and the platform to its safe pose (sent, not awaited), then wait for `node`."""
        cmd = pb.LampCommand(command_id=self._id(), on=False)
        cmd.header.CopyFrom(self._header(viewpoint))
        reason = f"{node} stopped answering: lamps off, waiting up to {self.params.resume_timeout} s for it"
        waiting = self._progress(pb.SCAN_WAITING, viewpoint=viewpoint, node=node, detail=reason)
        try:
            yield Step([waiting, (topics.LAMP_COMMAND.key, cmd), self._safe_pose()],
                       lambda t, m: t == topics.HEALTH.key_for(node), what=f"{node} to come back",
                       heartbeats=self.params.resume_timeout)
        except StepFailed as e:
            if isinstance(e, _Abort):
                raise
            raise DeviceLost(node, f"{node} to come back", str(e)) from None  # it did not: the scan ends
        yield Step([self._progress(pb.SCAN_ACQUIRING, viewpoint=viewpoint, node=node,
                                   detail=f"{node} is back: retrying viewpoint {viewpoint}")])

    def _viewpoint(self, vp: pb.Viewpoint) -> Generator[Step, list, None]:
        p = self.params
        acq = self._id()
        header = self._header(vp.index, acq)
        if vp.approach:
            # the planner's checked path: to the stand-off with the platform as it was, the platform to
            # this viewpoint's pose there, then in along the probe axis
            yield from self._move_arm(vp.approach[-1], vp.approach[:-1], header)
            measured = yield from self._settle(*from_pose(vp.stewart_pose), header)
            arm = yield from self._move_arm(vp.arm_pose, (), header)
        else:
            arm = yield from self._move_arm(vp.arm_pose, (), header)
            measured = yield from self._settle(*from_pose(vp.stewart_pose), header)
        yield self._lamps(False, header)
        (_, tof), = yield self._tof(header)
        correction, notes = pb.CORRECTION_NONE, []
        for _ in range(p.corrections):
            try:
                corrected = match_surface(Pose(*measured), np.asarray(tof.distance_m), p.target_offset_m,
                                          status=np.asarray(tof.status))
            except KinematicsError as e:
                if not any(s == pb.TOF_VALID for s in tof.status):
                    raise StepFailed(pb.SKIP_NO_VALID_TOF, f"ToF: {e}") from None
                correction = pb.CORRECTION_NO_SURFACE  # some range is valid: acquire at the planned pose
                notes.append(f"no normal correction ({e})")
                break
            unsafe = self._too_close(arm.pose, corrected)
            if unsafe:
                correction = pb.CORRECTION_REFUSED
                notes.append(f"normal correction refused: {unsafe}")
                break
            (topic, reply), = yield self._platform(corrected.translation, corrected.rotation, header)
            if topic == KINEMATICS_ERRORS:  # the corrected pose is out of reach: acquire at the planned one
                correction = pb.CORRECTION_REFUSED
                notes.append(f"normal correction refused: {reply.detail}")
                break
            correction = pb.CORRECTION_APPLIED
            measured = from_pose(reply.pose)
            (_, tof), = yield self._tof(header)
        if tof.lamps_on:
            raise StepFailed(pb.SKIP_TOF_LAMPS_ON, "ToF ranged with lamps on")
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
        done = self._progress(pb.SCAN_VIEWPOINT_DONE, viewpoint=vp.index, correction=correction,
                              detail="; ".join(notes))
        yield Step([(topics.ACQUISITION.key, acquisition), done])

    def _too_close(self, arm_pose, platform: Pose) -> str:
        """Why the platform at `platform` (with the tool at `arm_pose`) would break the plan's clearance, or ""."""
        if self.occupancy is None:
            return "no occupancy from the planner to check it against"
        c = clearance(self.occupancy, self.bodies, Pose(*from_pose(arm_pose)), platform,
                      horizon_m=self.clearance_m + 1e-3)
        if c.distance_m < self.clearance_m:
            return f"it would bring the {c.describe()} (clearance {self.clearance_m * 1e3:g} mm)"
        return ""

    def _move_arm(self, target, waypoints, header: pb.Header):
        cmd = pb.ArmCommand(command_id=self._id())
        cmd.header.CopyFrom(header)
        cmd.target.CopyFrom(target)
        cmd.waypoints.extend(waypoints)
        (_, arm), = yield Step([(topics.ARM_COMMAND.key, cmd)],
                               lambda t, m: t == topics.ARM_STATE.key and m.command_id == cmd.command_id,
                               what="the arm", depends_on=(topics.ARM_STATE.key,))
        if not arm.reached:
            raise StepFailed(pb.SKIP_ARM_NOT_REACHED, f"arm: {arm.error or 'target not reached'}")
        return arm

    def _safe_pose(self):
        """The platform's neutral pose (horns horizontal), sent without waiting: the device may be gone."""
        target = pb.StewartPose()
        target.header.CopyFrom(self._header())
        to_pose(*neutral_pose(self.geometry), out=target.pose)
        return topics.STEWART_TARGET.key, target

    def _settle(self, translation, rotation, header: pb.Header):
        (topic, reply), = yield self._platform(translation, rotation, header)
        if topic == KINEMATICS_ERRORS:
            raise StepFailed(pb.SKIP_PLATFORM_REFUSED, reply.detail)
        return from_pose(reply.pose)
