"""End-to-end scans: nodes over Zenoh in separate processes vs in-process, replay of every committed
scan recording, reprocessing with changed parameters, `prospect check` on good and doctored logs."""

import numpy as np
import pytest
import rerun.chunk as rc
from conftest import ROOT, prospect

from prospect_flow import topics
from prospect_flow.apps.check import check
from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.apps.scan import run_scan
from prospect_flow.messages import from_ndarray, pb
from prospect_flow.runtime.recording import McapWriter, RecordingReader
from prospect_flow.runtime.replay import verify
from prospect_flow.spectral.storage import load_mcap

SCANS = sorted((ROOT / "recordings").glob("scan-*.mcap"))
REPROCESSED = ["planner", "calibrator", "annotator"]


def _payloads(path, topic):
    with RecordingReader(path) as r:
        return [m.envelope.payload for m in r.messages([topic])]


@pytest.fixture(scope="module")
def live_checker(tmp_path_factory, zenoh_port_module):
    out = tmp_path_factory.mktemp("live")
    res = run_scan(out, scene="checker", voxel_m=0.06, camera_scale=0.25, view=True, log=lambda s: None)
    assert res.finished
    return res


@pytest.fixture(scope="module")
def zenoh_port_module():
    import os

    from conftest import free_port

    old = os.environ.get("PROSPECT_ZENOH_PORT")
    os.environ["PROSPECT_ZENOH_PORT"] = str(free_port())
    yield
    if old is None:
        os.environ.pop("PROSPECT_ZENOH_PORT", None)
    else:
        os.environ["PROSPECT_ZENOH_PORT"] = old


def test_multiprocess_scan_equals_the_in_process_scan(live_checker, tmp_path):
    assert live_checker.done > 3 and live_checker.done == live_checker.planned - live_checker.skipped
    local = run_scan(tmp_path, scene="checker", voxel_m=0.06, camera_scale=0.25, in_process=True, view=False,
                     log=lambda s: None)
    live_cloud = _payloads(live_checker.recording, topics.SPECTRAL_CLOUD.key)
    assert len(live_cloud) == 1
    assert live_cloud == _payloads(local.recording, topics.SPECTRAL_CLOUD.key)  # the identical 4D cloud
    for topic in (topics.SPECTRUM_RAW.key, topics.TOF_RANGES.key, topics.ACQUISITION.key):
        assert _payloads(live_checker.recording, topic) == _payloads(local.recording, topic), topic
    cloud = load_mcap(live_checker.recording)
    assert 0.2 < cloud.observed.mean() <= 1.0
    assert np.all(np.isnan(cloud.reflectance[~cloud.observed]))


def test_scan_view_holds_the_cloud_viewpoints_and_spectra(live_checker):
    rows = {}
    for chunk in rc.RrdReader(live_checker.view).store().stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert rows["/world/viewpoints"] == 1 and rows["/world/object"] == 1
    # the 4D cloud grows: one row per acquisition (its association and calibrated spectrum), its footprint too
    assert rows["/world/cloud4d"] == rows["/world/footprint"] == live_checker.acquisitions == live_checker.done
    assert rows["/spectra/calibrated"] == live_checker.done
    assert rows["/world/arm"] == 2 * live_checker.planned  # to the stand-off, then in along the probe axis
    assert rows["/tof/sensor_0"] > 0 and rows["/servo/1"] > 0


@pytest.mark.parametrize("recording", SCANS, ids=[p.stem for p in SCANS])
def test_replay_reproduces_every_committed_scan(recording, tmp_path):
    result = reprocess_recording(recording, tmp_path / "re.mcap", REPROCESSED).result  # from the file alone
    divergence, compared = verify(recording, tmp_path / "re.mcap", result.derived_patterns())
    assert divergence is None, str(divergence)
    assert compared[topics.SPECTRAL_CLOUD.key] == 1 and compared[topics.ASSOCIATION.key] > 3


def test_reprocessing_with_a_larger_epsilon_gives_a_new_cloud_from_the_same_samples(tmp_path):
    recording = ROOT / "recordings" / "scan-checker.mcap"
    out = tmp_path / "eps.mcap"
    proc = prospect("replay", str(recording), "--nodes", ",".join(REPROCESSED), "--set", "annotator.epsilon_m=0.02",
                    "--out", str(out), "--verify")
    assert proc.returncode == 3 and "prospect/association[0]" in proc.stderr
    before = [from_ndarray(pb.Association.FromString(p).point_indices)
              for p in _payloads(recording, topics.ASSOCIATION.key)]
    after = [from_ndarray(pb.Association.FromString(p).point_indices) for p in _payloads(out, topics.ASSOCIATION.key)]
    assert len(before) == len(after)
    assert all(set(a) <= set(b) for a, b in zip(before, after, strict=True))  # a deeper cone sees more
    assert sum(b.size for b in after) >= sum(a.size for a in before)
    assert _payloads(out, topics.SPECTRUM_RAW.key) == _payloads(recording, topics.SPECTRUM_RAW.key)


@pytest.mark.parametrize("recording", SCANS, ids=[p.stem for p in SCANS])
def test_check_passes_on_committed_scans(recording):
    violations, looked = check(recording)
    assert violations == []
    assert looked["acquisition_complete"] > 3 and looked["servo_reachable"] > 3 and looked["tof_lamps_off"] > 3


def _doctor(src, dst, topic, change):
    """Copy a recording (and its scan document), applying `change(msg) -> msg | None` to the first message
    on `topic`."""
    done = False
    with RecordingReader(src) as r, McapWriter(dst, metadata=r.metadata()) as w:
        for rec in r.messages():
            env = rec.envelope
            if env.topic == topic and not done:
                done = True
                msg = change(env.decode())
                if msg is None:
                    continue
                env = env._replace(payload=msg.SerializeToString())
            w.write(env, rec.log_time_ns)
    assert done


def _lamps_on(m):
    m.lamps_on = True
    return m


def _ticks_off(m):
    m.goal_ticks[0] += 40
    return m


def _bad_reference(m):
    m.white_id = "nowhere"
    return m


def _nan(m):
    m.reflectance[3] = float("nan")
    return m


def _sample_only(m):
    return None if m.kind == pb.SPECTRUM_SAMPLE else m


@pytest.mark.parametrize("topic, change, rule", [
    (topics.TOF_RANGES.key, _lamps_on, "tof_lamps_off"),
    (topics.SERVO_COMMAND.key, _ticks_off, "servo_reachable"),
    (topics.SPECTRUM_CALIBRATED.key, _bad_reference, "calibration_references"),
    (topics.SPECTRUM_CALIBRATED.key, _nan, "finite"),
])
def test_check_fails_on_doctored_logs(tmp_path, topic, change, rule):
    bad = tmp_path / "bad.mcap"
    _doctor(ROOT / "recordings" / "scan-checker.mcap", bad, topic, change)
    violations, _ = check(bad)
    assert [v.rule for v in violations] == [rule]
    out = prospect("check", str(bad))
    assert out.returncode == 1 and f"prospect: check: {rule}:" in out.stderr


def test_check_names_an_acquisition_without_its_raw_sample(tmp_path):
    src, bad = ROOT / "recordings" / "scan-checker.mcap", tmp_path / "bad.mcap"
    with RecordingReader(src) as r, McapWriter(bad, metadata=r.metadata()) as w:
        dropped = None
        for rec in r.messages():
            env = rec.envelope
            if env.topic == topics.SPECTRUM_RAW.key and dropped is None:
                m = env.decode()
                if m.kind == pb.SPECTRUM_SAMPLE:
                    dropped = m.header.acquisition_id
                    continue
            w.write(env, rec.log_time_ns)
    violations, _ = check(bad)
    assert [(v.rule, f"acquisition {dropped} has no raw sample" in v.detail) for v in violations] == [
        ("acquisition_complete", True)
    ]
