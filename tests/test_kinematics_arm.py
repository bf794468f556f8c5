"""UR3 arm (pinocchio): FK against the UR DH parameters, tool offset, DLS IK, reachability."""

import math

import numpy as np
import pytest

from prospect_flow.errors import ConfigError, KinematicsError, UnreachablePoseError
from prospect_flow.kinematics.arm import ArmModel, convex_hull, ur3_urdf_path
from prospect_flow.kinematics.metrics import rotation_error
from prospect_flow.kinematics.rotations import Pose, euler_zyx_to_matrix

ARM = ArmModel.ur3()
OFFSET = Pose([0.01, -0.02, 0.05], euler_zyx_to_matrix([0.3, 0.0, 0.0]))
ARM_TOOL = ArmModel.ur3(tool_offset=OFFSET)

# Universal Robots' published UR3 DH parameters (m, rad).
DH_D = (0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819)
DH_A = (0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_flange(q):
    t = np.eye(4)
    for qi, d, a, al in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        c, s, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array(
            [[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    # the URDF's base_link is the DH base turned by π about z
    return np.diag([-1.0, -1.0, 1.0, 1.0]) @ t


def test_urdf_is_found_offline():
    assert ur3_urdf_path().is_file()
    assert ARM.nq == 6
    with pytest.raises(ConfigError):
        ArmModel.ur3(urdf_path="/nonexistent/ur3.urdf")


def test_fk_matches_the_ur3_dh_model():
    rng = np.random.default_rng(0)
    qs = rng.uniform(-math.pi, math.pi, (50, 6))
    t, r = ARM.forward(qs)
    assert t.shape == (50, 3) and r.shape == (50, 3, 3)
    for q, ti, ri in zip(qs, t, r, strict=True):
        ref = dh_flange(q)
        np.testing.assert_allclose(ti, ref[:3, 3], atol=1e-9)
        np.testing.assert_allclose(ri, ref[:3, :3], atol=1e-9)


def test_tool_offset_is_composed_on_the_flange():
    rng = np.random.default_rng(1)
    q = rng.uniform(-math.pi, math.pi, (10, 6))
    t0, r0 = ARM.forward(q)
    t1, r1 = ARM_TOOL.forward(q)
    np.testing.assert_allclose(t1, t0 + r0 @ OFFSET.translation, atol=1e-12)
    np.testing.assert_allclose(r1, r0 @ OFFSET.rotation, atol=1e-12)


def test_ik_reaches_random_reachable_targets():
    rng = np.random.default_rng(2)
    qs = rng.uniform(-math.pi, math.pi, (40, 6))
    targets_t, targets_r = ARM_TOOL.forward(qs)
    for t, r in zip(targets_t, targets_r, strict=True):
        res = ARM_TOOL.inverse(t, r)
        assert res.success, res.reason
        assert ARM_TOOL.within_limits(res.q)
        t_got, r_got = ARM_TOOL.forward(res.q)
        assert np.linalg.norm(t_got - t) < 1e-3
        assert 2 * rotation_error(r_got, r) < 0.01  # geodesic angle
        np.testing.assert_array_equal(res.raise_if_failed(), res.q)


def test_ik_from_a_nearby_start_stays_close():
    q_true = np.array([0.3, -1.2, 1.4, -1.7, -1.57, 0.2])
    t, r = ARM.forward(q_true)
    res = ARM.inverse(t, r, q0=q_true + 0.05)
    assert res.success and res.iterations < 20
    np.testing.assert_allclose(res.q, q_true, atol=1e-4)


def test_unreachable_target_is_reported_not_returned():
    far = ARM.inverse(np.array([1.5, 0.0, 0.2]), np.eye(3), restarts=2)
    assert not far.success and "out of the arm's reach" in far.reason  # the closed form: no solution at all
    assert far.position_error > 0.5
    with pytest.raises(UnreachablePoseError, match="unreachable"):
        far.raise_if_failed()
    t, r = ARM.forward(np.array([0.3, -1.2, 1.4, -1.7, -1.57, 0.2]))
    ok = ARM.reachable(np.stack([t, [1.5, 0.0, 0.2]]), np.stack([r, np.eye(3)]), restarts=2)
    assert ok.tolist() == [True, False]


def test_joint_limits_and_bad_input():
    assert ARM.within_limits(np.zeros(6))
    assert not ARM.within_limits(np.array([0, 0, 3.5, 0, 0, 0]))  # elbow is limited to ±π
    with pytest.raises(KinematicsError):
        ARM.forward(np.zeros(5))
    with pytest.raises(KinematicsError):
        ARM.inverse(np.array([0.3, 0.0, np.nan]), np.eye(3))


def cube(centre, half):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return convex_hull(np.asarray(centre) + half * corners)


def test_collision_with_an_object_hull():
    arm = ArmModel.ur3(collision=True)
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.57, 0.2])
    elbow = arm.joint_positions(q)[2]  # elbow joint origin, on the upper arm / forearm
    hits = arm.collisions(q, cube(elbow, 0.02))
    assert hits and all(name.endswith("_0") for name in hits)
    assert any(name.startswith(("upper_arm", "forearm")) for name in hits)
    far = cube([1.5, 1.5, 0.0], 0.05)
    assert arm.collisions(q, far) == []
    assert arm.collisions(q, cube(elbow + [0.0, 0.0, 0.2], 0.02), margin=0.0) == []
    t, r = arm.forward(q)
    blocked = arm.feasibility(t, r, hull=cube(elbow, 0.02), q0=q)
    assert not blocked.feasible and "collides" in blocked.reason and blocked.q is None
    free = arm.feasibility(t, r, hull=far, q0=q)
    assert free.feasible and free.q is not None
    assert "unreachable" in arm.feasibility(np.array([1.5, 0.0, 0.2]), np.eye(3), restarts=1).reason
    with pytest.raises(ConfigError):
        ARM.collisions(q, far)
    with pytest.raises(KinematicsError):
        convex_hull(np.zeros((3, 3)))
