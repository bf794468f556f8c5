"""DynamixelBus through the real dynamixel_sdk against the Protocol 2.0 servo-chain emulator on a pty."""

from __future__ import annotations

import dynamixel_sdk as dxl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from prospect_flow.drivers import protocols
from prospect_flow.drivers.dynamixel import (
    DynamixelBus,
    DynamixelCommError,
    DynamixelConfig,
    MissingServoError,
    ServoWindowError,
)
from prospect_flow.drivers.emulators.dynamixel import ServoChainEmulator, decode_stream, encode_packet
from prospect_flow.drivers.xl330 import Reg
from prospect_flow.errors import ConfigError, DriverError, UnreachablePoseError
from prospect_flow.kinematics.stewart import ServoCalibration, StewartGeometry

FAST = {"latency_ms": 12.0, "boot_timeout_s": 0.3}  # packet timeouts of ~28 ms instead of ~36 ms
SERVOS = StewartGeometry.prospect().servos
WINDOW = {"tick_min": SERVOS.tick_min, "tick_max": SERVOS.tick_max}  # the published goal window


def open_bus(port: str, **settings) -> DynamixelBus:
    """A bus on `port` with the published goal window and short timeouts; `settings` are DynamixelConfig's."""
    return DynamixelBus(DynamixelConfig(port, **{**FAST, **settings}), **WINDOW)

# --- an independent Protocol 2.0 encoder, written here from the ROBOTIS spec -------------------------


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = (c << 1) ^ 0x8005 if c & 0x8000 else c << 1
        table.append(c & 0xFFFF)
    return table


_TABLE = _crc_table()


def spec_crc(data: bytes) -> int:
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def spec_packet(servo_id: int, instruction: int, params: bytes) -> bytes:
    body = bytearray()
    for b in bytes([instruction]) + params:
        body.append(b)
        if len(body) >= 3 and body[-3:] == b"\xff\xff\xfd":
            body.append(0xFD)
    head = bytes([0xFF, 0xFF, 0xFD, 0x00, servo_id, (len(body) + 2) & 0xFF, (len(body) + 2) >> 8])
    crc = spec_crc(head + body)
    return head + bytes(body) + bytes([crc & 0xFF, crc >> 8])


def spec_sync_write(address: int, size: int, values: dict[int, int]) -> bytes:
    params = address.to_bytes(2, "little") + size.to_bytes(2, "little")
    for servo_id, v in values.items():
        params += bytes([servo_id]) + v.to_bytes(size, "little")
    return spec_packet(0xFE, 0x83, params)


def test_the_test_encoder_matches_the_e_manual_examples():
    # Ping of id 1 and a sync write of goals 150 (id 1) and 170 (id 2), from the ROBOTIS e-manual.
    assert spec_packet(1, 0x01, b"").hex(" ") == "ff ff fd 00 01 03 00 01 19 4e"
    assert spec_sync_write(116, 4, {1: 150, 2: 170}).hex(" ") == (
        "ff ff fd 00 fe 11 00 83 74 00 04 00 01 96 00 00 00 02 aa 00 00 00 82 87"
    )


@given(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=64))
@settings(max_examples=200, deadline=None)
def test_emulator_codec_agrees_with_the_spec_encoder(servo_id, instruction, params):
    raw = spec_packet(servo_id, instruction, params)
    assert encode_packet(servo_id, instruction, params) == raw
    buffer = bytearray(b"\x00\xff" + raw + raw[:5])  # garbage before, a partial packet after
    (packet,) = decode_stream(buffer)
    assert packet.crc_ok and packet.servo_id == servo_id
    assert (packet.instruction, packet.params) == (instruction, params)
    assert bytes(buffer) == raw[:5]


# --- fixtures -----------------------------------------------------------------------------------------


@pytest.fixture
def emu():
    with ServoChainEmulator() as e:
        yield e


@pytest.fixture
def bus(emu):
    with open_bus(emu.port) as b:
        yield b


def _window():
    return SERVOS.tick_min, SERVOS.tick_max


# --- opening ------------------------------------------------------------------------------------------


def test_open_configures_every_servo(emu):
    lo, hi = _window()
    with open_bus(emu.port, profile_velocity=77, profile_acceleration=9, position_p_gain=640,
                  position_i_gain=3, position_d_gain=12) as bus:
        assert isinstance(bus, protocols.ServoBus)
        assert bus.ids == (1, 2, 3, 4, 5, 6)
        pinged = [p.servo_id for p in emu.packets if p.instruction == 0x01]
        assert pinged[:6] == [1, 2, 3, 4, 5, 6]
        for k, servo_id in enumerate(bus.ids):
            reg = lambda r, i=servo_id: emu.register(i, r)  # noqa: E731
            assert reg(Reg.OPERATING_MODE) == 3
            assert reg(Reg.TORQUE_ENABLE) == 1
            assert (reg(Reg.PROFILE_VELOCITY), reg(Reg.PROFILE_ACCELERATION)) == (77, 9)
            assert (reg(Reg.POSITION_P_GAIN), reg(Reg.POSITION_I_GAIN), reg(Reg.POSITION_D_GAIN)) == (640, 3, 12)
            assert (reg(Reg.MIN_POSITION_LIMIT), reg(Reg.MAX_POSITION_LIMIT)) == (lo[k], hi[k])
            assert reg(Reg.GOAL_POSITION) == reg(Reg.PRESENT_POSITION)  # holds where it was: no jump


def test_eeprom_is_written_only_when_it_differs(emu):
    with open_bus(emu.port):
        pass
    start = len(emu.packets)
    with open_bus(emu.port):
        writes = [p for p in emu.packets[start:] if p.instruction == 0x03]
        assert writes and all(int.from_bytes(p.params[:2], "little") >= 64 for p in writes)


def test_missing_servos_are_named(emu):
    emu.set_online(3, False)
    emu.set_online(5, False)
    with pytest.raises(MissingServoError, match=r"servo 3, 5 did not answer a ping") as info:
        open_bus(emu.port)
    assert info.value.ids == (3, 5)
    assert all(emu.register(i, Reg.TORQUE_ENABLE) == 0 for i in (1, 2, 4, 6))


def test_a_servo_outside_its_window_at_open_is_left_without_torque(emu):
    emu.set_present(2, 3500)
    with pytest.raises(DriverError, match=r"servo 2 is at 3500 ticks, outside its window 1024\.\.2617"):
        open_bus(emu.port)
    assert all(emu.register(i, Reg.TORQUE_ENABLE) == 0 for i in emu.servos)


def test_a_hardware_error_at_open_reboots_that_servo(emu):
    emu.inject_hardware_error(4, 0x04)
    with open_bus(emu.port) as bus:
        assert emu.servos[4].reboots == 1
        assert emu.register(4, Reg.TORQUE_ENABLE) == 1
        assert [f.servo_id for f in bus.faults] == [4]
        assert "overheating" in bus.faults[0].describe()


def test_port_that_does_not_exist(tmp_path):
    with pytest.raises(DriverError, match="cannot open servo port"):
        open_bus(str(tmp_path / "ttyNONE"))


def test_bad_configs():
    assert DynamixelConfig() == DynamixelConfig("/dev/ttyUSB0", 57600, (1, 2, 3, 4, 5, 6))  # defaults alone
    # Errors name the field; a rig prefixes its section path (tests/test_rig_config.py).
    with pytest.raises(ConfigError, match=r"^baudrate: 12345 is not one of"):
        DynamixelConfig("x", baudrate=12345)
    with pytest.raises(ConfigError, match=r"^ids: expected distinct ids"):
        DynamixelConfig("x", ids=(1, 1))
    with pytest.raises(ConfigError, match=r"^position_p_gain: expected 0\.\.16383, got 20000"):
        DynamixelConfig("x", position_p_gain=20000)
    with pytest.raises(ConfigError, match=r"^latency_ms: must be positive"):
        DynamixelConfig("x", latency_ms=0.0)
    with pytest.raises(ConfigError, match=r"^retries: expected 0\.\.10"):
        DynamixelConfig("x", retries=11)


def test_bad_windows_are_refused_before_the_port_is_opened(tmp_path):
    config = DynamixelConfig(str(tmp_path / "ttyNONE"), **FAST)  # opening it would be a DriverError
    with pytest.raises(ConfigError, match="tick_min"):
        DynamixelBus(config, tick_min=(3000,) * 6, tick_max=(2000,) * 6)
    with pytest.raises(ConfigError, match="tick_min/tick_max"):
        DynamixelBus(config, tick_min=(0,) * 6, tick_max=(4096,) * 6)
    with pytest.raises(ConfigError, match=r"tick_min: expected one value or 6"):
        DynamixelBus(config, tick_min=(), tick_max=(3000,) * 6)
    with pytest.raises(ConfigError, match=r"tick_max: expected integers"):
        DynamixelBus(config, tick_min=1000, tick_max=[3000.5] * 6)
    with pytest.raises(TypeError, match="tick_min"):
        DynamixelBus(config)  # type: ignore[call-arg]  # no silent default to the published window


def test_one_window_value_holds_for_every_servo(emu):
    with DynamixelBus(DynamixelConfig(emu.port, **FAST), tick_min=1000, tick_max=(3000,)) as bus:
        assert [emu.register(i, Reg.MIN_POSITION_LIMIT) for i in bus.ids] == [1000] * 6
        assert [emu.register(i, Reg.MAX_POSITION_LIMIT) for i in bus.ids] == [3000] * 6
        with pytest.raises(ServoWindowError, match=r"servo 6: 3001 not in 1000\.\.3000"):
            bus.write_goal_ticks([2048] * 5 + [3001])


# --- goals and positions ---------------------------------------------------------------------------------


def test_sync_write_bytes_match_an_independent_encoding(emu, bus):
    goals = [2000, 1500, 2100, 2600, 3072, 1024]
    before = emu.handled
    bus.write_goal_ticks(np.array(goals))
    emu.wait_handled(before + 1)
    expected = spec_sync_write(116, 4, dict(zip(bus.ids, goals, strict=True)))
    assert emu.packets[-1].raw == expected
    assert [emu.register(i, Reg.GOAL_POSITION) for i in bus.ids] == goals
    assert bus.read_present_ticks().tolist() == goals


def test_goals_outside_the_window_are_refused_before_anything_is_written(emu, bus):
    lo, hi = _window()
    goals = (lo + hi) // 2
    goals[1] = hi[1] + 1
    goals[4] = lo[4] - 7
    before = emu.handled
    with pytest.raises(ServoWindowError, match=r"nothing was sent: servo 2: 2618 not in 1024\.\.2617; servo 5") as e:
        bus.write_goal_ticks(goals)
    assert [v[0] for v in e.value.violations] == [2, 5]
    for bad in ([np.nan] * 6, [2000.5] * 6, [2000] * 5):
        with pytest.raises(DriverError):
            bus.write_goal_ticks(np.array(bad))
    # Nothing went out: a read still finds the old goals, and only its one packet reached the chain.
    assert bus.read_present_ticks().tolist() == [2048] * 6
    assert emu.handled == before + 1


def test_window_agrees_with_servo_calibration(emu):
    cal = ServoCalibration.for_window(np.radians(-50), np.radians(90))
    with DynamixelBus(DynamixelConfig(emu.port, **FAST), tick_min=cal.tick_min, tick_max=cal.tick_max) as bus:
        angles = np.radians([-50, 90, 0, 45, -20, 89])
        bus.write_goal_ticks(cal.to_ticks(angles))  # every goal the calibration allows is accepted
        over = np.radians([-50.2, 0, 0, 0, 0, 90.3])
        with pytest.raises(UnreachablePoseError):
            cal.to_ticks(over)
        raw = cal.zero_ticks + cal.direction * np.rint(over / (2 * np.pi / 4096))
        with pytest.raises(ServoWindowError) as e:
            bus.write_goal_ticks(raw)
        assert [v[0] for v in e.value.violations] == [1, 6]


def test_present_ticks_are_signed_int64(emu, bus):
    for servo_id, ticks in zip(bus.ids, (1500, 1100, 2500, 2000, 3000, 1024), strict=True):
        emu.set_present(servo_id, ticks)
    present = bus.read_present_ticks()
    assert present.dtype == np.int64 and present.tolist() == [1500, 1100, 2500, 2000, 3000, 1024]
    emu.set_present(3, -5)
    assert bus.read_present_ticks()[2] == -5


def test_stuffed_bytes_survive_the_sdk_and_the_emulator(emu, bus):
    # FF FF FD inside the data (Goal Velocity is free RAM: no range check). dynamixel-sdk 4.1.0 sends
    # such an instruction unstuffed (txPacket drops addStuffing's result when the packet grows); the
    # emulator takes it either way. Goal positions (0..4095) can never contain FF FF FD.
    port = bus._port
    ph = dxl.PacketHandler(2.0)
    result, error = ph.writeTxRx(port, 2, Reg.GOAL_VELOCITY.address, 4, [0xFF, 0xFF, 0xFD, 0x00])
    assert (result, error) == (dxl.COMM_SUCCESS, 0)
    assert emu.packets[-1].params == b"\x68\x00\xff\xff\xfd\x00"
    # The status packet carrying it is stuffed by the emulator and unstuffed by the SDK.
    assert b"\xff\xff\xfd\xfd" in spec_packet(2, 0x55, b"\x00\xff\xff\xfd\x00")
    data, result, _ = ph.readTxRx(port, 2, Reg.GOAL_VELOCITY.address, 4)
    assert result == dxl.COMM_SUCCESS and bytes(data) == b"\xff\xff\xfd\x00"


# --- faults -----------------------------------------------------------------------------------------------


def test_a_servo_that_stops_answering_is_named(emu, bus):
    emu.set_online(4, False)
    with pytest.raises(DynamixelCommError, match=r"servo 4 did not answer the sync read of address 132"):
        bus.read_present_ticks()
    emu.set_online(4, True)
    assert bus.read_present_ticks().shape == (6,)


def test_a_stalled_bus_times_out_quickly(emu, bus):
    emu.stall()
    with pytest.raises(DynamixelCommError, match=r"servo 1 did not answer .*There is no status packet"):
        bus.read_present_ticks()
    emu.stall(False)
    assert bus.read_present_ticks().shape == (6,)


def test_corrupt_and_partial_status_packets(emu, bus):
    emu.corrupt_next()  # one bad CRC: the retry reads it again
    assert bus.read_present_ticks().shape == (6,)
    emu.corrupt_next(12)  # every status of both attempts of a 6-servo sync read
    with pytest.raises(DynamixelCommError, match="servo 1 did not answer .*Incorrect status packet"):
        bus.read_present_ticks()
    emu.truncate_next(9, count=12)
    with pytest.raises(DynamixelCommError, match="servo 1"):
        bus.read_hardware_errors()
    assert bus.read_present_ticks().shape == (6,)


def test_no_retries(emu):
    with open_bus(emu.port, retries=0) as bus:
        emu.corrupt_next()
        with pytest.raises(DynamixelCommError):
            bus.read_present_ticks()


def test_hardware_error_is_reported_rebooted_and_reconfigured(emu, caplog):
    with open_bus(emu.port, profile_velocity=55, position_p_gain=700) as bus:
        bus.write_goal_ticks([2000] * 6)
        emu.inject_hardware_error(3, 0x20)
        assert emu.register(3, Reg.TORQUE_ENABLE) == 0
        errors = bus.read_hardware_errors()
        assert errors.dtype == np.int64 and errors.tolist() == [0, 0, 0x20, 0, 0, 0]
        assert "servo 3: hardware error 0x20 (overload), rebooted and reconfigured" in caplog.text
        assert emu.servos[3].reboots == 1
        assert emu.register(3, Reg.HARDWARE_ERROR_STATUS) == 0
        assert emu.register(3, Reg.TORQUE_ENABLE) == 1
        assert emu.register(3, Reg.PROFILE_VELOCITY) == 55  # RAM was reset by the reboot, then re-applied
        assert emu.register(3, Reg.POSITION_P_GAIN) == 700
        assert bus.read_hardware_errors().tolist() == [0] * 6
        assert len(bus.faults) == 1


def test_hardware_error_without_reboot(emu):
    with open_bus(emu.port, reboot_on_error=False) as bus:
        emu.inject_hardware_error(6, 0x01)
        assert bus.read_hardware_errors()[5] == 1
        assert emu.servos[6].reboots == 0 and not bus.faults[0].rebooted


def test_disconnect_is_a_driver_error(emu):
    bus = open_bus(emu.port)
    emu.disconnect()
    with pytest.raises(DynamixelCommError, match="the port .* is gone"):
        bus.read_present_ticks()
    with pytest.raises(DynamixelCommError, match="torque off failed on close"):
        bus.close()
    assert bus.closed


# --- closing ----------------------------------------------------------------------------------------------


def test_close_turns_torque_off_even_after_an_error(emu):
    with pytest.raises(RuntimeError, match="boom"), open_bus(emu.port):
        assert all(emu.register(i, Reg.TORQUE_ENABLE) == 1 for i in emu.servos)
        raise RuntimeError("boom")
    assert all(emu.register(i, Reg.TORQUE_ENABLE) == 0 for i in emu.servos)


def test_closed_bus_refuses_calls_and_close_is_idempotent(emu):
    bus = open_bus(emu.port)
    bus.close()
    bus.close()
    with pytest.raises(DriverError, match="is closed"):
        bus.read_present_ticks()


def test_torque_disabled_block(emu, bus):
    with bus.torque_disabled():
        assert all(emu.register(i, Reg.TORQUE_ENABLE) == 0 for i in emu.servos)
        emu.set_present(1, 2222)  # moved by hand
    assert emu.register(1, Reg.TORQUE_ENABLE) == 1
    assert emu.register(1, Reg.GOAL_POSITION) == 2222
