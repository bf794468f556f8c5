"""Config files that cannot crash a tool (issue 15): whatever `--config F` names — not UTF-8, a directory,
a FIFO, a device, huge, absurd sizes, duplicate devices, a bad key in any rig section — every tool that
loads a scan document says so in one line naming the file and the key path, before anything runs."""

from __future__ import annotations

import copy
import os
import re
from pathlib import Path

import pytest

from prospect_flow.apps.cli import main
from prospect_flow.errors import ConfigError
from prospect_flow.rig.document import ScanDocument, default_document, load_document
from prospect_flow.rig.stored import read_document_text
from prospect_flow.runtime.config import MAX_CONFIG_BYTES, read_toml

CONFIG = Path(__file__).resolve().parent.parent / "config"
RIG_SECTIONS = ("servo", "tof_lamp", "spectrometer", "arm", "camera", "emulator", "sim")


def _refused(path: Path, *fragments: str) -> str:
    """load_document(path) fails with one line naming the file and every fragment."""
    with pytest.raises(ConfigError) as e:
        load_document(path)
    message = str(e.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def _cli(capsys, *argv: str) -> str:
    """`prospect ARGV` exits 2 with one `prospect: error:` line and no traceback."""
    assert main(list(argv)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prospect: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def _write(tmp_path: Path, text: str, name: str = "scan.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- 1, 2: the file itself ----------------------------------------------------------------------------------


def test_a_non_utf8_file_names_the_byte_and_its_offset(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[scan]\nid = "Besançon"\n'.encode("latin-1"))
    _refused(path, "not UTF-8 text (byte 0xe7 at offset 18, line 2)")
    # every tool that takes --config reads it the same way
    assert "not UTF-8" in _cli(capsys, "scan", "--config", str(path), "--print-config")
    assert "not UTF-8" in _cli(capsys, "node", "planner", "--config", str(path))
    assert "not UTF-8" in _cli(capsys, "experiment", "kinematics", "--config", str(path), "--out", str(tmp_path))
    with pytest.raises(ConfigError, match=r"not UTF-8 text \(byte 0xe7"):
        read_document_text(path)  # `prospect record --document`


def test_a_utf8_byte_order_mark_is_dropped(tmp_path):
    path = tmp_path / "notepad.toml"
    path.write_bytes(b'\xef\xbb\xbf[scan]\nid = "bom"\n')
    assert load_document(path).scan.id == "bom"


def _fifo(tmp_path: Path) -> Path:
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)  # opening it would block: refused from its stat
    return path


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda tmp: tmp, "is a directory, not a scan document"),
        (lambda tmp: tmp / "missing.toml", "scan document not found"),
        (lambda tmp: (tmp / "file").touch() or tmp / "file" / "scan.toml", "cannot read the scan document: Not a"),
        (_fifo, "not a regular file (a FIFO)"),
        (lambda tmp: Path("/dev/zero"), "not a regular file (a character device)"),
        (lambda tmp: Path("/proc/self/mem"), "cannot read the scan document: Input/output error"),  # EIO, even as root
    ],
    ids=["directory", "missing", "under-a-file", "fifo", "device", "read-error"],
)
def test_a_path_that_is_no_readable_file_is_one_line(tmp_path, capsys, make, fragment):
    path = make(tmp_path)
    _refused(path, fragment)
    assert fragment in _cli(capsys, "scan", "--config", str(path), "--print-config")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a chmod 000 file: permissions are not checked")
def test_an_unreadable_file_is_one_line(tmp_path):
    path = _write(tmp_path, "[scan]\n")
    path.chmod(0)
    try:
        _refused(path, "cannot read the scan document: Permission denied")
    finally:
        path.chmod(0o600)


def test_a_huge_or_absurdly_nested_file_is_one_line(tmp_path):
    big = tmp_path / "big.toml"
    with big.open("wb") as f:
        f.truncate(MAX_CONFIG_BYTES + 1)  # sparse: no 16 MiB written
    _refused(big, "larger than 16 MiB")
    _refused(_write(tmp_path, "a = " + "[" * 5000 + "]" * 5000 + "\n", "deep.toml"), "nested too deeply")
    _refused(_write(tmp_path, "[scan\n", "bad.toml"), "not valid TOML")
    with pytest.raises(ConfigError, match="nested too deeply"):
        ScanDocument.from_toml("a = " + "{b = " * 3000 + "1" + "}" * 3000, source="recording.mcap")
    with pytest.raises(ConfigError, match=r"--set value .*nested too deeply"):
        default_document().with_overrides({"planner": {"voxel_m": "[" * 5000 + "]" * 5000}})


def test_a_nul_character_in_a_string_is_refused(tmp_path):
    _refused(_write(tmp_path, '[servo.dynamixel]\nport = "/dev/ttyUSB0\\u0000"\n'),
             "servo.dynamixel.port: must not contain a NUL")


def test_read_toml_defaults_to_a_neutral_name(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.toml: config file not found$"):
        read_toml(tmp_path / "missing.toml")


# --- 3: sizes ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[sim]\nn_points = 1e13", "sim.n_points: must be at most 20000000 (a larger scene does not fit in memory), "
                                   "got 10000000000000"),
        ("[sim]\nn_points = 10", "sim.n_points: must be at least 1000"),
        ("[sim.camera]\nwidth = 100000", "sim.camera.width: must be at most 8192"),
        ("[sim.camera]\nscale = 8.0", "sim.camera.scale: the 640 × 576 image at scale 8.0 has 23592960 pixels, "
                                      "at most 2097152"),
        ("[sim.camera]\nframe_ns = 0", "sim.camera.frame_ns: must be positive"),
        ("[sim.camera]\nmin_range_m = 3.0", "sim.camera.min_range_m: must be below max_range_m"),
        ("[sim.spectrometer]\nbands = 1000000", "sim.spectrometer.bands: must be at most 4096"),
        ("[sim.spectrometer]\nmax_elements = 10000000", "sim.spectrometer.max_elements: must be at most 32768"),
        ("[sim.spectrometer]\nwavelength_coeffs = " + str([1.0] * 100),
         "sim.spectrometer.wavelength_coeffs: expected 1 to 8 polynomial coefficients"),
        ("[sim.spectrometer]\nwavelength_coeffs = [5000.0, 1.0]", "sim.spectrometer.wavelength_coeffs: the axis spans"),
        ("[sim.spectrometer]\nwavelength_coeffs = [500.0, -1.0]", "sim.spectrometer.wavelength_coeffs: the axis must "
                                                                 "increase"),
        ("[sim.spectrometer]\nintegration_time_us = 99999999999", "sim.spectrometer.integration_time_us: must be at "
                                                                  "most 10000000"),
        ("[sim.spectrometer]\nna = 2.0", "sim.spectrometer.na: must be at most 0.95"),
        ("[sim.spectrometer]\nreference_distance_m = 1.0", "sim.spectrometer.reference_distance_m: the fiber sees a "
                                                           "white-tile disc"),
        ("[sim.room_light]\ndirections = 100000", "sim.room_light.directions: must be at most 256"),
        ("[sim.servo]\nmax_speed_rad_s = 0.0", "sim.servo.max_speed_rad_s: must be positive"),
        ("[sim.servo]\ntransaction_ns = -1", "sim.servo.transaction_ns: must not be negative"),
        ("[sim.lamps]\nwarmup_s = 0.0", "sim.lamps.warmup_s: must be positive"),
        ("[sim.tof]\nresolution_m = 0.0", "sim.tof.resolution_m: must be positive"),
        ("[sim.tof]\ntiming_budget_ns = 1e13", "sim.tof.timing_budget_ns: must be at most 1000000000"),
        ("[sim.arm]\nhome_joints_rad = [0.0, 0.0]", "sim.arm.home_joints_rad: a UR arm has 6 joints"),
        ("[sim.camera]\ndropout = 2.0", "sim.camera.dropout: must be at most 1.0"),
        ("[servo.settle]\ntimeout_s = 1e9", "servo.settle.timeout_s: must be at most 600.0"),
        ("[servo.settle]\ntolerance_ticks = 100000", "servo.settle.tolerance_ticks: must be at most 4095"),
        ("[servo.dynamixel]\nlatency_ms = 1e9", "servo.dynamixel.latency_ms: must be at most 1000.0"),
        ("[tof_lamp.qtpy]\nmax_line_bytes = 10000000000", "tof_lamp.qtpy.max_line_bytes: must be at most 65536"),
        ("[tof_lamp.qtpy]\ntimeout_s = 1e13", "tof_lamp.qtpy.timeout_s: must be at most 60.0"),
        ("[tof_lamp]\nlamp_warmup_s = 1e6", "tof_lamp.lamp_warmup_s: must be at most 60.0"),
        ("[spectrometer.seabreeze]\nintegration_time_us = 1e13", "spectrometer.seabreeze.integration_time_us: must be "
                                                                 "at most 3600000000"),
        ("[arm.ur]\nmove_timeout_s = 1e13", "arm.ur.move_timeout_s: must be at most 3600.0"),
        ("[camera.realsense]\nwidth = 100000", "camera.realsense.width: must be at most 4096"),
        ("[camera.azure_kinect]\ntimeout_ms = 1e13", "camera.azure_kinect.timeout_ms: must be at most 600000"),
        ("[camera.file]\nscale_m = 1e13", "camera.file.scale_m: must be at most 1000.0"),
        ("[scan]\nseed = -1", "scan.seed: must not be negative"),
        ("[scan]\nid = '" + "x" * 1000 + "'", "scan.id: at most 200 characters"),
        ("[sim.servo]\ntransaction_ns = 1e300", "sim.servo.transaction_ns: expected a 64-bit integer"),
        ("[sim.servo]\ntransaction_ns = 100000000000000000000", "sim.servo.transaction_ns: expected a 64-bit integer"),
        ("[stewart.servos]\ntick_min = " + str(10**30), "stewart.servos.tick_min: expected"),  # was a numpy TypeError
        ("[sim]\nn_points = 400000.5", "sim.n_points: expected an integer, got 400000.5"),
        ("[emulator]\nsocket = '/tmp/" + "s" * 200 + "'", "emulator.socket: a Unix socket path holds at most 107"),
    ],
)
def test_every_size_like_setting_is_bounded_when_loaded(tmp_path, toml, message):
    _refused(_write(tmp_path, toml + "\n"), message)


def _numbers(table: dict, prefix: tuple[str, ...] = ()):
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _numbers(value, (*prefix, key))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            yield (*prefix, key), value


# The rig sections this change bounds; [stewart] is kinematics/stewart's and [nodes.*] each node's Params.
@pytest.mark.parametrize("section", RIG_SECTIONS)
def test_no_number_of_a_rig_section_takes_an_absurd_value(section):
    resolved = default_document().to_mapping()
    resolved.setdefault("emulator", {})
    checked = 0
    for path, value in _numbers(resolved[section], (section,)):
        doc = copy.deepcopy(resolved)
        table = doc
        for key in path[:-1]:
            table = table[key]
        table[path[-1]] = 10**13 if isinstance(value, int) else 1e13
        with pytest.raises(ConfigError, match="^" + re.escape(".".join(path)) + ": "):
            ScanDocument.from_mapping(doc)
        checked += 1
    assert checked or section == "emulator"


def test_an_integral_float_is_an_integer_anything_else_is_refused(tmp_path):
    doc = load_document(_write(tmp_path, "[sim]\nn_points = 4e5\n"))
    assert doc.rig.sim.n_points == 400_000 and isinstance(doc.rig.sim.n_points, int)
    assert "n_points = 400000\n" in doc.to_toml()  # written back as the integer
    for value in ("1.5", "inf", "nan", "true", "'400000'"):
        _refused(_write(tmp_path, f"[sim]\nn_points = {value}\n"), "sim.n_points: expected an integer")


def test_an_unknown_scene_is_refused_when_loaded_not_when_the_world_is_built(tmp_path):
    _refused(_write(tmp_path, "[sim]\nscene = 'moon'\n"),
             "sim.scene: unknown scene 'moon' (known: checker, slab, boulder)")


# --- 4: duplicates -----------------------------------------------------------------------------------------

HARDWARE = """
[servo]
backend = "dynamixel"
[servo.dynamixel]
port = "{servo}"
[tof_lamp]
backend = "qtpy"
[tof_lamp.qtpy]
port = "{qtpy}"
"""


def test_two_servos_with_one_id_are_refused(tmp_path):
    _refused(_write(tmp_path, "[servo.dynamixel]\nids = [1, 2, 3, 4, 5, 5]\n"),
             "servo.dynamixel.ids: expected distinct ids in 0..252, got [1, 2, 3, 4, 5, 5]")


def test_two_devices_on_one_serial_port_are_refused(tmp_path):
    _refused(_write(tmp_path, HARDWARE.format(servo="/dev/ttyUSB0", qtpy="/dev/ttyUSB0")),
             "tof_lamp.qtpy.port: '/dev/ttyUSB0' is also servo.dynamixel.port: two devices cannot share one port")
    target = tmp_path / "ttyACM0"
    target.touch()
    (tmp_path / "prospect-board").symlink_to(target)  # a udev symlink and its target: one device
    _refused(_write(tmp_path, HARDWARE.format(servo=target, qtpy=tmp_path / "prospect-board")),
             "tof_lamp.qtpy.port", "is also servo.dynamixel.port")
    _refused(_write(tmp_path, HARDWARE.format(servo="/dev/ttyUSB0", qtpy="")), "tof_lamp.qtpy.port: required")
    # a port only matters to a hardware backend: simulated devices keep theirs
    sim = HARDWARE.format(servo="/dev/ttyUSB0", qtpy="/dev/ttyUSB0").replace('"qtpy"', '"sim"', 1)
    assert load_document(_write(tmp_path, sim)).rig.tof_lamp.backend.value == "sim"


def test_the_emulator_socket_is_no_device_port(tmp_path):
    text = HARDWARE.format(servo="/tmp/h5-emu/rig.sock", qtpy="/tmp/h5-emu/qtpy")
    _refused(_write(tmp_path, text + '[emulator]\nsocket = "/tmp/h5-emu/rig.sock"\n'),
             "emulator.socket: '/tmp/h5-emu/rig.sock' is also servo.dynamixel.port")


def test_a_key_or_table_given_twice_is_one_line(tmp_path):
    _refused(_write(tmp_path, "[nodes.planner]\nvoxel_m = 0.05\n[nodes.planner]\nvoxel_m = 0.1\n"), "not valid TOML")
    _refused(_write(tmp_path, "[sim]\nn_points = 1000\nn_points = 2000\n"), "not valid TOML")


# --- 5: every section is checked when scan loads the document ----------------------------------------------


@pytest.mark.parametrize(
    ("toml", "path"),
    [
        ("[servo.dynamixel]\nbaudrate = 'fast'", "servo.dynamixel.baudrate: expected an integer"),
        ("[servo]\nbaudrate = 'fast'", "servo.baudrate: unknown option"),
        ("[tof_lamp.qtpy]\ntimeout_s = 'soon'", "tof_lamp.qtpy.timeout_s: expected a finite number"),
        ("[spectrometer]\nbackend = 'usb'", "spectrometer.backend: expected one of"),
        ("[arm.ur]\nspeed_m_s = 9.0", "arm.ur.speed_m_s: expected 0 < value <= 3.0"),
        ("[camera]\nbackend = 'kinect'", "camera.backend: expected one of"),
        ("[emulator]\nsocket = 3", "emulator.socket: expected a string"),
        ("[emulator]\nport = 'x'", "emulator.port: unknown option"),
        ("[sim.camera]\nwidht = 3", "sim.camera.widht: unknown option"),
        ("[stewart]\nrod_length_m = 'long'", "stewart.rod_length_m"),
    ],
)
def test_scan_checks_every_rig_section_before_it_runs(tmp_path, capsys, toml, path):
    config = _write(tmp_path, toml + "\n", "rig.toml")
    assert path in _cli(capsys, "scan", "--rig", str(config), "--print-config")
    assert path in _cli(capsys, "scan", "--rig", str(config), "--out", str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()  # refused before anything was started or written


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIG.glob("*.toml")))
def test_the_shipped_configs_and_their_resolved_documents_load(name):
    doc = load_document(CONFIG / name)
    resolved = doc.to_toml()
    assert ScanDocument.from_toml(resolved).to_toml() == resolved  # what --print-config writes loads again
