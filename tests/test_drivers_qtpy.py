"""QtPyToFLampBoard through pyserial against the board emulator on a pty; the firmware's protocol code."""

from __future__ import annotations

import re
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prospect_flow.drivers import protocols
from prospect_flow.drivers.emulators.qtpy import QtPyBoardEmulator
from prospect_flow.drivers.qtpy import BoardCounters, QtPyConfig, QtPyToFLampBoard, ToFBoardTimeout
from prospect_flow.drivers.tof_lamp_protocol import (
    Ack,
    BoardError,
    Hello,
    LineError,
    LineFault,
    Ranges,
    frame,
    parse_line,
)
from prospect_flow.errors import ConfigError, DriverError

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware" / "qtpy_tof_lamp"
# generous enough for a loaded 2-core CI machine; the stall tests wait these out
FAST = {"timeout_s": 0.5, "ack_timeout_s": 0.5, "hello_timeout_s": 1.0}


def open_board(port: str) -> QtPyToFLampBoard:
    return QtPyToFLampBoard(QtPyConfig(port, **FAST))


@pytest.fixture
def emu(tmp_path):
    # A stable path like a udev symlink, so a reconnect (a new pty) keeps the same port name.
    with QtPyBoardEmulator(link=tmp_path / "ttyQTPY") as e:
        yield e


@pytest.fixture
def board(emu):
    with open_board(emu.port) as b:
        yield b


def counts(board: QtPyToFLampBoard, **expected: int) -> None:
    got = {k: getattr(board.counters, k) for k in expected}
    assert got == expected, board.counters


# --- the protocol itself --------------------------------------------------------------------------------


def test_readme_example_lines_parse():
    text = (FIRMWARE / "README.md").read_text()
    block = text.split("Checked example lines", 1)[1].split("```")[1]
    lines = [ln for ln in block.splitlines() if ln.strip()]
    hello, ranges, ack = (parse_line(ln.encode()) for ln in lines)
    assert hello == Hello("1", "prospect-tof-lamp", 1, "1.0.0", (True, True, True), False)
    assert ranges == Ranges("2", 17, (31, 30, None), (0, 2, None), False)
    assert ack == Ack("3", True)


@pytest.mark.parametrize(
    ("raw", "fault"),
    [
        (b"RANGE seq=1 mm=1,2,3 status=0,0,0 lamps=off", LineFault.NO_CHECKSUM),
        (b"RANGE seq=1 mm=1,2,3 status=0,0,0 lamps=off*00", LineFault.BAD_CHECKSUM),
        (b"\xffRANGE*00", LineFault.NOT_ASCII),
        (frame("RANGE seq=1 mm=1,2 status=0,0 lamps=off"), LineFault.MALFORMED),
        (frame("RANGE seq=1 mm=1,-,3 status=0,0,0 lamps=off"), LineFault.MALFORMED),
        (frame("RANGE seq=x mm=1,2,3 status=0,0,0 lamps=off"), LineFault.MALFORMED),
        (frame("ACK lamps=1"), LineFault.MALFORMED),  # lamp state is on/off, never a pin level
        (frame("WHAT now"), LineFault.MALFORMED),
    ],
)
def test_bad_lines_are_rejected(raw, fault):
    with pytest.raises(LineError) as e:
        parse_line(raw)
    assert e.value.fault is fault


def _load_firmware() -> types.ModuleType:
    # Executed from source (no .pyc beside the firmware); only main() touches CircuitPython modules.
    path = FIRMWARE / "code.py"
    module = types.ModuleType("qtpy_tof_lamp_code")
    exec(compile(path.read_text(), str(path), "exec"), module.__dict__)
    return module


class _Pin:
    value = True  # floating high before the firmware drives it


class _Sensor:
    def __init__(self, mm, status=0, fail=False):
        self.mm, self.status, self.fail = mm, status, fail

    def measure(self):
        if self.fail:
            raise OSError("I2C NACK")
        return self.mm, self.status


def test_firmware_speaks_the_host_protocol():
    fw = _load_firmware()
    pin = _Pin()
    dev = fw.Board(pin, [_Sensor(31), None, _Sensor(1300, 2)])
    assert pin.value is False  # lamps off at boot
    assert parse_line(dev.hello()) == Hello(None, "prospect-tof-lamp", 1, fw.FIRMWARE, (True, False, True), False)
    assert parse_line(dev.handle("HELLO 9")).tag == "9"
    assert parse_line(dev.handle("LAMPS ON 4")) == Ack("4", True) and pin.value is True
    assert parse_line(dev.handle("RANGE 5")) == Ranges("5", 1, (31, None, 1300), (0, None, 2), True)
    assert parse_line(dev.handle("LAMPS OFF")) == Ack(None, False) and pin.value is False
    dev.sensors[0].fail = True
    assert parse_line(dev.handle("RANGE 6")) == Ranges("6", 2, (None, None, 1300), (None, None, 2), False)
    err = parse_line(dev.handle("BLINK 7"))
    assert isinstance(err, BoardError) and (err.tag, err.code) == ("7", "unknown-command")
    assert dev.handle("   ") is None


# --- the driver against the emulator ----------------------------------------------------------------------


def test_open_greets_and_switches_lamps_off(emu, board):
    assert isinstance(board, protocols.ToFLampBoard)
    assert [c.split()[0] for c in emu.commands[:2]] == ["HELLO", "LAMPS"]
    assert emu.commands[1].startswith("LAMPS OFF")
    assert board.firmware.firmware == "1.0.0" and board.lamps_on is False


def test_read_ranges_in_metres_with_sequence(emu, board):
    emu.set_ranges((25, 1200, 31), (0, 4, 0))
    r1 = board.read_ranges()
    assert r1.distance_m.dtype == np.float64 and r1.distance_m.tolist() == [0.025, 1.2, 0.031]
    assert r1.status.tolist() == [0, 4, 0] and r1.lamps_on is False and r1.stamp_ns > 0
    r2 = board.read_ranges()
    assert r2.sequence == r1.sequence + 1
    counts(board, readings=2, sequence_gaps=0, malformed=0)


def test_lamps_are_acknowledged_and_explicit(emu, board):
    board.set_lamps(True)
    assert emu.lamps_on is True and board.lamps_on is True
    assert board.read_ranges().lamps_on is True  # ranging with lamps on is flagged, never hidden
    board.set_lamps(False)
    assert emu.lamps_on is False and board.lamps_on is False
    assert emu.lamp_history == [True, False]


def test_missing_ack_is_a_timeout(emu, board):
    emu.drop_next()
    with pytest.raises(ToFBoardTimeout, match="no answer to LAMPS ON within 0.5 s"):
        board.set_lamps(True)
    counts(board, timeouts=1)
    board.set_lamps(False)  # the link still works
    assert emu.lamps_on is False


def test_malformed_lines_are_counted_and_skipped(emu, board):
    emu.inject_before_next_reply(
        b"garbage\n" + b"RANGE tag=1 seq=1 mm=1,2,3 status=0,0,0 lamps=off*00\n" + b"\xff\xfe\n" + b"\r\n"
    )
    r = board.read_ranges()
    assert r.distance_m.tolist() == [0.03, 0.031, 0.029]
    counts(board, malformed=3, bad_checksum=1, readings=1)


def test_stale_and_unsolicited_lines(emu, board):
    emu.inject_before_next_reply(frame("RANGE tag=999 seq=40 mm=1,2,3 status=0,0,0 lamps=off"))
    emu.inject_before_next_reply(frame("ERR code=i2c msg=sensor 2 lost"))
    assert board.read_ranges().distance_m[0] == 0.03
    counts(board, stale=1, board_errors=1)


def test_partial_lines(emu, board):
    emu.truncate_next(12)  # the reply is cut: the host times out and drops the fragment
    with pytest.raises(ToFBoardTimeout, match="partial line"):
        board.read_ranges()
    counts(board, partial=1, timeouts=1)
    emu.inject(b"RANGE tag=77 seq=")  # a fragment the board never finished: dropped before the next command
    assert board.read_ranges().sequence >= 1
    assert board.counters.partial == 2
    emu.inject_before_next_reply(b"ACK tag=5 lam")  # glued in front of the reply itself
    assert board.read_ranges().distance_m.shape == (3,)
    counts(board, partial=3)


def test_overlong_line(emu, board):
    emu.inject_before_next_reply(b"x" * 600)  # junk glued in front of the reply: cut, the reply recovered
    assert board.read_ranges().distance_m.shape == (3,)
    counts(board, overlong=1, partial=1)
    emu.stall()
    emu.inject(b"y" * 600)
    with pytest.raises(ToFBoardTimeout):
        board.read_ranges()
    assert board.counters.overlong == 2
    emu.stall(False)
    assert board.read_ranges().distance_m.shape == (3,)


def test_missing_sensor(emu, board):
    emu.set_sensor_present(2, False)
    r = board.read_ranges()
    assert np.isnan(r.distance_m[2]) and r.status[2] == 255 and r.distance_m[0] == 0.03
    counts(board, missing_sensor=1)


def test_sequence_gap_and_board_restart(emu, board):
    board.read_ranges()
    with emu._cond:
        emu.seq += 5  # five readings the host never saw
    board.read_ranges()
    counts(board, sequence_gaps=1)
    board.set_lamps(True)
    emu.restart()
    r = board.read_ranges()
    assert r.sequence == 1 and r.lamps_on is False and board.lamps_on is False
    counts(board, board_restarts=1, sequence_gaps=1)


def test_disconnect_is_reported_then_reconnected(emu, board):
    board.set_lamps(True)
    emu.disconnect()
    assert emu.lamps_on is False  # the firmware drops the lamps with the USB link
    with pytest.raises(DriverError, match="disconnected during RANGE"):
        board.read_ranges()
    counts(board, disconnects=1)
    with pytest.raises(DriverError, match="cannot open the ToF/lamp board"):
        board.read_ranges()  # still unplugged
    emu.reconnect()
    assert board.read_ranges().distance_m.shape == (3,)
    counts(board, disconnects=1, reconnects=1)
    assert emu.commands[-3].startswith("HELLO") and emu.commands[-2].startswith("LAMPS OFF")


def test_close_switches_lamps_off_and_waits_for_the_ack(emu):
    with open_board(emu.port) as board:
        board.set_lamps(True)
        before = emu.handled
    assert emu.lamps_on is False and emu.commands[-1].startswith("LAMPS OFF")
    assert emu.handled == before + 1
    with pytest.raises(DriverError, match="is closed"):
        board.read_ranges()


def test_close_without_ack_raises_but_releases_the_port(emu):
    board = open_board(emu.port)
    emu.stall()
    with pytest.raises(DriverError, match="could not confirm the lamps off"):
        board.close()
    assert board.closed
    board.close()


def test_wrong_firmware_and_no_firmware(tmp_path):
    with QtPyBoardEmulator(proto=2) as emu, pytest.raises(DriverError, match="flash firmware/qtpy_tof_lamp"):
        open_board(emu.port)
    with QtPyBoardEmulator() as emu:
        emu.stall()
        with pytest.raises(ToFBoardTimeout, match="no answer to HELLO"):
            open_board(emu.port)
    with pytest.raises(DriverError, match="cannot open"):
        open_board(str(tmp_path / "nothing"))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(max_size=80))
def test_junk_never_escapes_as_anything_but_a_driver_error(emu, board, junk):
    emu.inject_before_next_reply(junk)
    try:
        r = board.read_ranges()
    except DriverError:
        return
    assert r.distance_m.shape == (3,) and r.status.shape == (3,)


def test_counters_are_a_frozen_snapshot(board):
    snap = board.counters
    assert isinstance(snap, BoardCounters)
    with pytest.raises(AttributeError):
        snap.lines = 3
    assert re.search(r"readings=0", repr(snap))


def test_config_defaults_and_checks():
    assert QtPyConfig() == QtPyConfig("/dev/ttyACM0", 115200, 0.5, 0.25, 2.0, 256)  # defaults alone
    # Errors name the field; a rig prefixes its section path (tests/test_rig_config.py).
    with pytest.raises(ConfigError, match=r"^ack_timeout_s: must be positive, got 0"):
        QtPyConfig(ack_timeout_s=0)
    with pytest.raises(ConfigError, match=r"^baudrate: must be positive"):
        QtPyConfig(baudrate=0)
    with pytest.raises(ConfigError, match=r"^max_line_bytes: must be at least 64"):
        QtPyConfig(max_line_bytes=10)
