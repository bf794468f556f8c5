"""Bad input never gives a traceback: damaged recordings, foreign schemas, garbage payloads."""

import random
import threading

import pytest
from conftest import ROOT, prospect
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prospect_flow import topics
from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.errors import RecordingError
from prospect_flow.messages import pb
from prospect_flow.rig.document import default_document
from prospect_flow.runtime.bus import Envelope, InProcessBus
from prospect_flow.runtime.node import load_node
from prospect_flow.runtime.recording import McapWriter, RecordingReader, info, recover
from prospect_flow.runtime.replay import play

DEMO = ROOT / "recordings" / "demo.mcap"
DEMO_BYTES = DEMO.read_bytes()


def _damage(data: bytes, seed: int, kind: str) -> bytes:
    rng = random.Random(seed)
    b = bytearray(data)
    if kind == "truncate":
        return bytes(b[: rng.randrange(len(b))])
    if kind == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    i, j = sorted(rng.sample(range(len(b)), 2))  # splice: a chunk of the file moved elsewhere
    k = rng.randrange(len(b))
    return bytes(b[:k] + b[i:j] + b[k:])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32), kind=st.sampled_from(["truncate", "flip", "splice"]))
def test_damaged_recordings_give_a_clear_error_or_a_recovery(tmp_path, seed, kind):
    bad = tmp_path / f"bad-{kind}.mcap"
    bad.write_bytes(_damage(DEMO_BYTES, seed, kind))
    try:
        res = info(bad)
        assert res.message_count <= 10_000
    except RecordingError:
        pass
    try:
        report = recover(bad, tmp_path / "out.mcap")
    except RecordingError:
        return
    assert report.messages <= 10_000
    with RecordingReader(tmp_path / "out.mcap") as r:  # whatever recover writes is itself readable
        assert sum(1 for _ in r.messages()) == report.messages


def test_foreign_schema_and_garbage_payloads_pass_through_replay(tmp_path):
    src = tmp_path / "mixed.mcap"
    with RecordingReader(DEMO) as r, McapWriter(src, metadata=r.metadata()) as w:  # keeps the scan document
        for i, rec in enumerate(r.messages()):
            w.write(rec.envelope, rec.log_time_ns)
            if i == 5:
                w.write(Envelope("acme/thing", "acme.Thing", b"\x01\x02", 1), rec.log_time_ns)
                w.write(Envelope(topics.SPECTRUM_RAW.key, "prospect.RawSpectrum", b"\xff\xff garbage", 1),
                        rec.log_time_ns)
    with RecordingReader(src) as r:
        assert r.topics["acme/thing"] == ""  # kept, recorded without a schema
    result = reprocess_recording(src, tmp_path / "re.mcap", ["calibrator"]).result
    assert result.derived[topics.SPECTRUM_CALIBRATED.key] == 12  # the garbage sample was dropped, not fatal
    with RecordingReader(tmp_path / "re.mcap") as r:
        assert r.topics["acme/thing"] == ""
    out = prospect("info", str(src), check=True)
    assert "acme/thing" in out.stdout


def test_play_filters_skips_loops_and_adds_a_clock_when_the_recording_has_none(tmp_path):
    src = tmp_path / "noclock.mcap"
    with McapWriter(src) as w:
        for i in range(20):
            m = pb.RawSpectrum()
            m.header.stamp_ns = i
            w.write(Envelope.of(topics.SPECTRUM_RAW.key, m, sequence=i + 1), log_time_ns=i * 100_000_000)
    bus = InProcessBus()
    got: list[str] = []
    stop = threading.Event()

    def on(env):
        got.append(env.topic)
        if got.count(topics.SPECTRUM_RAW.key) == 25:
            stop.set()

    bus.subscribe("prospect/**", on)

    class Pump(InProcessBus):
        pass

    def publish_env(env, _orig=bus.publish_envelope):
        _orig(env)
        bus.run_until_idle()

    bus.publish_envelope = publish_env
    res = play(src, bus, max_speed=True, start_s=1.0, loop=True, stop=stop)
    bus.run_until_idle()
    assert res.loops == 2 and res.published == 25  # 10 per pass after --start 1 s, stopped in pass 3
    assert got.count(topics.CLOCK.key) >= 20
    with pytest.raises(Exception, match="rate must be positive"):
        play(src, bus, rate=0)


def _concrete(pattern: str) -> str:
    return pattern.replace("**", "x").replace("*", "x")


NODES = ["calibrator", "kinematics", "planner", "annotator", "sequencer", "demo_spectrometer"]


@pytest.mark.parametrize("name", NODES)
def test_garbage_and_wrong_schema_on_every_input_is_counted_and_never_forwarded(name):
    cls = load_node(name)
    bus = InProcessBus()
    host = default_document().with_nodes([name]).host(name, bus)
    published = []
    bus.subscribe("prospect/**", lambda e: published.append(e.topic) if e.topic in outputs_of(cls) else None)
    for pattern in cls.inputs:
        key = _concrete(pattern)
        bus.publish_envelope(Envelope(key, topics.lookup(key).schema, b"\xff\xfe\xfd garbage \x00", 1))
        wrong = "prospect.EStop" if "estop" not in key else "prospect.Clock"
        bus.publish_envelope(Envelope(key, wrong, b"\x08\x01", 1))
    bus.run_until_idle()
    assert host.decode_errors == 2 * len(cls.inputs)
    assert host.processed == 0 and published == []


def outputs_of(cls) -> set[str]:
    return {_concrete(p) for p in cls.outputs}


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32), kind=st.sampled_from(["truncate", "flip", "splice"]))
def test_replay_and_check_on_damaged_recordings_fail_cleanly(tmp_path, seed, kind):
    from prospect_flow.apps.check import check
    from prospect_flow.errors import ProspectError

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_damage(DEMO_BYTES, seed, kind))
    try:
        reprocess_recording(bad, tmp_path / "re.mcap", ["calibrator"])
    except ProspectError:
        pass
    try:
        check(bad)
    except ProspectError:
        pass


def test_outputs_refuse_parent_traversal_and_are_never_world_writable(tmp_path):
    import os
    import stat

    out = prospect("scan", "--in-process", "--out", str(tmp_path / "a" / ".." / ".." / "escape"))
    assert out.returncode == 2 and "'..' is not allowed" in out.stderr
    assert not (tmp_path.parent / "escape").exists()
    old = os.umask(0)
    try:
        with McapWriter(tmp_path / "w.mcap"):
            pass
        recover(tmp_path / "w.mcap", tmp_path / "r.mcap")
    finally:
        os.umask(old)
    for name in ("w.mcap", "r.mcap"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert not mode & stat.S_IWOTH, oct(mode)
