"""Simulated rig devices: protocol conformance, one contract test per device, servo backlash, ToF, determinism."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from prospect_flow.drivers.protocols import Arm, DepthCamera, ServoBus, Spectrometer, ToFLampBoard, ToFReading
from prospect_flow.errors import ConfigError, DriverError, UnreachablePoseError
from prospect_flow.kinematics.metrics import pose_error_stats
from prospect_flow.kinematics.rotations import Pose, euler_zyx_to_matrix
from prospect_flow.kinematics.stewart import (
    PoseBox,
    StewartGeometry,
    forward_kinematics,
    goal_ticks,
    inverse_kinematics,
)
from prospect_flow.kinematics.tof import VL53L4CDStatus, estimate_surface
from prospect_flow.sim import CameraSimConfig, ServoSimConfig, SimRig, SimRigConfig, World

SECOND = 1_000_000_000
DOWN = np.array([0.0, 0.0, -1.0])


GEOMETRY = StewartGeometry.prospect()


def rig_for(scene: str = "checker", **kwargs) -> SimRig:
    return SimRig(SimRigConfig(scene=scene, n_points=150_000, **kwargs), geometry=GEOMETRY)


def probe_over(rig: SimRig, point, height: float, axis=DOWN) -> None:
    rig.arm.move_tool(*rig.tool_pose_for_probe(np.asarray(point) + [0.0, 0.0, height], axis))


def test_devices_implement_the_driver_protocols():
    rig = rig_for()
    for device, protocol in (
        (rig.servos, ServoBus),
        (rig.tof_lamp, ToFLampBoard),
        (rig.spectrometer, Spectrometer),
        (rig.arm, Arm),
        (rig.camera, DepthCamera),
    ):
        assert isinstance(device, protocol), type(device).__name__
    with rig:
        pass
    for call in (
        lambda: rig.servos.read_present_ticks(),
        lambda: rig.tof_lamp.read_ranges(),
        lambda: rig.spectrometer.capture(),
        lambda: rig.arm.tool_pose(),
        lambda: rig.camera.capture(),
    ):
        with pytest.raises(DriverError, match="closed"):
            call()
    assert not rig.tof_lamp.lamps_on


def test_servo_bus_contract():
    rig = rig_for()
    bus, cal = rig.servos, rig.geometry.servos
    assert bus.ids == (1, 2, 3, 4, 5, 6)
    home = bus.read_present_ticks()
    assert home.dtype == np.int64 and home.shape == (6,)
    np.testing.assert_array_equal(home, cal.zero_ticks)  # powered up at neutral
    before = rig.clock.now_ns()
    bad = home.copy()
    bad[[1, 4]] = cal.tick_max[[1, 4]] + 1
    with pytest.raises(DriverError, match="servo 2.*servo 5"):
        bus.write_goal_ticks(bad)
    with pytest.raises(DriverError):
        bus.write_goal_ticks(home[:5])
    with pytest.raises(DriverError):
        bus.write_goal_ticks(home + 0.5)
    assert rig.clock.now_ns() == before  # refused before a byte was written
    np.testing.assert_array_equal(bus.read_present_ticks(), home)
    np.testing.assert_array_equal(bus.read_hardware_errors(), np.zeros(6))

    # rate limit: a 0.3 rad move of every servo takes 0.3 / 4 rad/s = 75 ms
    goal = cal.to_ticks(np.full(6, 0.3))
    bus.write_goal_ticks(goal)
    moving = bus.read_present_ticks()
    assert np.all(np.abs(moving - home) < np.abs(goal - home))
    assert rig.servos_settled_ns - before == pytest.approx(0.075 * SECOND, rel=0.3)
    rig.wait_until_settled()
    settled = bus.read_present_ticks()
    rig.wait(SECOND)
    np.testing.assert_array_equal(bus.read_present_ticks(), settled)
    # dead-band and play: the servos stop near, not at, the goal
    err = cal.to_angles(settled) - cal.to_angles(goal)
    assert np.all(np.abs(err) < math.radians(12.0)) and np.any(np.abs(err) > math.radians(0.5))

    rig.inject_servo_fault(3, 0x20)  # overload
    np.testing.assert_array_equal(bus.read_hardware_errors(), [0, 0, 0x20, 0, 0, 0])
    bus.write_goal_ticks(home)
    rig.wait_until_settled()
    assert bus.read_present_ticks()[2] == settled[2]  # torque off: it does not move
    rig.clear_servo_faults()
    np.testing.assert_array_equal(bus.read_hardware_errors(), np.zeros(6))


def test_backlash_makes_fk_of_present_differ_from_commanded_by_millimetres():
    """The paper's kinematic validation (§IV-B) on the sim: z ± 20 mm, θ, φ ± 0.4 rad."""
    rig = rig_for()
    g = rig.geometry
    tr, eu = PoseBox.paper_validation(g).sample(300, seed=7)
    ok = np.flatnonzero(inverse_kinematics(tr, geometry=g, euler=eu).reachable)[:150]
    fk_t, fk_r, true_t = [], [], []
    for i in ok:
        rig.servos.write_goal_ticks(goal_ticks(inverse_kinematics(tr[i], geometry=g, euler=eu[i]), g))
        rig.wait_until_settled()
        t, r = forward_kinematics(g.servos.to_angles(rig.servos.read_present_ticks()), geometry=g)
        fk_t.append(t)
        fk_r.append(r)
        true_t.append(rig.platform_pose().translation)
    stats = pose_error_stats(np.array(fk_t), np.array(fk_r), tr[ok], euler_zyx_to_matrix(eu[ok]))
    assert 2.5e-3 < stats.position_mean < 5.5e-3  # paper: 3.73 ± 3.10 mm
    assert 0.5e-3 < stats.position_std < 4e-3
    assert 0.005 < stats.rotation_mean < 0.06  # paper: 0.036 ± 0.025 rad
    # the encoder reads the output shaft: FK(present) is the true pose up to tick quantisation
    assert np.max(np.linalg.norm(np.array(true_t) - np.array(fk_t), axis=1)) < 2e-4

    ideal = rig_for(servo=ServoSimConfig(deadband_rad=0.0, backlash_rad=0.0))
    for i in ok[:20]:
        ideal.servos.write_goal_ticks(goal_ticks(inverse_kinematics(tr[i], geometry=g, euler=eu[i]), g))
        ideal.wait_until_settled()
        assert np.linalg.norm(ideal.platform_pose().translation - tr[i]) < 2e-4


def test_tof_board_contract_and_ranges():
    rig = rig_for()
    probe_over(rig, rig.scene.landmarks["patch:neutral 8"], 0.030)
    t0 = rig.clock.now_ns()
    first = rig.tof_lamp.read_ranges()
    assert isinstance(first, ToFReading)
    assert first.distance_m.shape == (3,) and first.status.shape == (3,)
    assert first.stamp_ns == rig.clock.now_ns() == t0 + 3 * rig.config.tof.timing_budget_ns
    assert not first.lamps_on
    np.testing.assert_array_equal(first.status, VL53L4CDStatus.VALID)
    np.testing.assert_allclose(first.distance_m, 0.030, atol=0.004)
    assert rig.tof_lamp.read_ranges().sequence == first.sequence + 1

    # tilted 12° about x over the flat chart: the three ranges give the plane back
    turn = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.21), -math.sin(0.21)], [0.0, math.sin(0.21), math.cos(0.21)]])
    probe_over(rig, rig.scene.landmarks["patch:neutral 8"], 0.030, turn @ DOWN)
    tilts = []
    for _ in range(10):
        reading = rig.tof_lamp.read_ranges()
        est = estimate_surface(reading.distance_m, status=reading.status)
        assert bool(est.ok)
        tilts.append(float(est.tilt))
    assert np.mean(tilts) == pytest.approx(0.21, abs=0.04)

    # looking at the sky: no target (up from the chart first: turning over it would sweep the platform into it)
    probe_over(rig, rig.scene.landmarks["patch:neutral 8"], 0.30)
    rig.arm.move_tool(*rig.tool_pose_for_probe(rig.scene.landmarks["patch:red"] + [0, 0, 0.30], [0.0, 0.0, 1.0]))
    assert np.all(rig.tof_lamp.read_ranges().status != VL53L4CDStatus.VALID)


def test_tof_with_lamps_on_is_flagged_and_wrong():
    rig = rig_for()
    probe_over(rig, rig.scene.landmarks["patch:neutral 8"], 0.030)
    rig.tof_lamp.set_lamps(True)
    assert rig.tof_lamp.lamps_on
    rig.wait(SECOND)
    for _ in range(5):
        reading = rig.tof_lamp.read_ranges()
        assert reading.lamps_on
        assert np.all(reading.status != VL53L4CDStatus.VALID)
        assert np.all(np.abs(reading.distance_m - 0.030) > 0.004)
    rig.tof_lamp.set_lamps(False)  # the filament cools within the acknowledgement and one timing budget
    reading = rig.tof_lamp.read_ranges()
    np.testing.assert_array_equal(reading.status, VL53L4CDStatus.VALID)
    np.testing.assert_allclose(reading.distance_m, 0.030, atol=0.004)


def test_white_tile_is_seen_by_the_tof_at_its_distance():
    rig = rig_for()
    rig.place_reference("white", distance_m=0.05)
    reading = rig.tof_lamp.read_ranges()
    np.testing.assert_array_equal(reading.status, VL53L4CDStatus.VALID)
    np.testing.assert_allclose(reading.distance_m, 0.05, atol=0.004)
    with pytest.raises(ConfigError):
        rig.place_reference("grey")


def test_arm_contract():
    rig = rig_for()
    target_t, target_r = rig.tool_pose_for_probe(rig.scene.landmarks["patch:red"] + [0, 0, 0.03], DOWN)
    t0 = rig.clock.now_ns()
    rig.arm.move_tool(target_t, target_r)
    t, r = rig.arm.tool_pose()
    assert np.linalg.norm(t - target_t) < 1e-4
    assert np.linalg.norm(r - target_r) < 1e-3
    assert rig.clock.now_ns() - t0 > rig.config.arm.settle_s * SECOND
    tip, axis = rig.probe()
    assert np.linalg.norm(tip - (rig.scene.landmarks["patch:red"] + [0, 0, 0.03])) < 1e-4
    assert axis @ DOWN > 0.9999

    before, clock = rig.arm.tool_pose(), rig.clock.now_ns()
    with pytest.raises(UnreachablePoseError, match="unreachable"):
        rig.arm.move_tool(np.array([1.5, 0.0, 0.2]), target_r)
    after = rig.arm.tool_pose()
    np.testing.assert_array_equal(after[0], before[0])
    np.testing.assert_array_equal(after[1], before[1])
    assert rig.clock.now_ns() == clock
    with pytest.raises(DriverError):
        rig.arm.move_tool(target_t, np.eye(3) * 2.0)
    rig.arm.stop()


def test_the_arm_moves_along_a_path_and_spends_its_time():
    rig = rig_for()
    t0, r0 = rig.arm.tool_pose()
    up, over = t0 + [0.0, 0.0, 0.05], t0 + [0.05, 0.0, 0.05]
    c = rig.config.arm
    start = rig.clock.now_ns()
    rig.arm.move_path([(up, r0), (over, r0), (t0 + [0.05, 0.0, 0.0], r0)])
    assert np.linalg.norm(rig.arm.tool_pose()[0] - (t0 + [0.05, 0.0, 0.0])) < 1e-4
    spent = (rig.clock.now_ns() - start) / SECOND
    assert spent == pytest.approx(3 * 0.05 / c.speed_m_s + c.settle_s, rel=0.05)  # three legs, one settle
    here, clock = rig.arm.tool_pose()[0], rig.clock.now_ns()
    with pytest.raises(UnreachablePoseError):  # an unreachable via pose: nothing moves
        rig.arm.move_path([(np.array([1.5, 0.0, 0.2]), r0), (t0, r0)])
    assert np.array_equal(rig.arm.tool_pose()[0], here) and rig.clock.now_ns() == clock


def test_depth_camera_contract():
    rig = rig_for("boulder")
    t0 = rig.clock.now_ns()
    cloud = rig.camera.capture()
    assert rig.clock.now_ns() - t0 == rig.config.camera.frame_ns
    assert cloud.dtype == np.float64 and cloud.ndim == 2 and cloud.shape[1] == 3
    assert np.all(np.isfinite(cloud)) and np.all(cloud[:, 2] > 0)
    c = rig.config.camera
    assert 0.5 * c.width * c.height < cloud.shape[0] < 0.99 * c.width * c.height
    world = cloud @ rig.camera_pose.rotation.T + rig.camera_pose.translation
    on_table = np.abs(world[:, 2]) < 0.005
    assert on_table.mean() > 0.6  # the table dominates the view
    boulder_top = rig.scene.landmarks["top"]
    near_top = np.linalg.norm(world - boulder_top, axis=1) < 0.01
    assert near_top.sum() > 20  # the camera sees the top of the boulder


def test_same_seed_same_samples_and_devices_do_not_share_noise():
    def session(rig: SimRig, camera_first: bool) -> list[np.ndarray]:
        out = []
        if camera_first:
            rig.camera.capture()
        probe_over(rig, rig.scene.landmarks["top"], 0.03)
        rig.servos.write_goal_ticks(rig.geometry.servos.to_ticks(np.full(6, 0.1)))
        rig.wait(SECOND)
        out.append(rig.servos.read_present_ticks())
        reading = rig.tof_lamp.read_ranges()
        out += [reading.distance_m, reading.status]
        rig.tof_lamp.set_lamps(True)
        rig.wait(SECOND)
        out.append(rig.spectrometer.capture(3))
        out += list(rig.arm.tool_pose())
        if not camera_first:
            out.append(rig.camera.capture())
        return out

    a = session(rig_for("boulder", seed=3), camera_first=False)
    b = session(rig_for("boulder", seed=3), camera_first=False)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    # extra camera frames do not change any other device's samples
    c = session(rig_for("boulder", seed=3), camera_first=True)
    for x, y in zip(a[:-1], c, strict=True):
        np.testing.assert_array_equal(x, y)
    d = session(rig_for("boulder", seed=4), camera_first=False)
    assert not np.array_equal(a[3], d[3])


def test_rig_config_from_mapping():
    cfg = SimRigConfig.from_mapping({"scene": "slab", "servo": {"backlash_rad": 0.0}})
    assert (cfg.scene, cfg.seed, cfg.servo.backlash_rad) == ("slab", 0, 0.0)
    with pytest.raises(ConfigError, match="sim.tof.bogus"):
        SimRigConfig.from_mapping({"tof": {"bogus": 1}})
    with pytest.raises(ConfigError, match=r"sim\.seed: unknown option.*the world's seed is \[scan\]\.seed"):
        SimRigConfig.from_mapping({"scene": "slab", "seed": 5})
    with pytest.raises(ConfigError, match="sim.camera.scale"):
        SimRigConfig.from_mapping({"camera": {"scale": 0.0}})
    with pytest.raises(ConfigError, match="unknown scene"):
        SimRig(SimRigConfig(scene="moon"), geometry=GEOMETRY)
    with pytest.raises(ConfigError, match="StewartGeometry"):
        SimRig(SimRigConfig(), geometry=None)


def test_rig_config_to_mapping_round_trips_without_the_seed():
    cfg = SimRigConfig(
        scene="boulder",
        n_points=123_456,
        seed=9,
        scene_center_m=(0.25, -0.05),
        servo=ServoSimConfig(backlash_rad=0.0, transaction_ns=2_000_000),
        camera=CameraSimConfig(scale=0.25, target_m=(0.3, 0.0, 0.0), fx=500.0),
    )
    table = cfg.to_mapping()
    assert "seed" not in table and table["camera"]["scale"] == 0.25
    assert SimRigConfig.from_mapping(table) == dataclasses.replace(cfg, seed=0)
    assert SimRigConfig.from_mapping(SimRigConfig().to_mapping()) == SimRigConfig()


def test_camera_scale_scales_resolution_and_focal_lengths():
    rig = rig_for("boulder", camera=CameraSimConfig(scale=0.25))
    cam, c = rig.camera, rig.config.camera
    assert (cam.width, cam.height, cam.fx, cam.fy) == (160, 144, 126.0, 126.0)
    cloud = cam.capture()
    assert 0.5 * cam.width * cam.height < cloud.shape[0] < cam.width * cam.height
    assert (c.width, c.height) == (640, 576)  # the config keeps the full-resolution intrinsics
    with pytest.raises(ConfigError, match="scale"):
        CameraSimConfig(scale=-1.0)


def test_the_rig_is_a_world_with_devices_and_takes_its_geometry():
    rig = rig_for()
    assert isinstance(rig.world, World) and rig.geometry is GEOMETRY
    assert rig.clock is rig.world.clock and rig.scene is rig.world.scene
    with pytest.raises(TypeError):
        SimRig(SimRigConfig(n_points=150_000))  # no default geometry


def test_the_arm_takes_its_joints_along_the_path_as_the_planner_checks_them():
    """A Cartesian move's joints follow the path (each step's closed-form solution nearest the one before,
    every 5 mm), not the solution nearest the joints at the segment's start: near the shoulder singularity
    the two differ. This move, from a 1 cm boulder scan, ends 0.45 rad apart in the shoulder pan the two
    ways; the sim once took the second, the planner checked the first, and the approach after it drove
    the upper arm into the rock."""
    from prospect_flow.planning.motions import segment_poses
    from prospect_flow.planning.viewpoints import arm_model

    rig = rig_for("boulder")
    arm = arm_model()
    q0 = np.array([-0.59625649410808, -3.21226202197411, 2.84445987784383, -1.88370402515960, -1.57605400279123,
                   -3.07086553708833])
    poses = [(np.array([0.09803766722073, 0.06904318462654, 0.24029766466172]),
              np.array([[0.60830986952130, 0.60154384914443, 0.51778769799937],
                        [0.79267081659049, -0.49364509557188, -0.35775340130261],
                        [0.04039899960076, 0.62806012226086, -0.77711543779346]])),
             (np.array([0.08058160392878, 0.08942134323325, 0.22894160396388]),
              np.array([[0.51932694533499, 0.59239770026094, 0.61592571676671],
                        [0.84503667989856, -0.46336985445246, -0.26683588141540],
                        [0.12732844723414, 0.65905488596191, -0.74123823688115]]))]
    poses = [(t, np.linalg.qr(r)[0] * np.sign(np.diag(np.linalg.qr(r)[1]))) for t, r in poses]  # exactly orthonormal
    start = Pose(*arm.forward(q0))
    rig.world.place_tool(start, q0)
    move = rig.arm.plan_path(poses)
    assert move.contact is None
    q, at = q0, (start.translation, start.rotation)
    for pose in poses:  # the planner's model of the move (planning.motions.plan_route)
        ts, rs, _ = segment_poses(at, pose, step_m=0.005, step_rad=0.05)
        qs, reached = arm.solve_along(ts, rs, q)
        assert reached.all()
        q, at = qs[-1], pose
    np.testing.assert_allclose(move.joints_rad, q, atol=1e-6)
    nearest = arm.solve_along(np.array([t for t, _ in poses]), np.array([r for _, r in poses]), q0)[0][-1]
    assert abs(nearest[0] - q[0]) > 0.4  # the other way ends on another branch
