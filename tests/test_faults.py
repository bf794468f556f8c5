"""Faults with real processes: a device node SIGKILLed mid-scan."""

import signal
import threading

from prospect_flow import topics
from prospect_flow.launch import ProcessGroup, scan_nodes
from prospect_flow.messages import from_ndarray, pb
from prospect_flow.recording import RecordingReader


def test_killed_device_node_ends_the_scan_cleanly_with_the_partial_cloud(tmp_path, zenoh_port):
    recording = tmp_path / "scan.mcap"
    nodes = scan_nodes(scene="checker", mode="normal", voxel_m=0.05, rig=None, scan_id="fault", camera_scale=0.25)
    done, aborted = threading.Event(), threading.Event()
    count = [0]

    def on_event(env):
        msg = env.decode()
        if msg.state == pb.SCAN_VIEWPOINT_DONE:
            count[0] += 1
            if count[0] == 3:
                done.set()
        elif msg.state == pb.SCAN_ABORTED:
            aborted.set()

    with ProcessGroup(recording, nodes, seed=0, log=lambda s: None) as group:
        group.bus.subscribe(topics.SCAN_EVENT.key, on_event)
        group.bus.publish(topics.SCAN_COMMAND.key, pb.ScanEvent(state=pb.SCAN_STARTED))
        assert done.wait(60)
        sim = group.process("sim")
        sim.send_signal(signal.SIGKILL)
        assert aborted.wait(30), "the sequencer never noticed the dead device node"
        cloud = threading.Event()
        group.bus.subscribe(topics.SPECTRAL_CLOUD.key, lambda e: cloud.set())
        assert cloud.wait(20) or group.counts().get(topics.SPECTRAL_CLOUD.key, 0)
        group.pump()
        assert group.reported == {sim}
    with RecordingReader(recording) as r:  # the recording stays valid
        events = [m.envelope.decode() for m in r.messages([topics.SCAN_EVENT.key])]
        (abort,) = [e for e in events if e.state == pb.SCAN_ABORTED]
        after = [m.envelope.decode() for m in r.messages([topics.LAMP_COMMAND.key, topics.STEWART_TARGET.key])
                 if m.envelope.stamp_ns >= abort.header.stamp_ns]
        (final,) = [m.envelope.decode() for m in r.messages([topics.SPECTRAL_CLOUD.key])]
    assert "device node running" in abort.reason
    assert any(isinstance(m, pb.LampCommand) and not m.on for m in after)  # lamps off
    assert any(isinstance(m, pb.StewartPose) for m in after)  # platform sent to its safe pose
    observed = (from_ndarray(final.observation_count) > 0).sum()
    assert observed > 0 and from_ndarray(final.acquisition_ids).size >= 3  # the partial 4D cloud is saved
