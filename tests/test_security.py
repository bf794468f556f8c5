"""Distributed mode with authentication and access control, through a real Zenoh router."""

import json
import subprocess
import sys
import textwrap
import threading

import pytest
from conftest import free_port, spawn, wait_for_line

from prospect_flow import topics
from prospect_flow.apps.security import AccessPolicy, write_security_config
from prospect_flow.errors import ConfigError
from prospect_flow.messages import pb
from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig

PUBLISH = textwrap.dedent("""
    import sys
    from pathlib import Path
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    from prospect_flow.messages import pb
    from prospect_flow import topics
    config, command_id = Path(sys.argv[1]), int(sys.argv[2])
    with ZenohBus(ZenohConfig(config_file=config)) as bus:
        bus.wait_alive("@prospect/alive/test/*", 1, timeout_s=20)
        bus.publish(topics.SERVO_COMMAND.key, pb.ServoCommand(command_id=command_id))
        bus.publish(topics.SCAN_PROGRESS.key, pb.ScanProgress(planned=command_id))  # an open key
        bus.query("@prospect/sync/test", timeout_s=10)
""")


def _publish(config, command_id):
    return subprocess.run([sys.executable, "-c", PUBLISH, str(config), str(command_id)], capture_output=True,
                          text=True, timeout=60)


@pytest.fixture
def secured(tmp_path):
    port = free_port()
    paths = write_security_config(tmp_path / "sec", listen=f"tcp/127.0.0.1:{port}")
    router = spawn("router", "--zenoh-config", str(paths["router"]))
    wait_for_line(router, "zenoh router up")
    yield paths, port
    router.terminate()
    router.wait(timeout=20)


def test_only_the_kinematics_role_reaches_the_servo_node(secured):
    paths, _ = secured
    commands, ranges = [], []
    got_all = threading.Event()

    def on_command(env):
        commands.append(pb.ServoCommand.FromString(env.payload).command_id)

    def on_ranges(env):
        ranges.append(pb.ScanProgress.FromString(env.payload).planned)
        if len(ranges) == 2:
            got_all.set()

    with ZenohBus(ZenohConfig(config_file=paths["servo"])) as bus:  # the servo node's role
        bus.subscribe(topics.SERVO_COMMAND.key, on_command)
        bus.subscribe(topics.SCAN_PROGRESS.key, on_ranges)
        bus.serve("@prospect/sync/test", lambda _: b"ok")
        bus.declare_alive("@prospect/alive/test/servo")
        ok = _publish(paths["kinematics"], 1)
        assert ok.returncode == 0, ok.stderr
        intruder = _publish(paths["observer"], 666)  # authenticated, but not allowed to command servos
        assert intruder.returncode == 0, intruder.stderr
        assert got_all.wait(10)
        assert bus.drain()
    assert commands == [1]  # the observer's servo command was dropped by the router
    assert sorted(ranges) == [1, 666]  # its other publications pass


def test_peers_without_valid_credentials_cannot_connect(secured, tmp_path):
    paths, port = secured
    anonymous = tmp_path / "anonymous.json5"
    anonymous.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]}}))
    wrong = tmp_path / "wrong.json5"
    cfg = json.loads(paths["kinematics"].read_text())
    cfg["transport"]["auth"]["usrpwd"]["password"] = "guessed"
    wrong.write_text(json.dumps(cfg))
    for config in (anonymous, wrong):
        proc = _publish(config, 7)
        assert proc.returncode != 0
        assert "cannot open Zenoh session" in proc.stderr


def test_security_files_are_private_and_policies_are_checked(tmp_path):
    paths = write_security_config(tmp_path / "s")
    for path in paths.values():
        assert path.stat().st_mode & 0o077 == 0, path
    with pytest.raises(ConfigError, match="unknown role"):
        AccessPolicy(writers={topics.SERVO_COMMAND.key: ("nobody",)})
