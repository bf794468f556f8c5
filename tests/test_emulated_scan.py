"""The default boulder scan on the hardware-in-the-loop rig (config/rig.emulated.toml): every device
node in its own process with its real driver, against emulators whose physics is one simulated
world; compared with the pure-sim scan of the same seed. It runs on the wall clock: about 100 s."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from prospect_flow import topics
from prospect_flow.apps.check import check
from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.apps.scan import run_scan
from prospect_flow.messages import pb
from prospect_flow.rig.document import load_document
from prospect_flow.runtime.recording import RecordingReader
from prospect_flow.runtime.replay import verify
from prospect_flow.spectral.sam import compare_clouds
from prospect_flow.spectral.storage import load_mcap

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "config" / "rig.emulated.toml"


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """(emulated-rig recording, wire log, pure-sim recording) of the default boulder scan, seed 0."""
    tmp = tmp_path_factory.mktemp("hil")
    text = SHIPPED.read_text().replace("/tmp/prospect-emulated", str(tmp / "dev"))
    text = text.replace("[emulator]\n", f'[emulator]\nwire_log = "{tmp / "wire.jsonl"}"\n', 1)
    config = tmp / "rig.emulated.toml"
    config.write_text(text)
    emulated = run_scan(tmp / "emulated", document=load_document(config), view=False, log=lambda s: None)
    sim = run_scan(tmp / "sim", in_process=True, view=False, log=lambda s: None)
    assert emulated.finished and sim.finished
    return emulated, tmp / "wire.jsonl", sim


def _viewpoints(path: Path) -> tuple[list[bytes], list[int]]:
    """The plan's viewpoints (headers cleared: they carry the rig's time) and the acquired indices."""
    with RecordingReader(path) as r:
        plan = [m.envelope.decode() for m in r.messages([topics.PLAN.key])][-1]
        acquired = [m.envelope.decode().header.viewpoint_index for m in r.messages([topics.ACQUISITION.key])]
    out = []
    for v in plan.viewpoints:
        v.ClearField("header")
        out.append(v.SerializeToString(deterministic=True))
    return out, acquired


def test_the_emulated_rig_scan_finishes_and_passes_check(scans):
    emulated, _, sim = scans
    assert emulated.done == emulated.planned == sim.planned and emulated.skipped == 0
    violations, looked = check(emulated.recording)
    assert violations == [] and looked["acquisition_complete"] == emulated.done
    with RecordingReader(emulated.recording) as r:
        infos = r.node_infos()
    assert {"servo", "tof_lamp", "spectrometer", "arm", "camera"} <= set(infos) and "sim" not in infos
    assert len({infos[n].pid for n in ("servo", "tof_lamp", "spectrometer", "arm", "camera")}) == 5


def test_the_goals_on_the_servo_topic_are_the_goals_on_the_wire(scans):
    emulated, wire_log, _ = scans
    with RecordingReader(emulated.recording) as r:
        commanded = [list(m.envelope.decode().goal_ticks) for m in r.messages([topics.SERVO_COMMAND.key])]
    wire = [json.loads(line) for line in wire_log.read_text().splitlines()]
    on_wire = [w["goal_ticks"] for w in wire if w["device"] == "servo"]
    assert len(commanded) >= emulated.done and on_wire == commanded
    lamps = [w["lamps"] for w in wire if w["device"] == "tof_lamp"]
    assert lamps[-1] is False and lamps.count(True) >= 1  # the board ended with the lamps off


def test_the_same_viewpoints_and_spectra_as_the_pure_sim(scans):
    emulated, _, sim = scans
    assert _viewpoints(emulated.recording) == _viewpoints(sim.recording)
    a, b = load_mcap(sim.recording), load_mcap(emulated.recording)
    assert np.array_equal(a.points, b.points)
    summary = compare_clouds(a.median_reflectance(), b.median_reflectance())
    median = float(np.nanmedian(summary.per_point))
    print(f"emulated vs pure sim: median SAM {median:.4f} rad over {summary.n_points} common points")
    assert summary.n_points > 1000 and median <= 0.02


def test_replay_of_the_emulated_recording_is_byte_exact(scans, tmp_path):
    emulated, _, _ = scans
    nodes = ["planner", "calibrator", "annotator"]
    out = tmp_path / "replayed.mcap"
    result = reprocess_recording(emulated.recording, out, nodes).result
    divergence, compared = verify(emulated.recording, out, result.derived_patterns())
    assert divergence is None
    assert compared[topics.SPECTRAL_CLOUD.key] >= 1 and compared[topics.SPECTRUM_CALIBRATED.key] >= emulated.done
    with RecordingReader(emulated.recording) as r:
        errors = [m.envelope.decode() for m in r.messages([topics.NODE_ERROR.key])]
    assert [e for e in errors if e.code == pb.ERROR_DEVICE_FAULT] == []
