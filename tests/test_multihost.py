"""A scan across three hosts: network namespaces with veth links made by this test, a Zenoh router
on the first, nodes spread over all three; the 4D cloud equals the single-host scan's."""

import os
import shutil
import subprocess
import sys
import uuid

import pytest

from prospect_flow import topics
from prospect_flow.launch import run_scan
from prospect_flow.recording import RecordingReader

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


def test_scan_over_three_hosts_equals_the_single_host_scan(hosts, tmp_path):
    h1, h2, h3 = hosts
    router = subprocess.Popen(["ip", "netns", "exec", h1, sys.executable, "-m", "prospect_flow.cli", "router",
                               "--listen", "tcp/10.251.1.1:7447", "--listen", "tcp/10.251.2.1:7447"],
                              stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        for line in router.stderr:
            if "router up" in line:
                break
        scan = subprocess.run(
            ["ip", "netns", "exec", h2, sys.executable, "-m", "prospect_flow.cli", "scan", "--scene", "checker",
             "--voxel", "0.06", "--camera-scale", "0.25", "--out", str(tmp_path / "multi"),
             "--connect", "tcp/10.251.1.1:7447",
             "--launch-prefix", f"sim=ip netns exec {h3}", "--launch-prefix", f"annotator=ip netns exec {h3}"],
            capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
        )
        assert scan.returncode == 0, scan.stderr[-3000:]
    finally:
        router.terminate()
        router.wait(timeout=20)
    # the sim and annotator (h3) reached the sequencer and recorder (h2) only through the router (h1)
    single = run_scan(tmp_path / "single", scene="checker", voxel_m=0.06, camera_scale=0.25, in_process=True,
                      view=False, log=lambda s: None)

    def clouds(path):
        with RecordingReader(path) as r:
            return [m.envelope.payload for m in r.messages([topics.SPECTRAL_CLOUD.key])]

    multi = clouds(tmp_path / "multi" / "scan.mcap")
    assert len(multi) == 1 and multi == clouds(single.recording)
