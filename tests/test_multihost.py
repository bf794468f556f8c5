"""A scan across three hosts: network namespaces with veth links made by this test, a Zenoh router
on the first, nodes spread over all three; the 4D cloud equals the single-host scan's."""

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager

import pytest
from conftest import wait_until

from prospect_flow import topics
from prospect_flow.apps.scan import run_scan
from prospect_flow.messages import pb
from prospect_flow.runtime.recording import RecordingReader

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                reason="needs root and iproute2 to make network namespaces")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@pytest.fixture
def hosts():
    """Three namespaces h1 (router), h2, h3, each linked to h1 by a veth pair on a private /30."""
    tag = uuid.uuid4().hex[:6]
    names = [f"pf{tag}h{i}" for i in (1, 2, 3)]
    made = []
    try:
        for n in names:
            _ip("netns", "add", n)
            made.append(n)
            _ip("-n", n, "link", "set", "lo", "up")
        for i, n in enumerate(names[1:], start=1):
            a, b = f"pf{tag}a{i}", f"pf{tag}b{i}"
            _ip("link", "add", a, "netns", names[0], "type", "veth", "peer", "name", b, "netns", n)
            _ip("-n", names[0], "addr", "add", f"10.251.{i}.1/30", "dev", a)
            _ip("-n", n, "addr", "add", f"10.251.{i}.2/30", "dev", b)
            _ip("-n", names[0], "link", "set", a, "up")
            _ip("-n", n, "link", "set", b, "up")
        # each host reaches the router's other address through its own link (no forwarding needed)
        _ip("-n", names[1], "route", "add", "10.251.2.0/30", "via", "10.251.1.1")
        _ip("-n", names[2], "route", "add", "10.251.1.0/30", "via", "10.251.2.1")
        yield names
    finally:
        for n in made:
            subprocess.run(["ip", "netns", "del", n], capture_output=True, timeout=30)


ROUTER = "tcp/10.251.1.1:7447"


def _in(ns: str, *args: str) -> list[str]:
    """`prospect ARGS` run on host `ns`."""
    return ["ip", "netns", "exec", ns, sys.executable, "-m", "prospect_flow", *args]


@contextmanager
def _router(h1: str, *extra: str):
    """A Zenoh router on h1, reachable from h2 and h3 on their own links."""
    router = subprocess.Popen(_in(h1, "router", "--listen", ROUTER, "--listen", "tcp/10.251.2.1:7447", *extra),
                              stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        for line in router.stderr:
            if "router up" in line:
                break
        yield router
    finally:
        router.terminate()
        router.wait(timeout=20)


def _scan_under_way(h2: str, h3: str, out, *extra: str) -> subprocess.Popen:
    """A boulder scan on h2 with the sim on h3, returned once three acquisitions are recorded."""
    scan = subprocess.Popen(
        _in(h2, "scan", "--scene", "boulder", "--voxel", "0.05", "--camera-scale", "0.25", "--out", str(out),
            "--connect", ROUTER, *extra, "--launch-prefix", f"sim=ip netns exec {h3}"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    def under_way() -> bool:
        assert scan.poll() is None, scan.stderr.read()[-2000:]
        return len(_recorded_so_far(out / "scan.mcap", topics.ACQUISITION.key)) >= 3

    wait_until(under_way, timeout_s=120, what="three acquisitions", poll_s=0.1)
    return scan


def _cut_sim_host(h1: str, until, what: str) -> None:
    """Take h3's link down at the router until `until()` holds (the outage itself), then bring it back."""
    links = subprocess.run(["ip", "-n", h1, "-o", "link"], capture_output=True, text=True, check=True).stdout
    link = next(n for n in links.split("\n") if "a2@" in n).split(":")[1].strip().split("@")[0]
    _ip("-n", h1, "link", "set", link, "down")
    try:
        wait_until(until, timeout_s=60, what=what, poll_s=0.1)
    finally:
        _ip("-n", h1, "link", "set", link, "up")


def _recorded_so_far(path, topic: str) -> list:
    """The messages on `topic` of a recording still being written (read record by record, no footer
    needed; salvage.MessageRec: log_time, data)."""
    from prospect_flow.runtime.recording.salvage import ChannelRec, MessageRec, salvage

    if not path.exists():
        return []
    channel = None
    found = []
    try:
        for rec in salvage(path):
            if isinstance(rec, ChannelRec) and rec.topic == topic:
                channel = rec.id
            elif isinstance(rec, MessageRec) and rec.channel_id == channel:
                found.append(rec)
    except Exception:
        return found
    return found


def _silent_for(path, topic: str, seconds: float) -> bool:
    """Nothing on `topic` recorded for the last `seconds` of wall time (the recorder's log time)."""
    heard = _recorded_so_far(path, topic)
    return bool(heard) and time.time_ns() - heard[-1].log_time >= seconds * 1e9


def _waiting_for_sim(path) -> bool:
    """The sequencer said it waits for the sim (it saw the sim's session drop)."""
    return any(p.state == pb.SCAN_WAITING and p.node == "sim"
               for p in map(pb.ScanProgress.FromString,
                            (m.data for m in _recorded_so_far(path, topics.SCAN_PROGRESS.key))))


def _log(path):
    """Acquisition ids, scan progress, health messages and when the sim's heartbeats arrived."""
    with RecordingReader(path) as r:
        acquisitions = [m.envelope.decode().header.acquisition_id for m in r.messages([topics.ACQUISITION.key])]
        events = [m.envelope.decode() for m in r.messages([topics.SCAN_PROGRESS.key])]
        health = [m.envelope.decode() for m in r.messages([topics.HEALTH.key])]
        sim_arrivals = [m.log_time_ns for m in r.messages([topics.HEALTH.key_for("sim")])]
    return acquisitions, events, health, sim_arrivals


def test_scan_over_three_hosts_equals_the_single_host_scan(hosts, tmp_path):
    h1, h2, h3 = hosts
    with _router(h1):
        scan = subprocess.run(
            _in(h2, "scan", "--scene", "checker", "--voxel", "0.06", "--camera-scale", "0.25",
                "--out", str(tmp_path / "multi"), "--connect", ROUTER,
                "--launch-prefix", f"sim=ip netns exec {h3}", "--launch-prefix", f"annotator=ip netns exec {h3}"),
            capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
        )
        assert scan.returncode == 0, scan.stderr[-3000:]
    # the sim and annotator (h3) reached the sequencer and recorder (h2) only through the router (h1)
    single = run_scan(tmp_path / "single", scene="checker", voxel_m=0.06, camera_scale=0.25, in_process=True,
                      view=False, log=lambda s: None)

    def clouds(path):
        with RecordingReader(path) as r:
            return [m.envelope.payload for m in r.messages([topics.SPECTRAL_CLOUD.key])]

    multi = clouds(tmp_path / "multi" / "scan.mcap")
    assert len(multi) == 1 and multi == clouds(single.recording)


def test_link_loss_between_hosts_loses_and_duplicates_nothing(hosts, tmp_path):
    h1, h2, h3 = hosts
    out = tmp_path / "lossy"
    with _router(h1):
        scan = _scan_under_way(h2, h3, out)
        # the sim's host drops off the network for 3 s, within the lease
        _cut_sim_host(h1, lambda: _silent_for(out / "scan.mcap", topics.HEALTH.key_for("sim"), 3.0),
                      "3 s without the sim's heartbeats")
        stdout, stderr = scan.communicate(timeout=240)
        assert scan.returncode in (0, 3), stderr[-3000:]
    acquisitions, events, health, sim_arrivals = _log(out / "scan.mcap")
    assert acquisitions == sorted(set(acquisitions)) and len(acquisitions) > 3  # no duplicate, no reordering
    assert pb.SCAN_FINISHED in [e.state for e in events]  # the link came back and the scan went on to the end
    # the recorder heard nothing from the sim's host for the outage (its heartbeats arrived late, together)
    assert max(b - a for a, b in zip(sim_arrivals, sim_arrivals[1:], strict=False)) > 2.5e9
    # a few seconds is within TCP's and Zenoh's lease: nothing lost, nothing counted as lost
    assert all(h.gaps == 0 and h.dropped == 0 for h in health)


def test_outage_longer_than_the_lease_reconnects_and_the_scan_resumes(hosts, tmp_path):
    """The sim's host is cut off longer than Zenoh's lease (2 s here): its session drops, the
    sequencer waits for it, it reconnects by itself and the scan goes on; what was lost in the
    outage shows up as sequence gaps on the health topic."""
    h1, h2, h3 = hosts
    lease = tmp_path / "lease.json5"
    lease.write_text(json.dumps({"transport": {"link": {"tx": {"lease": 2000, "keep_alive": 4}}}}))
    out = tmp_path / "cut"
    with _router(h1, "--zenoh-config", str(lease)):
        scan = _scan_under_way(h2, h3, out, "--zenoh-config", str(lease))
        # three leases without the sim's heartbeats, and the sequencer waiting for it
        _cut_sim_host(h1, lambda: _silent_for(out / "scan.mcap", topics.HEALTH.key_for("sim"), 6.0)
                      and _waiting_for_sim(out / "scan.mcap"), "three leases of silence and the sequencer waiting")
        stdout, stderr = scan.communicate(timeout=240)
        assert scan.returncode == 0, stderr[-3000:]
    acquisitions, events, health, _ = _log(out / "scan.mcap")
    assert acquisitions == sorted(set(acquisitions))
    waited = [e for e in events if e.state == pb.SCAN_WAITING and e.node == "sim"]  # the sim stopped answering
    back = [e for e in events if e.state == pb.SCAN_ACQUIRING and e.node == "sim"]  # ... and came back
    assert waited and back and "sim stopped answering" in waited[0].detail
    assert events[-1].state == pb.SCAN_FINISHED
    # the lost samples were counted: by whichever side missed them (the sim misses the sequencer's
    # requests sent while it was cut off; the sequencer misses the sim's heartbeats, unless Zenoh
    # held them until the link came back)
    assert max(h.gaps for h in health if h.source in ("sequencer", "sim", "kinematics")) > 0


def test_a_node_marked_remote_is_waited_for_and_started_by_hand_on_its_host(hosts, tmp_path):
    """`[nodes.sim] host = "rig"`: the scan on h2 does not start the sim; it names the command, which
    the test then runs on h3 (the rig host) from the scan's own scan.toml; the scan finishes."""
    import re
    import shlex

    from prospect_flow.apps.scan import scan_document

    h1, h2, h3 = hosts
    doc = scan_document(scene="checker", voxel_m=0.06, camera_scale=0.25)
    text = doc.to_toml().replace("[nodes.sim]\n", '[nodes.sim]\nhost = "rig"\n', 1)
    config = tmp_path / "rig-scan.toml"
    config.write_text(text)
    out = tmp_path / "remote"
    with _router(h1):
        scan = subprocess.Popen(_in(h2, "scan", "--config", str(config), "--out", str(out), "--connect", ROUTER),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
        sim = None
        try:
            for line in scan.stderr:
                if "waiting for sim on rig" in line:
                    break
            else:
                pytest.fail(f"the scan never said it waits for the sim: {scan.communicate()}")
            command = re.search(r"`prospect (.*)`", line).group(1)
            assert command == f"node sim --config scan.toml --mode client --connect {ROUTER}"
            sim = subprocess.Popen(_in(h3, *shlex.split(command)), cwd=out, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            stdout, stderr = scan.communicate(timeout=300)
            assert scan.returncode == 0, stderr[-3000:]
            assert "scan finished" in stdout
        finally:
            for p in (scan, sim):
                if p is not None and p.poll() is None:
                    p.terminate()
                    p.wait(20)
    with RecordingReader(out / "scan.mcap") as r:
        infos = r.node_infos()
    assert infos["sim"].host and infos["sim"].pid != infos["sequencer"].pid


def test_the_emulated_rigs_servo_and_tof_nodes_run_on_the_rig_host(hosts, tmp_path):
    """config/rig.emulated.toml with `[nodes.servo]` and `[nodes.tof_lamp]` on host "rig": the scan on h2
    (which holds the emulated hardware) waits for both, the test starts them on h3 from the commands it
    printed, their drivers open the emulator's ports from there, and the boulder scan finishes."""
    import re
    import shlex
    from pathlib import Path

    h1, h2, h3 = hosts
    shipped = Path(__file__).resolve().parent.parent / "config" / "rig.emulated.toml"
    text = shipped.read_text().replace("/tmp/prospect-emulated", str(tmp_path / "dev"))
    text += '\n[nodes.servo]\nhost = "rig"\n\n[nodes.tof_lamp]\nhost = "rig"\n'
    for name in ("spectrometer", "arm", "camera", "kinematics", "planner", "calibrator", "annotator", "sequencer"):
        text += f"\n[nodes.{name}]\n"
    config = tmp_path / "rig.toml"
    config.write_text(text)
    out = tmp_path / "hil"
    started = []
    with _router(h1):
        scan = subprocess.Popen(_in(h2, "scan", "--config", str(config), "--out", str(out), "--connect", ROUTER),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
        try:
            waiting = {}
            for line in scan.stderr:
                if match := re.search(r"waiting for (\w+) on rig: start it there with `prospect (.*)`", line):
                    waiting[match.group(1)] = match.group(2)
                if len(waiting) == 2:
                    break
            assert set(waiting) == {"servo", "tof_lamp"}, scan.communicate()
            for command in waiting.values():
                started.append(subprocess.Popen(_in(h3, *shlex.split(command)), cwd=out, stdin=subprocess.DEVNULL,
                                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            stdout, stderr = scan.communicate(timeout=400)
            assert scan.returncode == 0, stderr[-3000:]
            assert re.search(r"scan finished: (\d+) viewpoints planned, \1 done, 0 skipped", stdout), stdout
        finally:
            for p in (scan, *started):
                if p.poll() is None:
                    p.terminate()
                    p.wait(20)
    with RecordingReader(out / "scan.mcap") as r:
        infos = r.node_infos()
    assert infos["servo"].pid != infos["sequencer"].pid and infos["tof_lamp"].host == infos["servo"].host
