"""The device nodes (servo, tof_lamp, spectrometer, arm) on an in-process bus, each driving its real driver
against the device's emulator or SDK stub: messages in -> messages out, the e-stop, closing, the rig config
(the scan document's device sections)."""

from __future__ import annotations

import sys
import threading
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest
from test_drivers_spectrometers import StubDevice, StubSeaBreezeError
from test_drivers_ur import StubControl, StubReceive

from prospect_flow import topics
from prospect_flow.drivers.emulators.dynamixel import ServoChainEmulator
from prospect_flow.drivers.emulators.qtpy import QtPyBoardEmulator
from prospect_flow.drivers.spectrometers import SpectrometerNotSupportedError
from prospect_flow.drivers.xl330 import Instruction, Reg
from prospect_flow.errors import ConfigError, DriverError
from prospect_flow.kinematics.stewart import StewartGeometry, goal_ticks, inverse_kinematics, neutral_pose
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose, to_pose
from prospect_flow.nodes.arm import ArmNode
from prospect_flow.nodes.servo import PresentPositionSettle, ServoNode
from prospect_flow.nodes.spectrometer import SpectrometerNode
from prospect_flow.nodes.tof_lamp import ToFLampNode
from prospect_flow.rig import DEVICES, RigConfig, load_rig, section_keys
from prospect_flow.rig.config import SettleConfig
from prospect_flow.rig.document import ScanDocument, load_document
from prospect_flow.runtime.bus.inprocess import InProcessBus

EXAMPLE = Path(__file__).resolve().parent.parent / "config" / "rig.example.toml"
DYNAMIXEL_FAST = {"latency_ms": 12.0, "boot_timeout_s": 0.3}
SETTLE_FAST = {"poll_s": 0.0, "still_s": 0.02}
QTPY_FAST = {"timeout_s": 0.5, "ack_timeout_s": 0.5, "hello_timeout_s": 1.0}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def write_rig(path: Path, **sections: dict) -> Path:
    """A rig TOML with one table per keyword (dotted names for sub-tables: "stewart.servos"): read with
    load_document, a scan document (the default nodes on that rig)."""
    text = "".join(
        f"[{name.replace('__', '.')}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in table.items())
        for name, table in sections.items()
    )
    out = path / "rig.toml"
    out.write_text(text)
    return out


def host_device(node_cls, rig: Path | None, bus):
    """`node_cls` hosted with the scan document of the rig file `rig` (None: every device simulated)."""
    doc = load_document(rig) if rig is not None else ScanDocument()
    return doc.with_nodes([node_cls.name]).host(node_cls.name, bus)


class Harness:
    """One device node on an InProcessBus; `send` returns what the node published in reply."""

    def __init__(self, node_cls, rig: Path | None = None) -> None:
        self.bus = InProcessBus()
        self.host = host_device(node_cls, rig, self.bus)
        self.node = self.host.node
        self.seen: list[tuple[str, object]] = []
        self.bus.subscribe("prospect/**", lambda env: self.seen.append((env.topic, env.decode())))

    def send(self, topic: str, msg) -> list[tuple[str, object]]:
        start = len(self.seen)
        self.bus.publish(topic, msg)
        self.bus.run_until_idle()
        return [(t, m) for t, m in self.seen[start:] if t != topic]

    def close(self) -> None:
        self.host.close()
        self.node.close()  # again: closing a device node twice is harmless (idempotent)


def header(**ids) -> pb.Header:
    return pb.Header(scan_id="scan-1", **ids)


def estop(engaged: bool = True, reason: str = "operator") -> pb.EStop:
    return pb.EStop(engaged=engaged, reason=reason, header=header())


# --- servo --------------------------------------------------------------------------------------------------


@pytest.fixture
def servo_emu():
    with ServoChainEmulator() as emu:
        yield emu


@pytest.fixture
def servo(tmp_path, servo_emu):
    h = Harness(ServoNode, write_rig(tmp_path, servo={"backend": "dynamixel"}, servo__settle=SETTLE_FAST,
                                     servo__dynamixel={"port": servo_emu.port, **DYNAMIXEL_FAST}))
    yield h
    h.close()


PUBLISHED = StewartGeometry.prospect()  # the platform of a rig file without a [stewart] section


def reachable_goals(dz: float = 0.004, dx: float = 0.003) -> np.ndarray:
    t, r = neutral_pose(PUBLISHED)
    return goal_ticks(inverse_kinematics(t + [dx, 0.0, dz], r, PUBLISHED), PUBLISHED)


def servo_command(command_id: int, ticks) -> pb.ServoCommand:
    cmd = pb.ServoCommand(command_id=command_id, header=header(viewpoint_index=4, acquisition_id=11))
    cmd.goal_ticks.extend(int(t) for t in ticks)
    return cmd


def sync_writes(emu: ServoChainEmulator, start: int) -> list[list[int]]:
    """The goal positions of every sync write the chain received since packet `start`."""
    out = []
    for p in emu.packets[start:]:
        if p.instruction == Instruction.SYNC_WRITE:
            body = p.params[4:]
            out.append([int.from_bytes(body[i + 1 : i + 5], "little") for i in range(0, len(body), 5)])
    return out


def test_servo_command_in_settled_state_out(servo, servo_emu):
    goals = reachable_goals()
    start = len(servo_emu.packets)
    (reply,) = servo.send(topics.SERVO_COMMAND.key, servo_command(7, goals))
    topic, state = reply
    assert topic == topics.SERVO_STATE.key
    assert state.command_id == 7 and state.torque_enabled
    assert (state.header.scan_id, state.header.viewpoint_index, state.header.acquisition_id) == ("scan-1", 4, 11)
    assert state.header.stamp_ns > 1_600_000_000 * 10**9  # wall clock on hardware
    assert list(state.present_ticks) == goals.tolist()
    cal = PUBLISHED.servos
    np.testing.assert_allclose(state.present_rad, cal.to_angles(goals))
    assert list(state.hardware_error) == [0] * 6
    assert sync_writes(servo_emu, start) == [goals.tolist()]
    assert [servo_emu.register(i, Reg.GOAL_POSITION) for i in range(1, 7)] == goals.tolist()
    assert servo.node.settle.polls == 1  # at the goal on the first poll (the emulated servo is ideal)


def test_servo_goals_outside_the_window_are_an_error_and_never_written(servo, servo_emu):
    bad = reachable_goals()
    bad[1] = PUBLISHED.servos.tick_max[1] + 1
    start = len(servo_emu.packets)
    ((topic, error),) = servo.send(topics.SERVO_COMMAND.key, servo_command(3, bad))
    assert topic == topics.NODE_ERROR.key_for("servo") and error.code == pb.ERROR_GOAL_REFUSED
    assert "servo command 3 refused" in error.detail and "nothing was sent: servo 2" in error.detail
    assert error.header.viewpoint_index == 4 and error.node == "servo"
    good = reachable_goals(dz=0.002)
    servo.send(topics.SERVO_COMMAND.key, servo_command(4, good))
    assert sync_writes(servo_emu, start) == [good.tolist()]  # the only goals that reached the chain


def test_servo_estop_refuses_commands_without_touching_the_bus(servo, servo_emu):
    servo.send(topics.SERVO_COMMAND.key, servo_command(1, reachable_goals()))
    start = servo_emu.handled
    assert servo.send(topics.ESTOP.key, estop()) == []
    ((topic, error),) = servo.send(topics.SERVO_COMMAND.key, servo_command(2, reachable_goals(dz=0.006)))
    assert topic == topics.NODE_ERROR.key_for("servo") and error.code == pb.ERROR_ESTOP
    assert error.detail == "servo command 2 refused: e-stop (operator)"
    assert servo_emu.handled == start and len(servo_emu.packets) == start
    servo.send(topics.ESTOP.key, estop(engaged=False))
    released = reachable_goals(dz=0.001)
    ((topic, _),) = servo.send(topics.SERVO_COMMAND.key, servo_command(3, released))
    assert topic == topics.SERVO_STATE.key
    assert sync_writes(servo_emu, start) == [released.tolist()]  # the refused goals never went out


def test_servo_hardware_error_is_reported_and_a_stuck_servo_settles_short(servo, servo_emu):
    servo_emu.inject_hardware_error(3, 0x20)  # overload: torque off, servo 3 stays where it is
    goals = reachable_goals()
    ((topic, state),) = servo.send(topics.SERVO_COMMAND.key, servo_command(5, goals))
    assert topic == topics.SERVO_STATE.key
    assert list(state.hardware_error) == [0, 0, 0x20, 0, 0, 0]
    assert state.present_ticks[2] == 2048 and list(np.delete(state.present_ticks, 2)) == np.delete(goals, 2).tolist()
    assert servo_emu.servos[3].reboots == 1 and servo_emu.register(3, Reg.TORQUE_ENABLE) == 1
    assert servo.node.settle.polls > 1  # waited until nothing moved for settle_still_s


def test_servo_close_turns_torque_off(servo, servo_emu):
    assert all(servo_emu.register(i, Reg.TORQUE_ENABLE) == 1 for i in range(1, 7))
    servo.close()
    assert all(servo_emu.register(i, Reg.TORQUE_ENABLE) == 0 for i in range(1, 7))


def test_servo_tick_window_comes_from_the_stewart_calibration(tmp_path, servo_emu):
    rig = write_rig(tmp_path, servo={"backend": "dynamixel"}, servo__settle=SETTLE_FAST,
                    servo__dynamixel={"port": servo_emu.port, **DYNAMIXEL_FAST},
                    stewart__servos={"tick_min": [1100] * 6, "tick_max": [3000] * 6})
    h = Harness(ServoNode, rig)
    try:
        assert [servo_emu.register(i, Reg.MIN_POSITION_LIMIT) for i in range(1, 7)] == [1100] * 6
        assert [servo_emu.register(i, Reg.MAX_POSITION_LIMIT) for i in range(1, 7)] == [3000] * 6
        ((topic, error),) = h.send(topics.SERVO_COMMAND.key, servo_command(1, [3001] + [2048] * 5))
        assert topic == topics.NODE_ERROR.key_for("servo") and "servo 1: 3001 not in 1100..3000" in error.detail
    finally:
        h.close()


class _ScriptedBus:
    def __init__(self, reads):
        self.reads = [np.asarray(r) for r in reads]

    def read_present_ticks(self):
        return self.reads.pop(0) if len(self.reads) > 1 else self.reads[0]


class _Clock:
    def __init__(self):
        self.t = 0.0

    def sleep(self, s):
        self.t += s

    def monotonic(self):
        return self.t


def test_settle_waits_for_the_goal_for_stillness_or_times_out():
    clock = _Clock()
    config = SettleConfig(tolerance_ticks=2, still_s=0.05, poll_s=0.01, timeout_s=1.0)
    kw = {"sleep": clock.sleep, "monotonic": clock.monotonic}
    moving = [[2000 + 40 * k] * 6 for k in range(5)] + [[2200] * 6]
    settle = PresentPositionSettle(_ScriptedBus(moving), config, **kw)
    settle.goal = np.full(6, 2201)
    settle()
    assert settle.polls == 6  # reached the goal (within 2 ticks) on the sixth read
    settle = PresentPositionSettle(_ScriptedBus([[2000] * 6, [2001] * 6]), config, **kw)
    settle.goal = np.full(6, 2100)
    settle()
    assert clock.t == pytest.approx(0.05 + 0.05, abs=0.011)  # stopped short: still for still_s
    oscillating = [[2000 + 10 * (k % 2)] * 6 for k in range(200)]
    settle = PresentPositionSettle(_ScriptedBus(oscillating), config, **kw)
    settle.goal = np.full(6, 2100)
    with pytest.raises(DriverError, match="servos still moving 1 s after the command"):
        settle()


# --- ToF + lamps ---------------------------------------------------------------------------------------------


@pytest.fixture
def board_emu(tmp_path):
    with QtPyBoardEmulator(link=tmp_path / "ttyQTPY") as emu:
        yield emu


@pytest.fixture
def tof_lamp(tmp_path, board_emu):
    h = Harness(ToFLampNode, write_rig(tmp_path, tof_lamp={"backend": "qtpy", "lamp_warmup_s": 0.0},
                                       tof_lamp__qtpy={"port": board_emu.port, **QTPY_FAST}))
    yield h
    h.close()


def lamp(command_id: int, on: bool) -> pb.LampCommand:
    return pb.LampCommand(command_id=command_id, on=on, header=header(viewpoint_index=2))


def test_lamps_and_ranges(tof_lamp, board_emu):
    ((topic, state),) = tof_lamp.send(topics.LAMP_COMMAND.key, lamp(1, True))
    assert topic == topics.LAMP_STATE.key and state.command_id == 1 and state.on and state.output_fraction == 1.0
    assert board_emu.lamps_on and state.header.viewpoint_index == 2
    tof_lamp.send(topics.LAMP_COMMAND.key, lamp(2, False))
    assert not board_emu.lamps_on
    ((topic, ranges),) = tof_lamp.send(topics.TOF_REQUEST.key, pb.ToFRequest(request_id=5, header=header()))
    assert topic == topics.TOF_RANGES.key and ranges.request_id == 5 and not ranges.lamps_on
    np.testing.assert_allclose(ranges.distance_m, [0.030, 0.031, 0.029])
    assert list(ranges.status) == [0, 0, 0] and ranges.sequence == 1


def test_estop_switches_the_lamps_off_at_once_and_keeps_them_off(tof_lamp, board_emu):
    tof_lamp.send(topics.LAMP_COMMAND.key, lamp(1, True))
    assert board_emu.lamps_on
    ((topic, state),) = tof_lamp.send(topics.ESTOP.key, estop())
    assert topic == topics.LAMP_STATE.key and state.command_id == 0 and not state.on
    assert not board_emu.lamps_on and board_emu.commands[-1].startswith("LAMPS OFF")
    ons = sum(c.startswith("LAMPS ON") for c in board_emu.commands)
    ((_, state),) = tof_lamp.send(topics.LAMP_COMMAND.key, lamp(2, True))
    assert state.command_id == 2 and not state.on  # acknowledged, but an e-stop only turns lamps off
    assert sum(c.startswith("LAMPS ON") for c in board_emu.commands) == ons and not board_emu.lamps_on
    tof_lamp.send(topics.ESTOP.key, estop(engaged=False))
    ((_, state),) = tof_lamp.send(topics.LAMP_COMMAND.key, lamp(3, True))
    assert state.on and board_emu.lamps_on


def test_a_lamp_fault_switches_the_lamps_off_and_is_reported(tof_lamp, board_emu):
    board_emu.drop_next()  # the board switches the lamps on but its ACK is lost
    replies = dict(tof_lamp.send(topics.LAMP_COMMAND.key, lamp(1, True)))
    error = replies[topics.NODE_ERROR.key_for("tof_lamp")]
    assert error.code == pb.ERROR_DEVICE_FAULT and "no answer to LAMPS ON" in error.detail
    assert replies[topics.LAMP_STATE.key].command_id == 0 and not replies[topics.LAMP_STATE.key].on
    assert not board_emu.lamps_on and board_emu.lamp_history == [True, False]


def test_lamps_go_off_when_the_node_closes(tof_lamp, board_emu):
    tof_lamp.send(topics.LAMP_COMMAND.key, lamp(1, True))
    assert board_emu.lamps_on
    tof_lamp.close()
    assert not board_emu.lamps_on and board_emu.commands[-1].startswith("LAMPS OFF")


# --- spectrometer ----------------------------------------------------------------------------------------------


@pytest.fixture
def seabreeze(monkeypatch):
    """The seabreeze package as the driver imports it, backed by the stub device of the driver tests."""
    package, module = types.ModuleType("seabreeze"), types.ModuleType("seabreeze.spectrometers")
    module.Spectrometer, module.SeaBreezeError = StubDevice, StubSeaBreezeError
    package.spectrometers = module
    monkeypatch.setitem(sys.modules, "seabreeze", package)
    monkeypatch.setitem(sys.modules, "seabreeze.spectrometers", module)


def test_spectrometer_capture_request_in_raw_spectra_out(tmp_path, seabreeze):
    rig = write_rig(tmp_path, spectrometer={"backend": "seabreeze"},
                    spectrometer__seabreeze={"serial_number": "USB2+F07777", "integration_time_us": 20_000})
    h = Harness(SpectrometerNode, rig)
    dev = StubDevice.opened[-1]
    assert dev.serial_number == "USB2+F07777" and dev.settings == [20_000]
    req = pb.CaptureRequest(request_id=9, kind=pb.SPECTRUM_DARK, count=3, integration_time_us=30_000,
                            header=header(acquisition_id=12))
    replies = h.send(topics.SPECTRUM_REQUEST.key, req)
    assert [t for t, _ in replies] == [topics.SPECTRUM_RAW.key] * 3
    for i, (_, raw) in enumerate(replies):
        assert (raw.request_id, raw.capture_index, raw.kind) == (9, i, pb.SPECTRUM_DARK)
        assert raw.integration_time_us == 30_000 and raw.max_count == 65535.0 and raw.header.acquisition_id == 12
        assert len(raw.counts) == len(raw.wavelengths_nm) == 256
    assert dev.settings == [20_000, 30_000]
    dev.fail_reads = True
    ((topic, error),) = h.send(topics.SPECTRUM_REQUEST.key, req)
    assert topic == topics.NODE_ERROR.key_for("spectrometer") and "Data transfer error" in error.detail
    assert error.code == pb.ERROR_DEVICE_FAULT
    h.close()
    assert dev.closed


def test_ibsen_pebble_backend_says_it_is_not_supported(tmp_path):
    rig = write_rig(tmp_path, spectrometer={"backend": "ibsen_pebble"})
    with pytest.raises(SpectrometerNotSupportedError, match="Ibsen Pebble spectrometer is not supported yet"):
        host_device(SpectrometerNode, rig, InProcessBus())


# --- arm ------------------------------------------------------------------------------------------------------


@pytest.fixture
def rtde(monkeypatch):
    """ur_rtde's two modules as the driver imports them, handing out the stub interfaces of the driver tests."""
    receive = StubReceive()
    control = StubControl(receive)
    for name, attr, stub in (("rtde_control", "RTDEControlInterface", control),
                             ("rtde_receive", "RTDEReceiveInterface", receive)):
        module = types.ModuleType(name)
        setattr(module, attr, lambda host, stub=stub: stub)
        monkeypatch.setitem(sys.modules, name, module)
    return control, receive


@pytest.fixture
def arm(tmp_path, rtde):
    rig = write_rig(tmp_path, arm={"backend": "ur"}, arm__ur={"host": "192.0.2.10", "speed_m_s": 0.07,
                                                             "acceleration_m_s2": 0.4, "stop_deceleration_m_s2": 2.0,
                                                             "poll_s": 0.001})
    h = Harness(ArmNode, rig)
    yield h
    h.close()


def arm_command(command_id: int, translation) -> pb.ArmCommand:
    cmd = pb.ArmCommand(command_id=command_id, header=header(viewpoint_index=1))
    to_pose(np.asarray(translation, dtype=float), np.eye(3), out=cmd.target)
    return cmd


def test_arm_command_in_state_out(arm, rtde):
    control, _ = rtde
    (topic, state), *frames = arm.send(topics.ARM_COMMAND.key, arm_command(4, [0.25, 0.05, 0.3]))
    assert topic == topics.ARM_STATE.key and state.command_id == 4 and state.reached and not state.error
    assert [t for t, _ in frames] == [topics.TF.key, topics.ARM_POSE.key]  # the tool frame for Foxglove
    assert frames[0][1].child_frame_id == "tool" and frames[0][1].translation.x == state.pose.position.x
    np.testing.assert_allclose(from_pose(state.pose)[0], [0.25, 0.05, 0.3])
    name, pose, speed, acceleration, asynchronous = control.calls[0]
    assert (name, speed, acceleration, asynchronous) == ("moveL", 0.07, 0.4, True) and pose[:3] == [0.25, 0.05, 0.3]


def test_arm_estop_stops_and_refuses(arm, rtde):
    control, _ = rtde
    ((topic, state),) = arm.send(topics.ESTOP.key, estop())
    assert topic == topics.ARM_STATE.key and state.command_id == 0 and state.error == "e-stop (operator)"
    assert control.calls[-1] == ("stopL", 2.0, False)
    (_, state), *_ = arm.send(topics.ARM_COMMAND.key, arm_command(5, [0.2, 0.0, 0.3]))
    assert not state.reached and state.error == "e-stop (operator)" and "moveL" not in control.names()
    arm.send(topics.ESTOP.key, estop(engaged=False))
    (_, state), *_ = arm.send(topics.ARM_COMMAND.key, arm_command(6, [0.2, 0.0, 0.3]))
    assert state.reached


def test_arm_estop_from_another_thread_ends_a_move_in_progress(arm, rtde):
    # What a host delivering the e-stop out of band (off the node's worker thread) gets: stop within one poll.
    control, _ = rtde
    control.endless = True
    worker = threading.Thread(target=arm.send, args=(topics.ARM_COMMAND.key, arm_command(8, [0.2, 0.1, 0.3])))
    worker.start()
    assert control.moving.wait(2.0)
    arm.node.on_message(topics.ESTOP.key, estop(reason="light curtain"))
    worker.join(2.0)
    assert not worker.is_alive()
    states = [m for t, m in arm.seen if t == topics.ARM_STATE.key and m.command_id == 8]
    assert len(states) == 1 and not states[0].reached and "stopped on request" in states[0].error
    assert control.names().count("stopL") >= 1


def test_arm_closes_with_a_stop(tmp_path, rtde):
    control, receive = rtde
    h = Harness(ArmNode, write_rig(tmp_path, arm={"backend": "ur"}, arm__ur={"host": "192.0.2.10"}))
    h.close()
    assert control.names()[-3:] == ["stopL", "stopScript", "disconnect"] and receive.disconnected


# --- the simulated backends (a document without device sections) ---------------------------------------------


def test_every_device_node_runs_on_the_sim_backend_by_default():
    servo, lamps, spectrometer, arm = (Harness(c) for c in (ServoNode, ToFLampNode, SpectrometerNode, ArmNode))
    try:
        goals = reachable_goals()
        ((topic, state),) = servo.send(topics.SERVO_COMMAND.key, servo_command(1, goals))
        assert topic == topics.SERVO_STATE.key and np.all(np.abs(np.asarray(state.present_ticks) - goals) < 200)
        assert servo.send(topics.ESTOP.key, estop()) == []
        ((topic, error),) = servo.send(topics.SERVO_COMMAND.key, servo_command(2, goals))
        assert topic == topics.NODE_ERROR.key_for("servo") and error.code == pb.ERROR_ESTOP
        ((_, state),) = lamps.send(topics.LAMP_COMMAND.key, lamp(1, True))
        assert state.on
        ((_, state),) = lamps.send(topics.ESTOP.key, estop())
        assert not state.on and not lamps.node.backend.device.lamps_on
        raws = spectrometer.send(topics.SPECTRUM_REQUEST.key, pb.CaptureRequest(request_id=1, count=2))
        assert [t for t, _ in raws] == [topics.SPECTRUM_RAW.key] * 2
        ((_, state),) = arm.send(topics.ESTOP.key, estop())
        assert state.error == "e-stop (operator)" and arm.node.backend.device.stops == 1
    finally:
        for h in (servo, lamps, spectrometer, arm):
            h.close()


# --- the rig config ----------------------------------------------------------------------------------------


def test_garbage_config_keys_name_the_key(tmp_path):
    rig = write_rig(tmp_path, servo={"backend": "dynamixel"}, servo__dynamixel={"baudrat": 57600})
    with pytest.raises(ConfigError, match=r"rig\.toml: servo\.dynamixel\.baudrat: unknown option \(known: "):
        host_device(ServoNode, rig, InProcessBus())
    cases = [
        ({"servo": {"dynamixel": {"baudrate": "fast"}}}, "servo.dynamixel.baudrate: expected an integer, got 'fast'"),
        ({"servo": {"backend": "dynamixel", "dynamixel": {"baudrate": 12345}}},
         "servo.dynamixel.baudrate: 12345 is not one of"),
        ({"servo": {"backend": "usb"}}, "servo.backend: expected one of 'sim', 'dynamixel', got 'usb'"),
        ({"servo": {"dynamixel": {"ids": [1, 2, 3]}}}, "servo.dynamixel.ids: the Stewart platform has 6 servos"),
        ({"servo": {"settle": {"still_s": 0}}}, "servo.settle.still_s: must be positive"),
        ({"tof_lamp": {"backend": "qtpy", "qtpy": {"ack_timeout_s": 0}}},
         "tof_lamp.qtpy.ack_timeout_s: must be positive"),
        ({"arm": {"backend": "ur"}}, "arm.ur.host: required with backend 'ur'"),
        ({"arm": {"backend": "ur", "ur": {"host": "h", "speed_m_s": 9.0}}},
         "arm.ur.speed_m_s: expected 0 < value <= 3.0"),
        ({"arm": {"ur": {"tcp_offset": [0, 0, 1]}}}, r"arm.ur.tcp_offset: expected 6 values"),
        ({"spectrometer": {"seabreeze": {"integration_time_us": 1.5}}},
         "spectrometer.seabreeze.integration_time_us: expected an integer"),
        ({"stewart": {"servos": {"tick_min": [5000] * 6}}}, "stewart.servos.tick_min"),
        ({"sim": {"scene": 3}}, "sim.scene: expected a string"),
        ({"servos": {}}, "servos: unknown section"),
    ]
    for doc, message in cases:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
            RigConfig.from_mapping(doc)
    with pytest.raises(ConfigError, match="rig config not found"):
        load_rig(tmp_path / "nope.toml")


def test_the_example_config_loads_and_documents_every_key():
    rig = load_rig(EXAMPLE)
    assert (rig.servo.backend.value, rig.tof_lamp.backend.value) == ("dynamixel", "qtpy")
    assert (rig.spectrometer.backend.value, rig.arm.backend.value, rig.arm.ur.host) == ("seabreeze", "ur",
                                                                                         "192.168.1.10")
    doc = tomllib.loads(EXAMPLE.read_text())
    for device in DEVICES:
        assert set(_dotted(doc[device])) == set(section_keys(device)), device
    assert set(RigConfig.from_mapping({}).servo.dynamixel.ids) == {1, 2, 3, 4, 5, 6}
    assert load_document(EXAMPLE).rig.arm.ur.host == "192.168.1.10"  # a rig file alone is a scan document


def _dotted(table: dict, prefix: str = "") -> list[str]:
    """The keys of a TOML table, sub-table keys dotted ("dynamixel.port")."""
    return [k for key, v in table.items()
            for k in (_dotted(v, f"{prefix}{key}.") if isinstance(v, dict) else [prefix + key])]
