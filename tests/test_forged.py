"""Forged and inconsistent samples (issue 15): a clock that jumps, a second answer to one request id,
an answer from a session that does not own the topic. Every node host refuses them and counts them
(Health.refused): the node never sees them and its clock does not move; `prospect check` names them
and skips a sample that does not decode; through the secured router a role without publish rights
never delivers them. Real Zenoh sessions (a loopback router, processes) where the behaviour is live."""

import subprocess
import sys
import textwrap
from collections import Counter

import pytest
from conftest import ROOT, free_port, prospect, spawn, wait_for_line

from prospect_flow import topics
from prospect_flow.apps.check import check
from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.apps.scan import run_scan
from prospect_flow.apps.security import DEFAULT_WRITERS, AccessPolicy, write_security_config
from prospect_flow.errors import ConfigError
from prospect_flow.messages import pb
from prospect_flow.rig.document import default_document
from prospect_flow.runtime.bus import Envelope, InProcessBus
from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
from prospect_flow.runtime.clock import NS_PER_S, ManualClock
from prospect_flow.runtime.node import Consistency, Node, NodeHost, Refusal
from prospect_flow.runtime.recording import McapWriter, RecordingReader
from prospect_flow.runtime.replay import verify

RECORDINGS = sorted((ROOT / "recordings").glob("*.mcap"))
CHECKER = ROOT / "recordings" / "scan-checker.mcap"
SIM, RESTARTED_SIM, FORGER = 0x51, 0x52, 0xF0  # session ids (an envelope's `source`)
FORGED_STAMP = 2**62
FLAT = [60_000.0] * 256  # a forged spectrum's counts


class Seen(Node):
    """Keeps what its host delivers."""

    name = "seen"
    inputs = (topics.CLOCK.key, topics.SPECTRUM_RAW.key, topics.SPECTRUM_REQUEST.key, topics.TOF_RANGES.key,
              topics.LAMP_STATE.key, topics.ARM_STATE.key, topics.SCAN_COMMAND.key)

    def __init__(self, ctx) -> None:
        super().__init__(ctx)
        self.got: list[tuple[str, object]] = []

    def on_message(self, topic, msg):
        self.got.append((topic, msg))
        return []


class SeenWithInfo(Seen):
    """A node that reads NodeInfo itself (as the sequencer does): its host learns owners from that input."""

    name = "seen_with_info"
    inputs = (*Seen.inputs, topics.NODE_INFO.key)


def _env(topic: str, msg, source: int) -> Envelope:
    return Envelope.of(topic, msg)._replace(source=source)


def _tick(stamp_ns: int) -> pb.Clock:
    return pb.Clock(stamp_ns=stamp_ns)


def _raw(request_id: int, capture_index: int = 0, *, stamp_ns: int = NS_PER_S, counts=(1.0, 2.0), scan: str = "s"):
    m = pb.RawSpectrum(request_id=request_id, capture_index=capture_index, counts=list(counts))
    m.header.stamp_ns, m.header.scan_id = stamp_ns, scan
    return m


def _info(name: str, outputs) -> pb.NodeInfo:
    return pb.NodeInfo(name=name, outputs=list(outputs))


def _delivered(host: NodeHost, topic: str) -> list:
    return [m for t, m in host.node.got if t == topic]


# -- the node host ---------------------------------------------------------------------------------

def test_a_forged_clock_jump_is_refused_the_node_never_sees_it_and_its_clock_does_not_move():
    bus, wall = InProcessBus(), ManualClock(1_000 * NS_PER_S)
    host = NodeHost(Seen, bus, wall=wall)
    s = NS_PER_S

    def tick(stamp_ns, source=SIM):
        bus.publish_envelope(_env(topics.CLOCK.key, _tick(stamp_ns), source))
        bus.run_until_idle()

    for stamp in (1 * s, 2 * s):
        tick(stamp)
    tick(FORGED_STAMP, FORGER)  # finding 1: one forged clock sample with stamp 2^62
    tick(3 * s)
    assert [m.stamp_ns for m in _delivered(host, topics.CLOCK.key)] == [1 * s, 2 * s, 3 * s]
    assert host.clock.now_ns() == 3 * s
    assert host.refusals == {Refusal.CLOCK_AHEAD: 1} and host.health(0).refused == 1
    tick(1 * s, FORGER)  # the clock topic going back (beyond 1 s): refused too
    assert host.refusals[Refusal.CLOCK_BACK] == 1 and host.clock.now_ns() == 3 * s
    bus.publish_envelope(_env(topics.TOF_RANGES.key, pb.ToFRanges(), SIM))  # other topics may carry older stamps
    bus.run_until_idle()
    assert len(_delivered(host, topics.TOF_RANGES.key)) == 1 and host.refused == 2
    wall.advance_by(600 * s)  # a wall-clock rig idle for ten minutes: its next stamp is no jump
    tick(603 * s)
    assert host.clock.now_ns() == 603 * s and host.refused == 2
    assert host.processed == len(host.node.got) == 5


def test_the_first_stamp_sets_the_clock_and_the_jump_limit_is_a_host_parameter():
    s = NS_PER_S
    bus, wall = InProcessBus(), ManualClock()
    host = NodeHost(Seen, bus, wall=wall, consistency=Consistency(max_clock_jump_s=5.0))
    epoch = 1_797_000_000 * s  # a wall-clock rig: its first stamp is the Unix time
    for stamp in (epoch, epoch + 4 * s, epoch + 10 * s):
        bus.publish_envelope(_env(topics.CLOCK.key, _tick(stamp), SIM))
    bus.run_until_idle()
    assert host.clock.now_ns() == epoch + 4 * s and host.refusals == {Refusal.CLOCK_AHEAD: 1}
    with pytest.raises(ConfigError, match="max_clock_jump_s"):
        Consistency(max_clock_jump_s=0)
    # in-process and in replay (source 0) the host cannot know how long the rig waited: no forward
    # limit there (the recording's log times let `prospect check` apply it instead)
    replayed = NodeHost(Seen, bus := InProcessBus())
    for stamp in (s, FORGED_STAMP):
        bus.publish(topics.CLOCK.key, _tick(stamp))
    bus.run_until_idle()
    assert replayed.clock.now_ns() == FORGED_STAMP and replayed.refused == 0


def test_a_second_answer_to_one_request_id_is_refused_and_the_first_wins():
    bus = InProcessBus()
    host = NodeHost(Seen, bus)
    real, forged = _raw(5), _raw(5, counts=FLAT)
    for msg, source in ((real, SIM), (forged, FORGER), (_raw(5, 1), SIM), (_raw(0), SIM), (_raw(0), SIM),
                        (_raw(5, scan="another scan"), SIM)):
        bus.publish_envelope(_env(topics.SPECTRUM_RAW.key, msg, source))
    for topic, msg in ((topics.TOF_RANGES.key, pb.ToFRanges(request_id=6)), (topics.LAMP_STATE.key,
                       pb.LampState(command_id=7)), (topics.ARM_STATE.key, pb.ArmState(command_id=8))):
        bus.publish_envelope(_env(topic, msg, SIM))
        bus.publish_envelope(_env(topic, msg, FORGER))
    request = pb.CaptureRequest(request_id=9)  # requests carry their own id: not answers
    for _ in range(2):
        bus.publish_envelope(_env(topics.SPECTRUM_REQUEST.key, request, SIM))
    bus.run_until_idle()
    raws = _delivered(host, topics.SPECTRUM_RAW.key)
    assert [(m.request_id, m.capture_index, m.header.scan_id) for m in raws] == [
        (5, 0, "s"), (5, 1, "s"), (0, 0, "s"), (0, 0, "s"), (5, 0, "another scan")]
    assert list(raws[0].counts) == [1.0, 2.0]  # the first one
    for topic in (topics.TOF_RANGES.key, topics.LAMP_STATE.key, topics.ARM_STATE.key):
        assert len(_delivered(host, topic)) == 1, topic
    assert len(_delivered(host, topics.SPECTRUM_REQUEST.key)) == 2
    assert host.refusals == {Refusal.SECOND_ANSWER: 4}
    # a requester restarted long after (its ids start again): beyond the window the id is new
    later = _raw(5, stamp_ns=NS_PER_S + int(Consistency().answer_window_s * NS_PER_S) + 1)
    bus.publish_envelope(_env(topics.SPECTRUM_RAW.key, later, SIM))
    bus.run_until_idle()
    assert len(_delivered(host, topics.SPECTRUM_RAW.key)) == 6


@pytest.mark.parametrize("node", [Seen, SeenWithInfo])
def test_an_answer_from_a_session_that_does_not_own_the_topic_is_refused(node):
    bus = InProcessBus()
    host = NodeHost(node, bus)

    def send(topic, msg, source):
        bus.publish_envelope(_env(topic, msg, source))
        bus.run_until_idle()

    send(topics.NODE_INFO.key_for("sim"), _info("sim", [topics.SPECTRUM_RAW.key, topics.CLOCK.key]), SIM)
    send(topics.SPECTRUM_RAW.key, _raw(5, counts=FLAT), FORGER)  # first, but not from the owner
    send(topics.SPECTRUM_RAW.key, _raw(5), SIM)  # the real answer still wins
    send(topics.SPECTRUM_RAW.key, _raw(6), 0)  # a foreign publisher: no attachment, no session
    send(topics.SCAN_COMMAND.key, pb.ScanCommand(action=pb.SCAN_START), FORGER)  # nobody owns it: open
    raws = _delivered(host, topics.SPECTRUM_RAW.key)
    assert [list(m.counts) for m in raws] == [[1.0, 2.0]]
    assert len(_delivered(host, topics.SCAN_COMMAND.key)) == 1
    assert host.refusals == {Refusal.NOT_OWNER: 2}
    send(topics.NODE_INFO.key_for("sim"), _info("sim", [topics.SPECTRUM_RAW.key]), RESTARTED_SIM)  # a new process
    send(topics.SPECTRUM_RAW.key, _raw(7), RESTARTED_SIM)
    assert len(_delivered(host, topics.SPECTRUM_RAW.key)) == 2
    # in-process and replayed samples carry no session: NodeInfo teaches nothing, nothing is refused
    local = NodeHost(node, bus := InProcessBus())
    bus.publish(topics.NODE_INFO.key_for("sim"), _info("sim", [topics.SPECTRUM_RAW.key]))
    bus.publish(topics.SPECTRUM_RAW.key, _raw(1))
    bus.run_until_idle()
    assert len(_delivered(local, topics.SPECTRUM_RAW.key)) == 1 and local.refused == 0


@pytest.mark.parametrize("path", RECORDINGS, ids=lambda p: p.name)
def test_nothing_in_a_committed_recording_is_refused_live_or_replayed(path):
    """Every recorded node's inputs, fed in file order to a host as if live (a session per topic's
    recorded publisher is unknown: one session; the recorder's log time as the wall clock)."""
    with RecordingReader(path) as reader:
        infos = [pb.NodeInfo.FromString(r.envelope.payload) for r in reader.messages([topics.NODE_INFO.key])]
        recorded = [(r.envelope, r.log_time_ns) for r in reader.messages()]
    nodes = {i.name: tuple(i.inputs) for i in infos}
    assert nodes
    for name, inputs in nodes.items():
        for live in (True, False):
            cls = type(f"Seen_{name}", (Seen,), {"name": name, "inputs": inputs})
            bus, wall = InProcessBus(), ManualClock()
            host = NodeHost(cls, bus, wall=wall)
            for env, log_ns in recorded:
                wall.advance_to(log_ns)
                bus.publish_envelope(env._replace(source=SIM if live else 0))
                bus.run_until_idle()
            assert host.refused == 0, (name, live, host.refusals)
            assert host.processed > 0


def _doctored(src, dst, change):
    """Copy `src` to `dst`, with `change(envelope, log_ns)` -> the records to write in its place."""
    with RecordingReader(src) as r, McapWriter(dst, metadata=r.metadata()) as w:
        for rec in r.messages():
            for env, log_ns in change(rec.envelope, rec.log_time_ns):
                w.write(env, log_ns)


def _with_forged_answers(env, log_ns):
    """After every real sample spectrum, a forged one answering the same request."""
    out = [(env, log_ns)]
    if env.topic == topics.SPECTRUM_RAW.key:
        msg = env.decode()
        if msg.kind == pb.SPECTRUM_SAMPLE:
            del msg.counts[:]
            msg.counts.extend(FLAT)
            out.append((Envelope.of(env.topic, msg), log_ns))
    return out


def test_replay_keeps_the_first_answer_so_the_forged_reflectance_never_reaches_the_4d_cloud(tmp_path):
    forged = tmp_path / "forged.mcap"
    _doctored(CHECKER, forged, _with_forged_answers)
    names = ["calibrator", "annotator"]
    out = tmp_path / "re.mcap"
    result = reprocess_recording(forged, out, names).result
    divergence, compared = verify(CHECKER, out, result.derived_patterns())
    assert divergence is None  # the same calibrated spectra, associations and 4D cloud as the clean scan
    assert compared[topics.SPECTRAL_CLOUD.key] == 1 and compared[topics.SPECTRUM_CALIBRATED.key] == 18


# -- prospect check ---------------------------------------------------------------------------------

def test_check_names_time_jumps_second_answers_and_samples_before_their_owner(tmp_path):
    state = Counter()

    def change(env, log_ns):
        out = [(env, log_ns)]
        state[env.topic] += 1
        if env.topic == topics.NODE_INFO.key_for("calibrator") and state[env.topic] == 1:  # before any NodeInfo
            early = pb.RawSpectrum(kind=pb.SPECTRUM_DARK)
            out.insert(0, (Envelope.of(topics.SPECTRUM_RAW.key, early), log_ns - 10 * NS_PER_S))
        if env.topic == topics.CLOCK.key and state[env.topic] == 40:
            out.append((Envelope.of(env.topic, _tick(FORGED_STAMP)), log_ns))  # finding 1
            out.append((Envelope.of(env.topic, _tick(env.stamp_ns - 5 * NS_PER_S)), log_ns))
        if env.topic == topics.SPECTRUM_RAW.key and env.decode().kind == pb.SPECTRUM_SAMPLE and not state["forged"]:
            state["forged"] += 1
            out.extend(_with_forged_answers(env, log_ns)[1:])  # finding 2
        if env.topic == topics.TOF_RANGES.key and state[env.topic] == 3:  # garbage on a known topic
            out.append((Envelope(env.topic, env.schema, b"\xff\xfe\xfd garbage", env.stamp_ns), log_ns))
        return out

    bad = tmp_path / "bad.mcap"
    _doctored(CHECKER, bad, change)
    report = check(bad)
    rules = Counter(v.rule for v in report.violations)
    assert rules == {"time_jump": 2, "duplicate_answer": 1, "owner": 1}, report.violations
    jumps = [v.detail for v in report.violations if v.rule == "time_jump"]
    assert "ahead of the scan's clock" in jumps[0] and "behind the latest tick" in jumps[1]
    assert [v.topic for v in report.skipped] == [topics.TOF_RANGES.key]
    assert report.looked["duplicate_answer"] > 0 and report.looked["owner"] > 0


def test_check_skips_and_reports_a_bad_sample_instead_of_failing(tmp_path):
    def garbage(env, log_ns):
        out = [(env, log_ns)]
        if env.topic == topics.SPECTRUM_CALIBRATED.key and not garbage.done:
            garbage.done = True
            out.append((Envelope(env.topic, env.schema, b"\x0a\xff\xff\xff garbage", env.stamp_ns), log_ns))
        return out

    garbage.done = False
    bad = tmp_path / "garbage.mcap"
    _doctored(CHECKER, bad, garbage)
    out = prospect("check", str(bad))  # the CLI: exit 0, the skipped sample said on stderr
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok: 0 violation(s)")
    assert "skipped 1 sample(s)" in out.stderr and topics.SPECTRUM_CALIBRATED.key in out.stderr


# -- live: a forger on the bus during a real scan ------------------------------------------------------

FORGER_SCRIPT = textwrap.dedent("""
    import sys, threading
    from prospect_flow import topics
    from prospect_flow.messages import pb
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    done, forged = threading.Event(), {"clock": 0, "raw": 0}
    with ZenohBus(ZenohConfig(mode="client", connect=(sys.argv[1],))) as bus:
        def on_progress(env):
            msg = pb.ScanProgress.FromString(env.payload)
            if msg.state == pb.SCAN_VIEWPOINT_DONE and not forged["clock"]:
                forged["clock"] += 1
                bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=2**62))
            elif msg.state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED):
                done.set()

        def on_request(env):  # answer every sample capture request, racing the real spectrometer
            req = pb.CaptureRequest.FromString(env.payload)
            if req.kind == pb.SPECTRUM_SAMPLE:
                raw = pb.RawSpectrum(kind=req.kind, request_id=req.request_id, max_count=65535.0,
                                     integration_time_us=req.integration_time_us, counts=[60000.0] * 256,
                                     wavelengths_nm=[500.0 + 600.0 * i / 255 for i in range(256)])
                raw.header.CopyFrom(req.header)
                bus.publish(topics.SPECTRUM_RAW.key, raw)
                forged["raw"] += 1

        bus.subscribe(topics.SCAN_PROGRESS.key, on_progress)
        bus.subscribe(topics.SPECTRUM_REQUEST.key, on_request)
        print("forger up", flush=True)
        done.wait(120)
        print("forged", forged["clock"], forged["raw"], flush=True)
""")


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = spawn("router", "--listen", endpoint)
    wait_for_line(proc, "zenoh router up")
    yield endpoint
    proc.terminate()
    proc.wait(timeout=20)


def _is_forged(env) -> bool:
    return env.topic == topics.SPECTRUM_RAW.key and list(env.decode().counts) == FLAT


def test_a_forger_on_the_bus_during_a_live_scan_changes_nothing(router, tmp_path):
    forger = subprocess.Popen([sys.executable, "-c", FORGER_SCRIPT, router], stdout=subprocess.PIPE, text=True,
                              stdin=subprocess.DEVNULL)
    try:
        assert forger.stdout.readline().strip() == "forger up"
        doc = default_document().with_overrides({"sequencer": {"max_viewpoints": "5"}})
        res = run_scan(tmp_path / "scan", document=doc, scene="checker", voxel_m=0.06, camera_scale=0.25,
                       view=False, log=lambda s: None, connect=router)
        clocks, raws = map(int, forger.communicate(timeout=60)[0].split()[-2:])
    finally:
        forger.kill()
    assert (clocks, raws) == (1, 5)
    assert res.finished and res.done == 5 and res.skipped == 0  # finding 1: no viewpoint skipped
    refused: Counter[str] = Counter()
    with RecordingReader(res.recording) as r:
        recorded = [rec.envelope for rec in r.messages()]
        meta = r.metadata()
    for env in recorded:
        if topics.intersects(topics.HEALTH.key, env.topic):
            h = pb.Health.FromString(env.payload)
            refused[h.source] = max(refused[h.source], h.refused)
    late = [e.topic for e in recorded if e.stamp_ns >= 2**61]
    assert late == [topics.CLOCK.key]  # only the forged sample itself: nothing was stamped after it
    assert sum(_is_forged(e) for e in recorded) == 5
    # counted on the health topic (each node's last heartbeat, on its way out, carries its final counts)
    assert refused["sequencer"] >= 1 and refused["calibrator"] == 5
    counts = Counter(e.topic for e in recorded)
    assert counts[topics.SPECTRUM_CALIBRATED.key] == counts[topics.ACQUISITION.key] == 5  # finding 2: one each
    # the calibrated spectra and the 4D cloud are what the real spectra alone give
    clean = tmp_path / "clean.mcap"
    with McapWriter(clean, metadata=meta) as w:
        for i, env in enumerate(recorded):
            if not _is_forged(env):
                w.write(env, i)
    replayed = reprocess_recording(clean, tmp_path / "re.mcap", ["calibrator", "annotator"]).result
    divergence, compared = verify(res.recording, tmp_path / "re.mcap", replayed.derived_patterns())
    assert divergence is None and compared[topics.SPECTRAL_CLOUD.key] == 1
    rules = Counter(v.rule for v in check(res.recording).violations)  # the log shows the attack
    assert rules == {"time_jump": 1, "duplicate_answer": 5}


# -- live: the secured router's access control -------------------------------------------------------

PUBLISH = textwrap.dedent("""
    import sys
    from pathlib import Path
    from prospect_flow import topics
    from prospect_flow.messages import pb
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    config, stamp, value = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    with ZenohBus(ZenohConfig(config_file=config)) as bus:
        bus.wait_alive("@prospect/alive/test/*", 1, timeout_s=20)
        bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=stamp))
        raw = pb.RawSpectrum(request_id=1, counts=[value])
        raw.header.stamp_ns = 1_000_000_000
        bus.publish(topics.SPECTRUM_RAW.key, raw)
        bus.publish(topics.TOF_RANGES.key, pb.ToFRanges(sequence=int(value)))
        bus.query("@prospect/sync/test", timeout_s=10)
""")


def test_through_the_secured_router_a_role_without_publish_rights_never_delivers_a_forged_sample(tmp_path):
    """The router drops an observer's clock and spectra before any node host sees them, whatever session
    id its attachment claims: the default `prospect security-config` names the writers of the clock and
    of every device answer (here the ToF ranges are left open, to show what an open key lets through)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    assert DEFAULT_WRITERS[topics.CLOCK.key] == ("sim",)
    assert DEFAULT_WRITERS[topics.SPECTRUM_RAW.key] == ("sim", "spectrometer")
    writers = {k: v for k, v in DEFAULT_WRITERS.items() if k != topics.TOF_RANGES.key}
    paths = write_security_config(tmp_path / "sec", listen=endpoint, policy=AccessPolicy(writers=writers))
    router = spawn("router", "--zenoh-config", str(paths["router"]))
    try:
        wait_for_line(router, "zenoh router up")
        with ZenohBus(ZenohConfig(config_file=paths["calibrator"])) as bus:
            host = NodeHost(Seen, bus, wall=ManualClock())
            # answered on the bus worker after every sample received before it: the publisher's barrier
            bus.serve("@prospect/sync/test", lambda _: b"ok")
            bus.declare_alive("@prospect/alive/test/calibrator")
            for role, stamp, value in (("sim", NS_PER_S, 1.0), ("observer", FORGED_STAMP, 666.0)):
                proc = subprocess.run([sys.executable, "-c", PUBLISH, str(paths[role]), str(stamp), str(value)],
                                      capture_output=True, text=True, timeout=60)
                assert proc.returncode == 0, proc.stderr
            assert bus.drain()
            assert [m.stamp_ns for m in _delivered(host, topics.CLOCK.key)] == [NS_PER_S]
            assert [list(m.counts) for m in _delivered(host, topics.SPECTRUM_RAW.key)] == [[1.0]]
            assert sorted(m.sequence for m in _delivered(host, topics.TOF_RANGES.key)) == [1, 666]  # open key
            assert host.refused == 0  # nothing forged reached the host
            host.close()
    finally:
        router.terminate()
        router.wait(timeout=20)
