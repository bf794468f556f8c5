"""Safe scanning: on every scene and every planning mode no acquisition and no arm motion comes closer
than the clearance to the true scene surface (the sim's contact check, on the mesh the camera never
sees whole), and `prospect check` measures the clearance from the log alone."""

from __future__ import annotations

import numpy as np
import pytest

from prospect_flow import topics
from prospect_flow.apps.check import check
from prospect_flow.apps.scan import run_scan
from prospect_flow.kinematics.arm import UR3_HOME_RAD
from prospect_flow.kinematics.collision import EndEffectorBodies
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose
from prospect_flow.planning.motions import check_segment
from prospect_flow.planning.viewpoints import arm_model
from prospect_flow.rig.config import sim_world
from prospect_flow.rig.document import document_from_recording
from prospect_flow.runtime.recording import RecordingReader
from prospect_flow.sim.contact import SceneContact

CLEARANCE_M = 0.005


def true_clearances(recording) -> tuple[list[float], list[float]]:
    """Clearance (m) of the end effector and the arm's links to the true scene surface at every
    acquisition and along every arm path (sampled every 5 mm, the platform as last measured), from
    the recording and its scan document."""
    with RecordingReader(recording) as r:
        doc = document_from_recording(r.metadata(), source=str(recording))
        log = [(m.envelope.topic, m.envelope.decode()) for m in r.messages(
            [topics.ACQUISITION.key, topics.ARM_COMMAND.key, topics.ARM_STATE.key, topics.STEWART_MEASURED.key])]
    world = sim_world(doc.rig, seed=doc.seed)
    contact = SceneContact(world.scene, EndEffectorBodies.from_geometry(doc.rig.stewart))
    ur3 = arm_model()  # the arm's links too, at its joints as a Cartesian move takes them from home
    q = np.array(UR3_HOME_RAD)
    acquisitions, paths = [], []
    arm = platform = None

    def along(ts, rs, p):
        nonlocal q
        qs, ok = ur3.solve_along(ts, rs, q)
        assert ok.all()  # the arm reached every pose it was sent through
        q = qs[-1]
        return np.array([contact.clearance(Pose(t, r), p, arm_links=ur3.links(qk)).distance_m
                         for t, r, qk in zip(ts, rs, qs, strict=True)])

    for topic, msg in log:
        if topic == topics.ACQUISITION.key:
            tool = Pose(*from_pose(msg.arm_pose))
            acquisitions.append(float(along(tool.translation[None], tool.rotation[None],
                                            Pose(*from_pose(msg.stewart_pose)))[0]))
        elif topic == topics.ARM_STATE.key:
            arm = from_pose(msg.pose)
        elif topic == topics.STEWART_MEASURED.key:
            platform = Pose(*from_pose(msg.pose))
        elif arm is not None and platform is not None:
            poses = [arm, *(from_pose(w) for w in msg.waypoints), from_pose(msg.target)]
            for a, b in zip(poses, poses[1:], strict=False):
                d, _, _ = check_segment(a, b, lambda t, rot, p=platform: along(t, rot, p), step_m=0.005, step_rad=0.05)
                paths.append(d)
    return acquisitions, paths


@pytest.mark.parametrize("mode", ["arm-assisted", "normal", "three-axis", "no-rotation"])
@pytest.mark.parametrize("scene", ["boulder", "checker", "slab"])
def test_no_acquisition_and_no_motion_comes_closer_than_the_clearance(scene, mode, tmp_path):
    result = run_scan(tmp_path, scene=scene, mode=mode, voxel_m=0.05, camera_scale=0.25, in_process=True,
                      view=False, log=lambda s: None)
    assert result.finished and result.done >= 3, result.reasons
    acquisitions, paths = true_clearances(result.recording)
    assert len(acquisitions) == result.done and len(paths) >= 2 * result.done  # to the stand-off, then in
    print(f"{scene}/{mode}: {result.done} acquisitions, true clearance min {min(acquisitions) * 1e3:.1f} mm, "
          f"arm paths min {min(paths) * 1e3:.1f} mm")
    assert min(acquisitions) >= CLEARANCE_M and min(paths) >= CLEARANCE_M
    report = check(result.recording)
    assert report.violations == [] and report.min_clearance_m is not None and report.min_clearance_m >= 0
    with RecordingReader(result.recording) as r:
        plan = [m.envelope.decode() for m in r.messages([topics.PLAN.key])][-1]
    kept = [v for v in plan.viewpoints if v.feasible]
    assert all(len(v.approach) >= 1 for v in kept)  # every viewpoint has its checked path
    drops = {v.drop for v in plan.viewpoints if not v.feasible}
    assert drops <= {pb.DROP_STEWART_UNREACHABLE, pb.DROP_COLLISION, pb.DROP_PATH_BLOCKED}


def test_the_contact_check_sees_a_body_inside_the_object():
    from prospect_flow.kinematics.stewart import StewartGeometry, neutral_pose
    from prospect_flow.sim import SimRig
    from prospect_flow.sim.config import SimRigConfig

    g = StewartGeometry.prospect()
    rig = SimRig(SimRigConfig(scene="boulder"), geometry=g)
    contact = SceneContact(rig.scene, EndEffectorBodies.from_geometry(g))
    platform, down = Pose(*neutral_pose(geometry=g)), np.diag([1.0, -1.0, -1.0])
    top = float(rig.scene.vertices[:, 2].max())
    above = contact.clearance(Pose(np.array([*rig.scene.center_m[:2], top + 0.25]), down), platform)
    inside = contact.clearance(Pose(np.array([*rig.scene.center_m[:2], 0.12]), down), platform)
    assert above.distance_m > 0.05 and inside.distance_m <= 0 and inside.obstacle == "scene"
