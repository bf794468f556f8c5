"""The hardware-in-the-loop rig (prospect_flow.sim.emulated): each real driver against its emulator,
every emulator's physics from one simulated world. The whole boulder scan on it is in
tests/test_emulated_scan.py."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from conftest import wait_until

from prospect_flow.drivers.dynamixel import DynamixelBus
from prospect_flow.drivers.emulators.remote import EmulatorClient, RemoteObject
from prospect_flow.drivers.qtpy import QtPyToFLampBoard
from prospect_flow.drivers.spectrometers import SeabreezeSpectrometer
from prospect_flow.drivers.ur import URArm
from prospect_flow.errors import ConfigError, DriverError, GoalRefusedError, UnreachablePoseError
from prospect_flow.kinematics.rotations import matrix_to_rotvec
from prospect_flow.kinematics.stewart import goal_ticks, inverse_kinematics, neutral_pose
from prospect_flow.rig import RigConfig, open_backend
from prospect_flow.rig.config import sim_world
from prospect_flow.sim.emulated import EmulatedRig


def emulated_rig(tmp_path, **sections) -> RigConfig:
    """config/rig.emulated.toml's rig with its ports and socket under `tmp_path`."""
    doc = {
        "emulator": {"socket": str(tmp_path / "rig.sock"), "wire_log": str(tmp_path / "wire.jsonl")},
        "servo": {"backend": "dynamixel", "dynamixel": {"port": str(tmp_path / "dxl"), "latency_ms": 12.0}},
        "tof_lamp": {"backend": "qtpy", "qtpy": {"port": str(tmp_path / "qtpy")}},
        "spectrometer": {"backend": "seabreeze"},
        "arm": {"backend": "ur", "ur": {"host": "127.0.0.1"}},
        "camera": {"backend": "sim"},
        "sim": {"scene": "boulder"},
    }
    for name, table in sections.items():
        doc[name] = {**doc.get(name, {}), **table}
    return RigConfig.from_mapping(doc)


@pytest.fixture
def rig(tmp_path):
    config = emulated_rig(tmp_path)
    with EmulatedRig(config, seed=0) as emulator:
        yield config, emulator


def _wire(config: RigConfig) -> list[dict]:
    return [json.loads(line) for line in open(config.emulator.wire_log)]


def test_the_servo_driver_moves_the_worlds_servos(rig):
    config, emulator = rig
    world = emulator.sim
    with open_backend(config, "servo", seed=0) as backend:
        bus = backend.device
        assert isinstance(bus, DynamixelBus)
        start = bus.read_present_ticks()
        assert np.array_equal(start, world.servos.read_present_ticks())  # the shafts are the world's
        translation, rotation = neutral_pose(geometry=config.stewart)
        goal = goal_ticks(inverse_kinematics(translation + [0.0, 0.0, 0.004], rotation, config.stewart),
                          config.stewart)  # 4 mm up
        bus.write_goal_ticks(goal)
        emulator.servo_chain.wait_for(lambda: emulator.servo_chain.goal_writes, 2.0, "the goal write")
        wait_until(lambda: time.time_ns() >= world.servos_settled_ns + 50_000_000, timeout_s=10,
                   what="the servos to settle on the wall clock")
        present = bus.read_present_ticks()
        assert np.all(np.abs(present - start) > 20)
        reference = sim_world(config, seed=0)  # the same goal on the pure sim: the same backlash, the same ticks
        reference.servos.write_goal_ticks(goal)
        reference.wait_until_settled()
        assert np.array_equal(present, reference.servos.read_present_ticks())
        with pytest.raises(GoalRefusedError):  # the driver's window: nothing reaches the wire
            bus.write_goal_ticks(np.full(6, 5000))
    assert [w["goal_ticks"] for w in _wire(config) if w["device"] == "servo"] == [goal.tolist()]


def test_the_board_ranges_in_the_world_and_switches_its_lamps(rig):
    config, emulator = rig
    with open_backend(config, "tof_lamp", seed=0) as backend:
        board = backend.device
        assert isinstance(board, QtPyToFLampBoard)
        reading = board.read_ranges()
        assert reading.distance_m.shape == (3,) and np.all(np.isfinite(reading.distance_m))
        board.set_lamps(True)
        assert emulator.world.lamps_on
    assert not emulator.world.lamps_on  # the driver's close turned them off, on the world
    assert [w["lamps"] for w in _wire(config) if w["device"] == "tof_lamp"][-2:] == [True, False]


def test_the_seabreeze_driver_integrates_the_worlds_radiometry(rig):
    config, emulator = rig
    with open_backend(config, "spectrometer", seed=0) as backend:
        spec = backend.device
        assert isinstance(spec, SeabreezeSpectrometer)
        assert np.array_equal(spec.wavelengths_nm, emulator.sim.spectrometer.wavelengths_nm)
        backend.place_reference("dark")
        dark = spec.capture(3).mean(axis=0)
        emulator.run(lambda: emulator.world.switch_lamps(True))
        wait_until(lambda: emulator.world.lamp_emission_940(time.time_ns()) >= 0.99, timeout_s=10,
                   what="the filament to warm up on the wall clock")
        backend.place_reference("white")
        white = spec.capture(3).mean(axis=0)
        assert white.mean() > 5 * dark.mean()  # the emulated operator showed the tile, then capped the fiber
        spec.set_integration_time_us(20_000)
        assert emulator.sim.spectrometer.integration_time_us == 20_000
        with pytest.raises(DriverError, match="outside the device's"):
            spec.set_integration_time_us(10**9)  # the device's limits, as seabreeze reports them


def test_the_ur_driver_moves_and_stops_the_worlds_arm(rig):
    config, emulator = rig
    world = emulator.world
    with open_backend(config, "arm", seed=0) as backend:
        arm = backend.device
        assert isinstance(arm, URArm)
        t0, r0 = arm.tool_pose()
        assert np.allclose(t0, world.tool_pose().translation)
        target = t0 + np.array([0.0, 0.0, -0.02])
        started = time.monotonic()
        arm.move_tool(target, r0)
        assert time.monotonic() - started >= 0.02 / emulator.sim.config.arm.speed_m_s * 0.9  # it took its time
        assert np.linalg.norm(world.tool_pose().translation - target) < 1e-3
        far = target + np.array([0.0, 0.0, -0.10])  # 0.5 s at 25 cm/s: stopped halfway by another thread
        threading.Timer(0.25, arm.stop).start()
        with pytest.raises(DriverError, match="stopped"):
            arm.move_tool(far, r0)
        z = world.tool_pose().translation[2]
        assert far[2] < z < target[2]  # it stopped where it was, between the two
        here = world.tool_pose().translation.copy()
        with pytest.raises(UnreachablePoseError, match="no inverse kinematics"):
            arm.move_tool(np.array([5.0, 0.0, 0.0]), r0)
        assert np.array_equal(world.tool_pose().translation, here)  # nothing moved
        assert matrix_to_rotvec(world.tool_pose().rotation @ r0.T) == pytest.approx(np.zeros(3), abs=0.01)


def test_sim_devices_on_an_emulated_rig_share_its_world(tmp_path):
    config = emulated_rig(tmp_path, servo={"backend": "sim"})
    with EmulatedRig(config, seed=0) as emulator:
        with open_backend(config, "servo", seed=0) as servo, open_backend(config, "camera", seed=0) as camera:
            assert isinstance(servo.device, RemoteObject) and servo.sim is None
            ticks = servo.device.read_present_ticks()
            servo.device.write_goal_ticks(ticks + 30)
            assert np.array_equal(emulator.world.commanded_platform_pose().translation,
                                  emulator.world.commanded_platform_pose().translation)
            assert emulator.world.servos_settled_ns > time.time_ns() - 10**9  # the move started on this world
            translation, rotation = camera.camera_pose()
            assert np.allclose(translation, emulator.sim.camera_pose.translation)
            assert camera.device.capture().shape[1] == 3
        assert not emulator.sim.servos._closed  # a client closing its proxy does not close the world's device


def test_one_line_errors(tmp_path):
    with pytest.raises(DriverError, match="no emulated rig at .*prospect emulate"):
        EmulatorClient(str(tmp_path / "nothing.sock"))
    with pytest.raises(ConfigError, match="camera.backend: 'realsense' cannot be emulated"):
        emulated_rig(tmp_path, camera={"backend": "realsense", "to_base": np.eye(4).tolist()})
    with pytest.raises(ConfigError, match="tcp_offset"):
        emulated_rig(tmp_path, arm={"ur": {"host": "x", "tcp_offset": [0, 0, 0.1, 0, 0, 0]}})
    real = tmp_path / "ttyUSB0"
    real.write_text("")  # a path that is not an emulator's link: a real device, maybe
    with pytest.raises(FileExistsError, match="not replacing it"):
        EmulatedRig(emulated_rig(tmp_path, servo={"dynamixel": {"port": str(real)}}), seed=0)
    assert not (tmp_path / "rig.sock").exists() and real.read_text() == ""
    config = emulated_rig(tmp_path)
    with EmulatedRig(config, seed=0), pytest.raises(ConfigError, match="another emulated rig is serving"):
        EmulatedRig(emulated_rig(tmp_path / "b", emulator={"socket": config.emulator.socket}), seed=0)


def test_a_mixed_rigs_sim_world_follows_the_real_servos_and_arm():
    """Real servos and arm, simulated spectrometer: the sim node's world stands where the hardware's
    ServoState and ArmState say, on the wall clock, so the simulated spectra see what the real rig does."""
    from prospect_flow import topics
    from prospect_flow.messages import pb, set_repeated
    from prospect_flow.messages.geometry import to_pose
    from prospect_flow.rig.document import ScanDocument
    from prospect_flow.runtime.bus import InProcessBus

    doc = ScanDocument.from_toml("[servo]\nbackend = 'dynamixel'\n[arm]\nbackend = 'ur'\n[arm.ur]\nhost = 'ur'\n")
    assert doc.names()[:3] == ("servo", "arm", "sim")
    bus = InProcessBus()
    host = doc.host("sim", bus)
    try:
        assert {topics.SERVO_STATE.key, topics.ARM_STATE.key} <= set(host.inputs)
        assert topics.SERVO_COMMAND.key not in host.inputs and topics.SPECTRUM_REQUEST.key in host.inputs
        world = host.node.rig.world
        assert abs(world.clock.now_ns() - time.time_ns()) < 60 * 10**9  # the hardware's clock, not 0
        angles = np.array([0.05, -0.05, 0.04, -0.04, 0.03, -0.03])
        state = pb.ServoState(command_id=1)
        set_repeated(state.present_rad, angles)
        arm = pb.ArmState(command_id=1, reached=True)
        tool = world.tool_pose()
        to_pose(tool.translation + [0.0, 0.01, -0.02], tool.rotation, out=arm.pose)
        bus.publish(topics.SERVO_STATE.key, state)
        bus.publish(topics.ARM_STATE.key, arm)
        bus.run_until_idle()
        assert np.allclose(world.servo_angles(), angles)
        assert np.allclose(world.tool_pose().translation, tool.translation + [0.0, 0.01, -0.02])
    finally:
        host.close()
