"""The scan document: one file, one checker, stored in every recording, enough to reprocess it."""

import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from prospect_flow import topics
from prospect_flow.apps.check import check
from prospect_flow.apps.scan import run_scan, scan_document
from prospect_flow.errors import ConfigError, RecordingError
from prospect_flow.kinematics.stewart import StewartGeometry, inverse_kinematics
from prospect_flow.messages import pb
from prospect_flow.messages.geometry import from_pose
from prospect_flow.rig.document import (
    METADATA_NAME,
    ScanDocument,
    default_document,
    document_from_recording,
    load_document,
)
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.runtime.recording.reader import RecordingReader


def test_the_default_document_resolves_to_a_fixed_point():
    doc = default_document().resolved()
    text = doc.to_toml()
    again = ScanDocument.from_toml(text)
    assert again.to_toml() == text
    assert doc.names() == ("sim", "kinematics", "planner", "calibrator", "annotator", "sequencer")
    assert doc.rig.sim.scene == "boulder" and doc.scan.id == "boulder-arm-assisted-0"
    parsed = tomllib.loads(text)
    assert parsed["nodes"]["planner"]["voxel_m"] == 0.05  # every key written, defaults filled in
    assert parsed["stewart"]["rod_length_m"] == pytest.approx(0.100)
    assert "seed" not in parsed["sim"]  # one seed: the scan's


@pytest.mark.parametrize(
    ("toml", "path"),
    [
        ("[nodes.planner]\nvoxel = 0.05\n", "nodes.planner.voxel"),
        ("[nodes.planner]\nvoxel_m = 'big'\n", "nodes.planner.voxel_m"),
        ("[nodes.teleporter]\n", "teleporter"),
        ("[scan]\nseed = 1.5\n", "scan.seed"),
        ("[sim]\nscene = 'boulder'\nseed = 3\n", "sim.seed"),
        ("[sim.camera]\nwidht = 3\n", "sim.camera.widht"),
        ("[servo]\nbaudrate = 'fast'\n", "servo.baudrate"),
        ("[stewart]\nrod_length_m = 'long'\n", "stewart.rod_length_m"),
        ("[lamps]\non = true\n", "lamps"),
        ("[nodes.kinematics]\nrig = 'rig.toml'\n", "nodes.kinematics.rig"),
        ("[nodes.sim]\nhost = 3\n", "nodes.sim.host"),
    ],
)
def test_every_unknown_key_or_wrong_type_names_its_path(toml, path):
    with pytest.raises(ConfigError) as e:
        ScanDocument.from_toml(toml, source="scan.toml")
    message = str(e.value)
    assert message.startswith("scan.toml: ") and path in message and "\n" not in message


def test_overrides_are_checked_like_the_file():
    doc = default_document()
    changed = doc.with_overrides({"annotator": {"epsilon_m": "0.004"}, "planner": {"mode": "three-axis"}})
    assert changed.node("annotator").params.epsilon_m == 0.004
    assert changed.node("planner").params.mode == "three-axis"
    with pytest.raises(ConfigError, match="nodes.annotator.epsilon"):
        doc.with_overrides({"annotator": {"epsilon": "0.004"}})
    with pytest.raises(ConfigError, match="nodes.annotator.epsilon_m: expected a finite number"):
        doc.with_overrides({"annotator": {"epsilon_m": "deep"}})


def test_a_rig_file_alone_is_a_scan_document(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("[stewart]\nrod_length_m = 0.105\n[sim]\nscene = 'slab'\n")
    doc = load_document(rig)
    assert doc.rig.stewart.rod_length == 0.105 and doc.rig.sim.scene == "slab"
    assert "sequencer" in doc.names()


def test_print_config_is_the_resolved_document(tmp_path):
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "scan", "--print-config", "--scene", "checker",
                          "--voxel", "0.07", "--seed", "4"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    doc = ScanDocument.from_toml(out.stdout)
    assert doc.rig.sim.scene == "checker" and doc.seed == 4 and doc.node("planner").params.voxel_m == 0.07
    assert doc.scan.id == "checker-arm-assisted-4"
    bad = tmp_path / "bad.toml"
    bad.write_text("[nodes.planner]\nvoxel = 1\n")
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "scan", "--config", str(bad), "--print-config"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [f"prospect: error: {bad}: nodes.planner.voxel: unknown option "
                                               f"(known: clearance_m, cloud_voxel_m, crop_min_z_m, mode, "
                                               f"occupancy_behind_m, occupancy_resolution_m, order, scan_distance_m, "
                                               "standoff_m, voxel_m)"]


def test_nodes_that_need_the_document_refuse_to_start_without_it():
    from prospect_flow.runtime.node import NodeHost, load_node

    with pytest.raises(ConfigError, match="needs the scan document"):
        NodeHost(load_node("kinematics"), InProcessBus())


def test_a_recording_without_a_document_is_refused_by_name():
    with pytest.raises(RecordingError, match="holds no scan document"):
        document_from_recording({}, source="old.mcap")
    with pytest.raises(RecordingError, match="format '7'"):
        document_from_recording({METADATA_NAME: {"format": "7", "document": ""}}, source="new.mcap")


@pytest.fixture(scope="module")
def long_rods(tmp_path_factory):
    """A scan with 105 mm rods instead of the published 100 mm, recorded in-process."""
    out = tmp_path_factory.mktemp("long-rods")
    custom = ScanDocument.from_toml("[stewart]\nrod_length_m = 0.105\n[sim]\nscene = 'checker'\n"
                                    "[sim.camera]\nscale = 0.25\n[nodes.sim]\n[nodes.kinematics]\n"
                                    "[nodes.planner]\nvoxel_m = 0.06\n[nodes.calibrator]\n[nodes.annotator]\n"
                                    "[nodes.sequencer]\nmax_viewpoints = 4\n[scan]\nid = 'long-rods'\n")
    res = run_scan(out, document=custom, in_process=True, view=False, log=lambda s: None)
    assert res.finished and res.done > 0
    return res.recording


def test_every_consumer_takes_the_geometry_from_the_document(long_rods):
    with RecordingReader(long_rods) as reader:
        doc = document_from_recording(reader.metadata(), source="long-rods")
        custom = doc.rig.stewart
        assert custom.rod_length == 0.105
        commands = [m.envelope.decode() for m in reader.messages([topics.SERVO_COMMAND.key])]
        plan = next(m.envelope.decode() for m in reader.messages([topics.PLAN.key]))
    # IK (the kinematics node): goals are the custom geometry's IK, not the published one's
    published = StewartGeometry.prospect()
    differ = 0
    for cmd in commands:
        t, r = from_pose(cmd.pose.pose)
        assert list(cmd.goal_ticks) == custom.servos.to_ticks(inverse_kinematics(t, r, custom).angles).tolist()
        published_ik = inverse_kinematics(t, r, published)
        differ += not np.array_equal(published_ik.angles, inverse_kinematics(t, r, custom).angles)
    assert commands and differ == len(commands)
    # the planner: the arm point sits the custom platform's neutral height above the tip
    vp = next(v for v in plan.viewpoints if v.feasible)
    assert vp.stewart_pose.position.z == pytest.approx(custom.neutral_height, abs=1e-9)
    assert abs(custom.neutral_height - published.neutral_height) > 0.004
    # check: uses the recording's geometry (with the published one every goal would be a violation)
    violations, looked = check(long_rods)
    assert violations == [] and looked["servo_reachable"] == len(commands)
    # the sim: its world is built from the document, with the custom platform
    bus = InProcessBus()
    host = doc.host("sim", bus)
    try:
        assert host.node.rig.geometry.rod_length == 0.105
    finally:
        host.close()


def test_a_recording_reprocesses_from_the_file_alone(long_rods, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    shutil.copy(long_rods, empty / "scan.mcap")
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "replay", "scan.mcap", "--nodes",
                          "planner,calibrator,annotator", "--out", "re.mcap", "--verify"],
                         cwd=empty, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "identical to the recording" in out.stdout
    with RecordingReader(empty / "re.mcap") as reader:
        again = document_from_recording(reader.metadata(), source="re.mcap")
    assert again.rig.stewart.rod_length == 0.105
    assert sorted(p.name for p in empty.iterdir()) == ["re.mcap", "scan.mcap"]


def test_the_cli_seed_and_set_change_a_replay_on_purpose(long_rods, tmp_path):
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "replay", str(long_rods), "--nodes", "annotator",
                          "--set", "annotator.epsilon_m=0.02", "--out", str(tmp_path / "deep.mcap"), "--verify"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 3 and "first divergent message" in out.stderr
    with RecordingReader(tmp_path / "deep.mcap") as reader:
        doc = document_from_recording(reader.metadata(), source="deep.mcap")
        assert doc.node("annotator").params.epsilon_m == 0.02
        assoc = [m.envelope.decode() for m in reader.messages([topics.ASSOCIATION.key])]
    assert assoc and all(a.depth_m > 0.02 for a in assoc)


def test_scan_document_flags_keep_a_custom_id():
    doc = scan_document(ScanDocument.from_toml("[scan]\nid = 'mine'\n"), scene="slab", seed=9)
    assert doc.scan.id == "mine" and doc.seed == 9 and doc.rig.sim.scene == "slab"
    assert pb.ScanProgress().state == pb.SCAN_UNKNOWN


OLD = __import__("pathlib").Path(__file__).parent / "data" / "demo-before-scan-document.mcap"


def test_a_recording_made_before_the_document_is_read_but_not_reprocessed(tmp_path):
    """Format 0 (no scan document, ScanEvent control messages): info and recover read it; replay
    --nodes and check refuse it with one line naming the format change."""
    from prospect_flow.runtime.recording import info

    assert info(OLD).complete and info(OLD).message_count > 0
    for args in (["replay", str(OLD), "--nodes", "calibrator", "--out", str(tmp_path / "re.mcap")],
                 ["check", str(OLD)]):
        out = subprocess.run([sys.executable, "-m", "prospect_flow", *args], capture_output=True, text=True,
                             timeout=120)
        assert out.returncode == 2, out.stderr
        (line,) = out.stderr.strip().splitlines()
        assert "holds no scan document" in line and "recorded before prospect_flow 0.2" in line
    assert not (tmp_path / "re.mcap").exists()
    out = subprocess.run([sys.executable, "-m", "prospect_flow", "recover", str(OLD), str(tmp_path / "copy.mcap")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def _with_host(doc, name, host):
    import dataclasses

    nodes = tuple(dataclasses.replace(e, host=host) if e.name == name else e for e in doc.nodes)
    return dataclasses.replace(doc, nodes=nodes)


def test_a_node_on_another_host_is_waited_for_with_the_command_to_start_it(tmp_path):
    import re
    import shlex
    import threading

    from prospect_flow.apps import graph
    from prospect_flow.apps.demo import demo_document

    doc = _with_host(demo_document(samples=2), "calibrator", "rig-pi")
    assert 'host = "rig-pi"' in doc.to_toml()
    assert ScanDocument.from_toml(doc.to_toml()).node("calibrator").host == "rig-pi"
    lines: list[str] = []
    said = threading.Event()
    groups: list = []

    def log(line: str) -> None:
        lines.append(line)
        if "waiting for calibrator" in line:
            said.set()

    def up() -> None:
        groups.append(graph.processes(doc, tmp_path / "demo.mcap", log=log, ready_s=60))

    starter = threading.Thread(target=up)
    starter.start()
    assert said.wait(60)
    (line,) = [s for s in lines if "waiting for calibrator" in s]
    command = re.search(r"`prospect (.*)`", line).group(1)
    assert command.startswith("node calibrator --config scan.toml --connect tcp/127.0.0.1:")
    remote = subprocess.Popen([sys.executable, "-m", "prospect_flow", *shlex.split(command)], cwd=tmp_path,
                              stdin=subprocess.DEVNULL)
    try:
        starter.join(90)
        assert groups, f"the group never came up: {lines}"
        with groups[0] as group:
            assert group.counts()[topics.NODE_INFO.key_for("calibrator")] >= 1
            assert "calibrator" not in group.names.values()  # not launched by the scan
    finally:
        remote.terminate()
        remote.wait(20)


def test_a_node_that_never_comes_is_named(tmp_path):
    from prospect_flow.apps import graph
    from prospect_flow.errors import ProspectError

    doc = _with_host(default_document().resolved(), "sim", "rig-pi")
    with pytest.raises(ProspectError, match="no NodeInfo from sim within 15 s"):
        graph.processes(doc, tmp_path / "scan.mcap", log=lambda s: None, ready_s=15)
    with RecordingReader(tmp_path / "scan.mcap") as reader:  # closed cleanly, and nothing was commanded
        recorded = set(reader.topics)
    assert topics.NODE_INFO.key_for("sequencer") in recorded
    assert not recorded & {topics.SERVO_COMMAND.key, topics.ARM_COMMAND.key, topics.LAMP_COMMAND.key,
                           topics.SCAN_COMMAND.key}


def test_the_example_scan_document_is_the_resolved_default():
    path = __import__("pathlib").Path(__file__).parent.parent / "config" / "scan.example.toml"
    example = load_document(path)
    resolved = default_document().resolved().to_toml()
    assert example.to_toml() == resolved
    body = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    assert body == [line for line in resolved.splitlines() if not line.startswith("#")], \
        "regenerate: prospect scan --print-config (keep the comment header)"


def test_a_node_process_checks_only_its_own_parameters():
    """`prospect node NAME` reads the document prospect scan checked whole: only NAME's table is
    checked (and its class imported); the others are written back as they were."""
    from prospect_flow.rig.document import UncheckedParams

    text = default_document().resolved().to_toml()
    doc = ScanDocument.from_toml(text, only=["calibrator"])
    assert isinstance(doc.node("planner").params, UncheckedParams)
    assert doc.node("calibrator").params.captures == 10
    assert doc.to_toml() == text and doc.resolved(only=["calibrator"]).to_toml() == text
    bad = text.replace("[nodes.planner]\n", "[nodes.planner]\nvoxel = 3\n")
    ScanDocument.from_toml(bad, only=["calibrator"])  # not the calibrator's table: not its process's business
    with pytest.raises(ConfigError, match="nodes.planner.voxel"):
        ScanDocument.from_toml(bad)
    code = ("import sys\nfrom prospect_flow.rig.document import ScanDocument\n"
            f"ScanDocument.from_toml({text!r}, only=['calibrator'])\n"
            "print('scipy' in sys.modules, 'prospect_flow.nodes.sequencer' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["False", "False"], out.stderr
