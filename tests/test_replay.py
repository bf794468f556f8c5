"""Replay: reprocessing reproduces live-derived topics, is byte-deterministic, and names divergences;
publishing a recording to a live recorder loses nothing; a SIGKILLed recorder loses under a second."""

import signal
import threading
import time

import pytest
from conftest import ROOT, prospect, spawn, wait_for_line

from prospect_flow import topics
from prospect_flow.apps.demo import run_demo
from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.errors import ConfigError
from prospect_flow.messages import pb
from prospect_flow.runtime.bus.zenoh_bus import ZenohBus
from prospect_flow.runtime.recording import RecordingReader, info
from prospect_flow.runtime.replay import verify
from prospect_flow.runtime.supervisor import sync

COMMITTED = ROOT / "recordings" / "demo.mcap"


def test_live_multiprocess_demo_is_reproduced_by_replay(demo_recording, tmp_path):
    res = info(demo_recording)
    counts = {t.topic: t.count for t in res.topics}
    assert counts[topics.SPECTRUM_CALIBRATED.key] == 12 and counts[topics.SPECTRUM_REFERENCE.key] == 2
    assert counts[topics.SPECTRUM_RAW.key] == 32
    assert counts["prospect/health/recorder"] >= 1  # the recorder's own health is recorded too
    out = prospect("replay", str(demo_recording), "--nodes", "calibrator", "--out", str(tmp_path / "re.mcap"),
                   "--verify", check=True)
    assert "14 derived messages identical" in out.stdout


@pytest.mark.parametrize("nodes", [["calibrator"], ["demo_spectrometer", "calibrator"]])
def test_two_replays_are_byte_identical_and_match_the_recording(nodes, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    ra = reprocess_recording(COMMITTED, a, nodes).result  # the nodes rebuilt from the recording's document
    reprocess_recording(COMMITTED, b, nodes)
    assert a.read_bytes() == b.read_bytes()
    divergence, compared = verify(COMMITTED, a, ra.derived_patterns())
    assert divergence is None
    assert sum(compared.values()) == sum(ra.derived.values()) > 0
    if "demo_spectrometer" in nodes:  # the seeded source reproduces every noisy count
        assert compared[topics.SPECTRUM_RAW.key] == ra.replaced[topics.SPECTRUM_RAW.key] > 0


def test_verify_names_the_first_divergent_message(tmp_path):
    out = tmp_path / "changed.mcap"
    proc = prospect("replay", str(COMMITTED), "--nodes", "calibrator", "--set", "calibrator.captures=5",
                    "--out", str(out), "--verify")
    assert proc.returncode == 3
    assert "first divergent message: prospect/spectrometer/reference[0]" in proc.stderr
    proc = prospect("replay", str(COMMITTED), "--nodes", "demo_spectrometer", "--seed", "99",
                    "--out", str(tmp_path / "s.mcap"), "--verify")
    assert proc.returncode == 3 and "prospect/spectrometer/raw[0]" in proc.stderr


def test_replay_rejects_wrong_params_and_unknown_nodes(tmp_path):
    with pytest.raises(ConfigError, match="calibrator.nope: unknown option"):
        reprocess_recording(COMMITTED, tmp_path / "x.mcap", ["calibrator"], overrides={"calibrator": {"nope": "1"}})
    with pytest.raises(ConfigError, match="calibrator.captures: expected an integer"):
        reprocess_recording(COMMITTED, tmp_path / "x.mcap", ["calibrator"],
                            overrides={"calibrator": {"captures": "ten"}})
    out = prospect("replay", str(COMMITTED), "--nodes", "teleporter", "--out", str(tmp_path / "x.mcap"))
    assert out.returncode == 2 and "--nodes teleporter: not in the recording's scan" in out.stderr


def test_inprocess_demo_round_trip(tmp_path):
    res = run_demo(tmp_path, samples=6, in_process=True, log=lambda s: None)
    assert res.deterministic and res.verified == 8
    assert res.counts[topics.SPECTRUM_CALIBRATED.key] == 6


def test_record_and_replay_find_each_other_without_flags(zenoh_port, tmp_path):
    out = tmp_path / "rerecorded.mcap"
    rec = spawn("record", str(out))
    try:
        wait_for_line(rec, "recording prospect/**")
        play = prospect("replay", str(COMMITTED), "--max-speed", check=True, timeout=60)
        assert "published" in play.stdout
    finally:
        rec.send_signal(signal.SIGINT)
        assert rec.wait(timeout=30) == 0
    original = {t.topic: t.count for t in info(COMMITTED).topics}
    again = {t.topic: t.count for t in info(out).topics}
    original.pop(topics.HEALTH.key_for("recorder"))  # the new recorder adds its own
    for topic, n in original.items():
        assert again.get(topic) == n, topic  # --max-speed lost nothing
    # the recorded payloads come back unchanged, in order
    with RecordingReader(COMMITTED) as a, RecordingReader(out) as b:
        pa = [m.envelope.payload for m in a.messages([topics.SPECTRUM_RAW.key])]
        pb_ = [m.envelope.payload for m in b.messages([topics.SPECTRUM_RAW.key])]
    assert pa == pb_


def test_sigkilled_recorder_loses_under_one_second(zenoh_port, tmp_path):
    path = tmp_path / "killed.mcap"
    rate_hz = 400
    rec = spawn("record", str(path))
    wait_for_line(rec, "recording prospect/**")
    sent = 0
    with ZenohBus() as bus:
        bus.wait_alive(topics.liveliness_key("recorder", "recorder"), timeout_s=20)
        start = time.monotonic()
        while sync(bus).topic_counts.get(topics.SPECTRUM_RAW.key, 0) == 0 or time.monotonic() - start < 2.0:
            for _ in range(rate_hz // 20):
                sent += 1
                m = pb.RawSpectrum(counts=[float(sent)] * 256)
                m.header.stamp_ns = sent
                bus.publish(topics.SPECTRUM_RAW.key, m)
            threading.Event().wait(1 / 20)  # pace the publisher at rate_hz
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    recovered = tmp_path / "recovered.mcap"
    out = prospect("recover", str(path), str(recovered), check=True)
    with RecordingReader(recovered) as r:
        seqs = [m.envelope.sequence for m in r.messages([topics.SPECTRUM_RAW.key])]
    lost = sent - len(seqs)
    assert seqs == list(range(1, len(seqs) + 1))
    assert 0 <= lost < rate_hz, f"lost {lost} of {sent} samples ({lost / rate_hz:.2f} s)"
    assert "recovered" in out.stdout


def test_calibrator_reports_a_saturated_sample_as_a_node_error_and_carries_on(tmp_path):
    src = tmp_path / "saturated.mcap"
    from prospect_flow.runtime.recording import McapWriter

    with RecordingReader(COMMITTED) as r, McapWriter(src, metadata=r.metadata()) as w:
        n_samples = 0
        for rec in r.messages():
            env = rec.envelope
            if env.topic == topics.SPECTRUM_RAW.key:
                m = pb.RawSpectrum.FromString(env.payload)
                if m.kind == pb.SPECTRUM_SAMPLE:
                    n_samples += 1
                    if n_samples == 3:
                        m.counts[40] = m.max_count
                        env = env._replace(payload=m.SerializeToString())
            w.write(env, rec.log_time_ns)
    result = reprocess_recording(src, tmp_path / "out.mcap", ["calibrator"]).result
    assert result.derived[topics.SPECTRUM_CALIBRATED.key] == n_samples - 1
    errors = topics.NODE_ERROR.key_for("calibrator")
    assert result.derived[errors] == 1
    with RecordingReader(tmp_path / "out.mcap") as r:
        (error,) = [pb.NodeError.FromString(m.envelope.payload) for m in r.messages([errors])]
    assert error.code == pb.ERROR_CALIBRATION_FAILED and "saturated" in error.detail and error.node == "calibrator"


def test_barrier_returns_for_a_recorder_that_started_late(zenoh_port, tmp_path):
    with ZenohBus() as bus:
        for i in range(100):  # nobody records these
            bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=i))
        rec = spawn("record", str(tmp_path / "late.mcap"))
        try:
            wait_for_line(rec, "recording prospect/**")
            bus.wait_alive(topics.liveliness_key("recorder", "recorder"), timeout_s=20)
            while not bus.has_subscribers(topics.TOF_RANGES.key, "prospect.ToFRanges"):
                threading.Event().wait(0.01)
            for i in range(50):
                bus.publish(topics.TOF_RANGES.key, pb.ToFRanges(sequence=i))
            (health,) = bus.barrier(timeout_s=20)  # does not wait forever for the 100 it never saw
            assert health.topic_counts[topics.TOF_RANGES.key] == 50
        finally:
            rec.send_signal(signal.SIGINT)
            rec.wait(timeout=20)
