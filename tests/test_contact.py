"""Contact as a runtime event: the simulated world checks every arm move and every platform motion
against the scene's true surface; a contact stops the motion short, switches the lamps off, goes on
the log (prospect/safety/contact), aborts the scan or skips its viewpoint, and `prospect check` flags it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import prospect

from prospect_flow import topics
from prospect_flow.apps import graph
from prospect_flow.apps.check import check
from prospect_flow.apps.scan import run_scan, scan_document
from prospect_flow.errors import ConfigError
from prospect_flow.kinematics.stewart import StewartGeometry, goal_ticks, inverse_kinematics
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose, to_pose
from prospect_flow.nodes.devices import ArmHandler, EStop
from prospect_flow.runtime.recording import RecordingReader
from prospect_flow.sim import SimRig, SimRigConfig
from prospect_flow.sim.contact import ContactStopError, Motion

DOWN = np.array([0.0, 0.0, -1.0])
PUSH_ID = 1_000_000  # the command id of the extra arm command the scans below get


@pytest.fixture
def rig() -> SimRig:
    return SimRig(SimRigConfig(scene="boulder", n_points=50_000), geometry=StewartGeometry.prospect())


def _probe_over_top(rig: SimRig, height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The tool pose that holds the probe `height_m` over the boulder's top, looking down."""
    return rig.tool_pose_for_probe(rig.scene.landmarks["top"] + [0.0, 0.0, height_m], DOWN)


def _clearance(rig: SimRig):
    w = rig.world
    return w.contact.clearance(w.tool_pose(), w.platform_pose(), w.servo_angles(),
                               arm_links=w.arm_model.links(w.arm_joints_rad))


def test_an_arm_move_into_the_rock_stops_short_with_the_lamps_off(rig):
    rig.arm.move_tool(*_probe_over_top(rig, 0.05))
    assert rig.world.drain_contacts() == [] and _clearance(rig).distance_m > 0.01
    rig.tof_lamp.set_lamps(True)
    target = _probe_over_top(rig, -0.02)  # 2 cm into the rock
    t0 = rig.clock.now_ns()
    with pytest.raises(ContactStopError, match=r"^protective stop: contact: .* mm into the scene during the arm"):
        rig.arm.move_tool(*target)
    (event,) = rig.world.drain_contacts()
    assert event.during is Motion.ARM and event.obstacle == "scene" and 0.0 <= event.depth_m < 2e-3
    assert event.body in {"probe", "platform"} or event.body.startswith(("rod", "horn"))
    assert t0 < event.stamp_ns == rig.clock.now_ns()  # the move took its time up to the contact
    assert not rig.world.lamps_on
    stopped = rig.world.tool_pose().translation
    assert stopped[2] > target[0][2] + 0.01  # short of the target, above it
    assert 0.0 < _clearance(rig).distance_m < 1e-3  # at the last clear pose: just off the rock
    assert rig.world.drain_contacts() == []  # drained once


def test_the_arm_handler_answers_a_contact_as_a_failed_move(rig):
    rig.arm.move_tool(*_probe_over_top(rig, 0.05))
    handler = ArmHandler(rig.arm, rig.clock, EStop())
    cmd = pb.ArmCommand(command_id=7)
    cmd.header.viewpoint_index = 3
    to_pose(*_probe_over_top(rig, -0.02), out=cmd.target)
    (_, state), *_ = handler.on_command(cmd)
    assert not state.reached and state.error.startswith("protective stop: contact")
    assert state.command_id == 7 and state.header.viewpoint_index == 3
    np.testing.assert_allclose(from_pose(state.pose)[0], rig.world.tool_pose().translation)  # where it stopped
    assert len(rig.world.drain_contacts()) == 1


def test_a_platform_motion_into_the_surface_stops_at_its_last_clear_pose(rig):
    g = rig.geometry
    rig.arm.move_tool(*_probe_over_top(rig, 0.012))  # the platform disk 8 mm over the rock
    gap = _clearance(rig).distance_m
    rig.tof_lamp.set_lamps(True)
    start = rig.world.platform_pose()
    goal = start.translation + [0.0, 0.0, 0.018]  # 18 mm out along the probe axis: 10 mm into the rock
    t0 = rig.clock.now_ns()
    rig.servos.write_goal_ticks(goal_ticks(inverse_kinematics(goal, start.rotation, g), g))
    (event,) = rig.world.drain_contacts()
    assert event.during is Motion.PLATFORM and event.obstacle == "scene"
    assert event.body in {"probe", "platform"} and 0.0 <= event.depth_m < 1e-3
    assert not rig.world.lamps_on
    stop = rig.world.commanded_platform_pose().translation  # the servos' goal: the last clear pose
    assert stop[2] - start.translation[2] == pytest.approx(gap, abs=1e-3)
    np.testing.assert_allclose(stop, event.platform_pose.translation, atol=1e-3)
    rig.wait_until_settled()
    assert t0 < event.stamp_ns <= rig.clock.now_ns()  # when the servos reach it, on the way
    assert np.linalg.norm(rig.world.platform_pose().translation - stop) < 6e-3  # the servos' error (paper: 3.7 mm)
    assert _clearance(rig).distance_m > -1e-3
    rig.arm.move_tool(*_probe_over_top(rig, 0.05))  # the arm may back off from there
    assert rig.world.drain_contacts() == []


def test_moves_that_keep_clear_are_unchanged(rig):
    far = _probe_over_top(rig, 0.10)
    planned = rig.arm.plan_move(*far)
    assert planned.contact is None
    rig.arm.move_tool(*far)
    assert rig.world.contacts == ()


def _push_scan(tmp_path, on_contact: str, *, at: int = 1):
    """An in-process boulder scan (4 viewpoints) in which, once the arm stands at the measuring pose of
    the `at`-th viewpoint (from 0), an extra ArmCommand with that viewpoint's ids (an operator's)
    pushes the tool 5 cm on toward the rock. Returns the recording and the pushed viewpoint's index."""
    doc = scan_document(camera_scale=0.25).with_overrides(
        {"sequencer": {"max_viewpoints": "4", "on_contact": f'"{on_contact}"'}})
    tmp_path.mkdir(parents=True, exist_ok=True)
    recording = tmp_path / "scan.mcap"
    finals: set[int] = set()
    reached: list[int] = []
    with graph.in_process(doc, recording) as group:
        bus = group.bus

        def on_command(env):
            cmd = env.decode()
            if not cmd.waypoints and cmd.command_id != PUSH_ID:  # the final approach, in along the probe axis
                finals.add(cmd.command_id)

        def on_state(env):
            state = env.decode()
            if not (state.reached and state.command_id in finals):
                return
            reached.append(state.header.viewpoint_index)
            if len(reached) == at + 1:
                t, r = from_pose(state.pose)
                push = pb.ArmCommand(command_id=PUSH_ID)
                push.header.CopyFrom(state.header)
                to_pose(t + 0.05 * r[:, 2], r, out=push.target)  # tool z: toward the object
                bus.publish(topics.ARM_COMMAND.key, push)

        bus.subscribe(topics.ARM_COMMAND.key, on_command)
        bus.subscribe(topics.ARM_STATE.key, on_state)
        bus.publish(topics.SCAN_COMMAND.key, pb.ScanCommand(action=pb.SCAN_START, source="test_contact"))
        group.pump()
    assert len(reached) > at
    return recording, reached[at]


def _log(recording, *keys):
    with RecordingReader(recording) as r:
        return [(m.envelope.topic, m.envelope.decode(), m.envelope.payload) for m in r.messages(list(keys))]


def test_a_contact_aborts_the_scan_and_nothing_moves_after_it(tmp_path):
    recording, pushed = _push_scan(tmp_path, "abort")
    log = _log(recording, topics.CONTACT.key, topics.SCAN_PROGRESS.key, topics.STEWART_TARGET.key,
               topics.ARM_COMMAND.key, topics.LAMP_STATE.key)
    (contact,) = [m for t, m, _ in log if t == topics.CONTACT.key]
    assert contact.header.viewpoint_index == pushed and contact.during == pb.MOTION_ARM and contact.depth_m >= 0
    progress = [m for t, m, _ in log if t == topics.SCAN_PROGRESS.key]
    (abort,) = [p for p in progress if p.state == pb.SCAN_ABORTED]
    assert progress[-1] is abort and abort.skip == pb.SKIP_CONTACT
    assert abort.detail.startswith("contact: ") and f"at viewpoint {pushed} during an arm motion" in abort.detail
    assert abort.skipped == 0 and not any(s.reason == pb.SKIP_CONTACT for s in abort.skips)
    after = [(t, m) for t, m, _ in log if m.header.stamp_ns >= abort.header.stamp_ns]
    assert not any(t in (topics.STEWART_TARGET.key, topics.ARM_COMMAND.key) for t, _ in after)  # no safe pose
    lamps = [m for t, m, _ in log if t == topics.LAMP_STATE.key]
    assert not lamps[-1].on
    again, _ = _push_scan(tmp_path / "again", "abort")  # the same seed: the same log, bit for bit
    for key in (topics.CONTACT.key, topics.SCAN_PROGRESS.key, topics.ARM_STATE.key):
        assert [p for *_, p in _log(recording, key)] == [p for *_, p in _log(again, key)], key


def test_a_contact_skips_its_viewpoint_and_check_flags_it(tmp_path):
    recording, pushed = _push_scan(tmp_path, "skip")
    log = _log(recording, topics.CONTACT.key, topics.SCAN_PROGRESS.key)
    contacts = [m for t, m, _ in log if t == topics.CONTACT.key]
    assert [c.header.viewpoint_index for c in contacts] == [pushed]
    progress = [m for t, m, _ in log if t == topics.SCAN_PROGRESS.key]
    (skipped,) = [p for p in progress if p.state == pb.SCAN_VIEWPOINT_SKIPPED]
    assert skipped.header.viewpoint_index == pushed and skipped.skip == pb.SKIP_CONTACT
    assert skipped.detail.startswith("contact: ")
    end = progress[-1]
    assert end.state == pb.SCAN_FINISHED and end.done == end.planned - 1 == 3 and end.skipped == 1
    assert [(s.reason, s.count) for s in end.skips] == [(pb.SKIP_CONTACT, 1)]

    report = check(recording)
    flagged = [v for v in report.violations if v.rule == "contact"]
    assert len(flagged) == 1 and report.looked["contact"] > 8
    assert f"mm into the scene at viewpoint {pushed} during an arm motion" in flagged[0].detail
    out = prospect("check", str(recording))
    assert out.returncode == 1 and "prospect: check: contact: prospect/safety/contact[0]" in out.stderr


def test_the_default_scan_touches_nothing(tmp_path):
    result = run_scan(tmp_path, in_process=True, view=False, log=lambda s: None)
    assert result.finished and result.done > 10
    assert _log(result.recording, topics.CONTACT.key) == []
    assert not [v for v in check(result.recording).violations if v.rule == "contact"]


def test_on_contact_takes_abort_or_skip():
    assert scan_document().node("sequencer").params.on_contact == "abort"  # a lab's sample is irreplaceable
    with pytest.raises(ConfigError, match=r"^nodes\.sequencer\.on_contact: expected 'abort' or 'skip', got 'go on'$"):
        scan_document().with_overrides({"sequencer": {"on_contact": '"go on"'}})

