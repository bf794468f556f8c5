"""The rig config: each device section embeds its driver's config as a sub-table ([servo.dynamixel], ...),
one definition, default and checker per setting; errors name the full key path; the example documents
every key with its default; a rig round-trips through its mapping and TOML; open_backend hands each
driver its config."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from test_drivers_spectrometers import StubDevice, StubSeaBreezeError
from test_drivers_ur import StubControl, StubReceive

from prospect_flow.drivers.dynamixel import DynamixelConfig
from prospect_flow.drivers.emulators.dynamixel import ServoChainEmulator
from prospect_flow.drivers.emulators.qtpy import QtPyBoardEmulator
from prospect_flow.drivers.qtpy import QtPyConfig
from prospect_flow.drivers.spectrometers import SeabreezeConfig, SpectrometerNotSupportedError
from prospect_flow.drivers.ur import URConfig
from prospect_flow.drivers.xl330 import Reg
from prospect_flow.errors import ConfigError, ProspectError
from prospect_flow.rig import DEVICES, ArmBackend, RigConfig, load_rig, open_backend, section_keys
from prospect_flow.rig.config import ArmSection, ServoSection, SettleConfig, SpectrometerSection, ToFLampSection

EXAMPLE = Path(__file__).resolve().parent.parent / "config" / "rig.example.toml"
DRIVER_CONFIG = {"servo": "dynamixel", "tof_lamp": "qtpy", "spectrometer": "seabreeze", "arm": "ur",
                 "camera": "file"}  # sub-tables


def _flat(table: dict, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _same(a: RigConfig, b: RigConfig) -> None:
    """Equal rigs: StewartGeometry compares by identity (numpy fields), so the geometry by its table."""
    for name in (*DEVICES, "sim"):
        assert getattr(a, name) == getattr(b, name), name
    assert a.stewart.to_mapping() == b.stewart.to_mapping()
    assert a.to_mapping() == b.to_mapping()


# --- the shape ----------------------------------------------------------------------------------------------


def test_sections_embed_the_driver_configs():
    rig = RigConfig()
    assert rig.servo == ServoSection(dynamixel=DynamixelConfig(), settle=SettleConfig())
    assert rig.tof_lamp == ToFLampSection(qtpy=QtPyConfig(), lamp_warmup_s=1.0)
    assert rig.spectrometer == SpectrometerSection(seabreeze=SeabreezeConfig())
    assert rig.arm == ArmSection(ur=URConfig())
    assert section_keys("arm") == ("backend", *(f"ur.{f.name}" for f in dataclasses.fields(URConfig)))
    assert "dynamixel.tick_min" not in section_keys("servo")  # the window is [stewart.servos] only
    assert section_keys("servo")[-4:] == ("settle.timeout_s", "settle.poll_s", "settle.still_s",
                                          "settle.tolerance_ticks")


def test_the_example_loads_and_documents_every_key_with_its_default():
    rig = load_rig(EXAMPLE)
    assert [rig.section(d).backend.value for d in DEVICES] == ["dynamixel", "qtpy", "seabreeze", "ur", "azure_kinect"]
    assert (rig.servo.dynamixel.port, rig.tof_lamp.qtpy.port) == ("/dev/ttyUSB0", "/dev/ttyACM0")
    assert (rig.arm.ur.host, rig.arm.ur.tcp_offset) == ("192.168.1.10", (0.0, 0.0, 0.05, 0.0, 0.0, 0.0))
    doc = tomllib.loads(EXAMPLE.read_text())
    defaults = RigConfig().to_mapping()
    # What the example sets on purpose: hardware backends, the arm's address and TCP, the camera's pose
    # (no default: None).
    chosen = {"backend", "ur.host", "ur.tcp_offset", "to_base"}
    for device in DEVICES:
        shown = _flat(doc[device])
        assert sorted(shown) == sorted(section_keys(device)), device  # every key (TOML puts sub-tables last)
        default = _flat(defaults[device])
        assert {k: v for k, v in shown.items() if k not in chosen} == {k: default[k] for k in shown
                                                                       if k not in chosen}, device


# --- errors ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"servo": {"dynamixel": {"baudrate": 12345}}}, "servo.dynamixel.baudrate: 12345 is not one of"),
        ({"servo": {"dynamixel": {"baudrate": "fast"}}}, "servo.dynamixel.baudrate: expected an integer, got 'fast'"),
        ({"servo": {"dynamixel": {"ids": [1, 2, 3]}}}, "servo.dynamixel.ids: the Stewart platform has 6 servos"),
        ({"servo": {"dynamixel": {"ids": [1, 1, 2, 3, 4, 5]}}}, "servo.dynamixel.ids: expected distinct ids"),
        ({"servo": {"dynamixel": {"latency_ms": 0}}}, "servo.dynamixel.latency_ms: must be positive"),
        ({"servo": {"dynamixel": {"tick_min": [1100] * 6}}}, "servo.dynamixel.tick_min: unknown option"),
        ({"servo": {"settle": {"timeout_s": 0}}}, "servo.settle.timeout_s: must be positive"),
        ({"servo": {"settle": {"tolerance_ticks": -1}}}, "servo.settle.tolerance_ticks: must not be negative"),
        ({"servo": {"baudrate": 57600}}, "servo.baudrate: unknown option (known: backend, dynamixel, settle)"),
        ({"servo": {"backend": "usb"}}, "servo.backend: expected one of 'sim', 'dynamixel', got 'usb'"),
        ({"tof_lamp": {"qtpy": {"ack_timeout_s": 0}}}, "tof_lamp.qtpy.ack_timeout_s: must be positive"),
        ({"tof_lamp": {"qtpy": {"max_line_bytes": 8}}}, "tof_lamp.qtpy.max_line_bytes: must be at least 64"),
        ({"tof_lamp": {"lamp_warmup_s": -1.0}}, "tof_lamp.lamp_warmup_s: must not be negative"),
        ({"spectrometer": {"seabreeze": {"integration_time_us": 0}}},
         "spectrometer.seabreeze.integration_time_us: must be positive"),
        ({"spectrometer": {"seabreeze": {"integration_time_us": 1.5}}},
         "spectrometer.seabreeze.integration_time_us: expected an integer"),
        ({"arm": {"backend": "ur"}}, "arm.ur.host: required with backend 'ur'"),
        ({"arm": {"backend": "ur", "ur": {"host": "h", "speed_m_s": 9.0}}},
         "arm.ur.speed_m_s: expected 0 < value <= 3.0"),
        ({"arm": {"ur": {"tcp_offset": [0, 0, 1]}}}, "arm.ur.tcp_offset: expected 6 values"),
        ({"arm": {"ur": {"poll_s": 0.0}}}, "arm.ur.poll_s: must be positive"),
        ({"arm": {"ur": "192.168.1.10"}}, "arm.ur: expected a table"),
    ],
)
def test_errors_name_the_full_key_path(doc, message):
    # Every setting is checked at load, whichever backend is chosen (these are mostly "sim" rigs).
    with pytest.raises(ConfigError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        RigConfig.from_mapping(doc)


def test_a_missing_host_is_refused_only_with_backend_ur(tmp_path):
    assert RigConfig.from_mapping({"arm": {"ur": {"speed_m_s": 0.1}}}).arm.ur.host == ""
    with pytest.raises(ConfigError, match="^ur.host: required"):
        ArmSection(ArmBackend.UR)
    path = tmp_path / "rig.toml"
    path.write_text('[arm]\nbackend = "ur"\n')
    with pytest.raises(ConfigError, match=f"^{path}: arm.ur.host: required with backend 'ur'"):
        load_rig(path)


# --- round trip -------------------------------------------------------------------------------------------------


def test_a_rig_round_trips_through_its_mapping_and_toml(tmp_path):
    changed = RigConfig.from_mapping({
        "servo": {"backend": "dynamixel", "dynamixel": {"port": "/dev/prospect-servos", "ids": [6, 5, 4, 3, 2, 1],
                                                        "retries": 0, "latency_ms": 1.0},
                  "settle": {"poll_s": 0.0, "tolerance_ticks": 5}},
        "tof_lamp": {"backend": "qtpy", "qtpy": {"timeout_s": 0.3}, "lamp_warmup_s": 0.0},
        "spectrometer": {"seabreeze": {"serial_number": "USB2+F07777", "correct_nonlinearity": True}},
        "arm": {"backend": "ur", "ur": {"host": "192.0.2.10", "tcp_offset": [0, 0, 0.05, 0, 0, 0]}},
        "stewart": {"servos": {"tick_min": [1100] * 6, "tick_max": [3000] * 6}},
    })
    for rig in (RigConfig(), load_rig(EXAMPLE), changed):
        _same(RigConfig.from_mapping(rig.to_mapping()), rig)
        path = tmp_path / "resolved.toml"
        path.write_text(tomli_w.dumps(rig.to_mapping()))
        _same(load_rig(path), rig)
    assert changed.servo.dynamixel.ids == (6, 5, 4, 3, 2, 1) and changed.arm.ur.tcp_offset == (0, 0, 0.05, 0, 0, 0)


# --- open_backend -----------------------------------------------------------------------------------------------


@pytest.fixture
def sdk_stubs(monkeypatch):
    """seabreeze and ur_rtde as the drivers import them, backed by the stubs of the driver tests."""
    package, module = types.ModuleType("seabreeze"), types.ModuleType("seabreeze.spectrometers")
    module.Spectrometer, module.SeaBreezeError = StubDevice, StubSeaBreezeError
    package.spectrometers = module
    monkeypatch.setitem(sys.modules, "seabreeze", package)
    monkeypatch.setitem(sys.modules, "seabreeze.spectrometers", module)
    receive = StubReceive()
    control = StubControl(receive)
    hosts = []
    for name, attr, stub in (("rtde_control", "RTDEControlInterface", control),
                             ("rtde_receive", "RTDEReceiveInterface", receive)):
        rtde = types.ModuleType(name)
        setattr(rtde, attr, lambda host, stub=stub: hosts.append(host) or stub)
        monkeypatch.setitem(sys.modules, name, rtde)
    return control, hosts


def test_open_backend_hands_each_driver_its_config(tmp_path, sdk_stubs):
    control, hosts = sdk_stubs
    cloud = tmp_path / "cloud.npz"
    np.savez(cloud, points=np.random.default_rng(0).uniform(size=(10, 3)))
    with ServoChainEmulator() as servos, QtPyBoardEmulator() as board:
        rig = RigConfig.from_mapping({
            "servo": {"backend": "dynamixel", "dynamixel": {"port": servos.port, "latency_ms": 12.0,
                                                            "profile_velocity": 66}},
            "tof_lamp": {"backend": "qtpy", "qtpy": {"port": board.port, "ack_timeout_s": 0.5}},
            "spectrometer": {"backend": "seabreeze", "seabreeze": {"serial_number": "USB2+F07777",
                                                                   "integration_time_us": 20_000}},
            "arm": {"backend": "ur", "ur": {"host": "192.0.2.10", "tcp_offset": [0, 0, 0.05, 0, 0, 0]}},
            "camera": {"backend": "file", "to_base": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
                       "file": {"path": str(cloud)}},
            "stewart": {"servos": {"tick_min": [1100] * 6, "tick_max": [3000] * 6}},
        })
        for device in DEVICES:
            with open_backend(rig, device, seed=0) as backend:
                assert backend.sim is None
                assert backend.device.config is getattr(rig.section(device), DRIVER_CONFIG[device])
                if device == "servo":  # the window is [stewart.servos], written as the position limits
                    assert [servos.register(i, Reg.MIN_POSITION_LIMIT) for i in range(1, 7)] == [1100] * 6
                    assert [servos.register(i, Reg.MAX_POSITION_LIMIT) for i in range(1, 7)] == [3000] * 6
                    assert [servos.register(i, Reg.PROFILE_VELOCITY) for i in range(1, 7)] == [66] * 6
        assert StubDevice.opened[-1].requested == "USB2+F07777" and StubDevice.opened[-1].settings == [20_000]
        assert hosts == ["192.0.2.10", "192.0.2.10"] and control.calls[0] == ("setTcp", [0.0, 0.0, 0.05, 0, 0, 0])


def test_every_hardware_backend_opens_its_driver(tmp_path, monkeypatch):
    for module in ("seabreeze", "seabreeze.spectrometers", "rtde_control", "rtde_receive", "pyk4a", "pyrealsense2"):
        monkeypatch.setitem(sys.modules, module, None)  # no SDK: the driver says which extra to install
    for device, section in DEVICES.items():
        backend_type = type(section().backend)
        for backend in backend_type:
            table = {"backend": backend.value, "dynamixel": {"port": str(tmp_path / "none")},
                     "qtpy": {"port": str(tmp_path / "none")}, "ur": {"host": "192.0.2.10"},
                     "file": {"path": str(tmp_path / "none.ply")},
                     "to_base": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
            fields = {f.name for f in dataclasses.fields(section)}
            rig = RigConfig.from_mapping({device: {k: v for k, v in table.items() if k in fields}})
            if backend.value == "sim":
                with open_backend(rig, device, seed=0) as opened:
                    assert opened.sim is not None
                continue
            expected = SpectrometerNotSupportedError if backend.value == "ibsen_pebble" else ProspectError
            with pytest.raises(expected):
                open_backend(rig, device, seed=0)


def test_loading_a_rig_imports_no_vendor_sdk():
    code = (
        "import sys\n"
        "from prospect_flow.rig import load_rig\n"
        f"load_rig({str(EXAMPLE)!r})\n"
        "print(sorted(m for m in ('dynamixel_sdk', 'seabreeze', 'rtde_control', 'rtde_receive') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stderr
