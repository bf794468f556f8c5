"""Faults with real processes: a device node SIGKILLed mid-scan."""

import signal
import threading

from prospect_flow import topics
from prospect_flow.apps import graph
from prospect_flow.apps.scan import scan_document
from prospect_flow.messages import from_ndarray, pb
from prospect_flow.rig.document import ScanDocument
from prospect_flow.runtime.recording import RecordingReader
from prospect_flow.runtime.supervisor import NodeLaunch, ProcessGroup


def _document(**sequencer) -> ScanDocument:
    """The checker scan, its sim paced at 10x real time so a node can be killed mid-scan."""
    doc = scan_document(scene="checker", mode="normal", voxel_m=0.05, camera_scale=0.25).with_scan(id="fault")
    return doc.with_overrides({"sequencer": {k: str(v) for k, v in sequencer.items()}, "sim": {"realtime": "10"}})


def _watch(bus, done_after: int):
    done, aborted, finished, resumed = (threading.Event() for _ in range(4))
    count = [0]

    def on_event(env):
        msg = env.decode()
        if msg.state == pb.SCAN_VIEWPOINT_DONE:
            count[0] += 1
            if count[0] == done_after:
                done.set()
        elif msg.state == pb.SCAN_ABORTED:
            aborted.set()
        elif msg.state == pb.SCAN_FINISHED:
            finished.set()
        elif msg.state == pb.SCAN_ACQUIRING and msg.node == "sim":  # the device node came back
            resumed.set()

    bus.subscribe(topics.SCAN_PROGRESS.key, on_event)
    return done, aborted, finished, resumed


def _kill_sim_mid_scan(group: ProcessGroup, after: int):
    """Start the scan, SIGKILL the sim once `after` viewpoints are done; returns the sim and the events."""
    events = _watch(group.bus, after)
    group.bus.publish(topics.SCAN_COMMAND.key, pb.ScanCommand(action=pb.SCAN_START, source="test_faults"))
    assert events[0].wait(60)
    sim = group.process("sim")
    sim.send_signal(signal.SIGKILL)
    sim.wait(10)
    return sim, events


def _cloud_recorded(group: ProcessGroup) -> bool:
    cloud = threading.Event()
    group.bus.subscribe(topics.SPECTRAL_CLOUD.key, lambda e: cloud.set())
    return cloud.wait(20) or bool(group.counts().get(topics.SPECTRAL_CLOUD.key, 0))


def test_killed_device_node_ends_the_scan_cleanly_with_the_partial_cloud(tmp_path, zenoh_port):
    recording = tmp_path / "scan.mcap"
    with graph.processes(_document(resume_timeout=3), recording, log=lambda s: None) as group:
        sim, (_, aborted, _, _) = _kill_sim_mid_scan(group, 3)
        assert aborted.wait(30), "the sequencer never noticed the dead device node"
        assert _cloud_recorded(group)
        group.pump()
        assert group.reported == {sim}
    with RecordingReader(recording) as r:  # the recording stays valid
        events = [m.envelope.decode() for m in r.messages([topics.SCAN_PROGRESS.key])]
        (abort,) = [e for e in events if e.state == pb.SCAN_ABORTED]
        after = [m.envelope.decode() for m in r.messages([topics.LAMP_COMMAND.key, topics.STEWART_TARGET.key])
                 if m.envelope.stamp_ns >= abort.header.stamp_ns]
        (final,) = [m.envelope.decode() for m in r.messages([topics.SPECTRAL_CLOUD.key])]
    assert abort.skip == pb.SKIP_DEVICE_LOST and abort.node == "sim"  # it did not come back
    assert "sim to come back" in abort.detail and "device node running" in abort.detail
    assert any(e.state == pb.SCAN_WAITING and e.node == "sim" and "sim stopped answering" in e.detail
               for e in events)
    assert any(isinstance(m, pb.LampCommand) and not m.on for m in after)  # lamps off
    assert any(isinstance(m, pb.StewartPose) for m in after)  # platform sent to its safe pose
    observed = (from_ndarray(final.observation_count) > 0).sum()
    assert observed > 0 and from_ndarray(final.acquisition_ids).size >= 3  # the partial 4D cloud is saved


def test_scan_resumes_when_the_device_node_comes_back(tmp_path, zenoh_port):
    import os
    import subprocess

    recording = tmp_path / "scan.mcap"
    with graph.processes(_document(resume_timeout=60), recording, log=lambda s: None) as group:
        sim, (_, aborted, finished, resumed) = _kill_sim_mid_scan(group, 2)
        launch = NodeLaunch("sim", ("--config", str(tmp_path / graph.DOCUMENT_FILE)))  # the scan's own document
        env = {**os.environ, "PROSPECT_ZENOH_PORT": str(group.port)}
        again = subprocess.Popen([*graph.CLI, *launch.cli_args()],
                                 env=env, stdin=subprocess.DEVNULL)  # `prospect node sim` restarted by hand
        try:
            assert resumed.wait(60), "the scan did not resume"
            assert finished.wait(120) and not aborted.is_set()
            assert _cloud_recorded(group)
            group.pump()
            assert group.reported == {sim}  # the killed one; the restarted one is not the group's
        finally:
            again.send_signal(signal.SIGINT)
            again.wait(20)
        assert again.returncode == 0
    with RecordingReader(recording) as r:
        acquisitions = [m.envelope.decode().header.acquisition_id for m in r.messages([topics.ACQUISITION.key])]
        plan = next(m.envelope.decode() for m in r.messages([topics.PLAN.key]))
    assert acquisitions == sorted(set(acquisitions))
    assert len(acquisitions) == sum(1 for v in plan.viewpoints if v.feasible)  # every viewpoint acquired
