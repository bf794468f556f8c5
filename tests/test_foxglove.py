"""Foxglove live: the bus through the official foxglove-sdk WebSocket server to a real WebSocket client
speaking Foxglove's protocol (advertise, subscribe, binary message data)."""

from __future__ import annotations

import json
import struct
import time

import pytest
from conftest import wait_until
from websockets.sync.client import connect

from prospect_flow import topics
from prospect_flow.errors import ConfigError
from prospect_flow.messages import codec, pb
from prospect_flow.runtime.bus.base import Envelope
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.viz.foxglove_live import BridgeConfig, FoxgloveBridge

SUBPROTOCOL = "foxglove.sdk.v1"


def _recv_json(ws, op: str, timeout_s: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(msg, str) and json.loads(msg)["op"] == op:
            return json.loads(msg)
    raise AssertionError(f"no {op} within {timeout_s} s")


def _recv_data(ws, timeout_s: float = 5.0) -> tuple[int, int, bytes]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(msg, bytes) and msg[:1] == b"\x01":  # opcode 1: message data
            sub, log_time = struct.unpack("<IQ", msg[1:13])
            return sub, log_time, msg[13:]
    raise AssertionError(f"no message data within {timeout_s} s")


def test_the_bus_reaches_a_foxglove_client_with_each_topics_schema(tmp_path):
    bus = InProcessBus()
    with FoxgloveBridge(bus, BridgeConfig(port=0)) as bridge:
        assert bridge.url.startswith("ws://127.0.0.1:")  # loopback by default
        progress = pb.ScanProgress(state=pb.SCAN_ACQUIRING, planned=7)
        progress.header.stamp_ns = 5_000
        bus.publish(topics.SCAN_PROGRESS.key, progress)
        bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=1))
        bus.run_until_idle()
        with connect(bridge.url, subprotocols=[SUBPROTOCOL]) as ws:
            assert _recv_json(ws, "serverInfo")["name"] == "prospect_flow"
            channels = {c["topic"]: c for c in _recv_json(ws, "advertise")["channels"]}
            while set(channels) != {topics.SCAN_PROGRESS.key, topics.CLOCK.key}:
                channels.update({c["topic"]: c for c in _recv_json(ws, "advertise")["channels"]})
            ch = channels[topics.SCAN_PROGRESS.key]
            assert ch["encoding"] == "protobuf" and ch["schemaName"] == "prospect.ScanProgress"
            assert ch["schemaEncoding"] == "protobuf"
            import base64

            assert base64.b64decode(ch["schema"]) == codec.schema_data("prospect.ScanProgress")
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": ch["id"]}]}))
            for _ in range(50):  # until the server has taken the subscription
                bus.publish(topics.SCAN_PROGRESS.key, progress)
                bus.run_until_idle()
                try:
                    sub, log_time, payload = _recv_data(ws, timeout_s=0.1)
                    break
                except (AssertionError, TimeoutError):
                    continue
            else:
                raise AssertionError("the subscription never delivered")
            assert sub == 3 and log_time == 5_000
            assert pb.ScanProgress.FromString(payload) == progress
        assert bridge.forwarded[topics.SCAN_PROGRESS.key] >= 2


def test_samples_that_are_not_their_topics_type_are_not_forwarded():
    bus = InProcessBus()
    with FoxgloveBridge(bus, BridgeConfig(port=0)) as bridge:
        wrong = Envelope(topics.ACQUISITION.key, "prospect.Clock", pb.Clock(stamp_ns=3).SerializeToString(), 3, 0)
        bus.publish_envelope(wrong)
        bus.run_until_idle()
        assert bridge.refused[topics.ACQUISITION.key] == 1 and not bridge.forwarded


def test_a_port_in_use_is_one_line():
    bus = InProcessBus()
    with FoxgloveBridge(bus, BridgeConfig(port=0)) as first:
        with pytest.raises(ConfigError, match=f"foxglove: cannot listen on 127.0.0.1:{first.port}"):
            FoxgloveBridge(bus, BridgeConfig(port=first.port))


def test_the_committed_layout_is_the_generated_one_and_names_bridged_topics():
    from pathlib import Path

    from prospect_flow.viz.foxglove_live import layout_json

    committed = Path(__file__).resolve().parents[1] / "config" / "foxglove-layout.json"
    assert json.loads(committed.read_text()) == json.loads(layout_json())  # scripts/make_foxglove_layout.py
    text = committed.read_text()
    for key in (topics.TOF_RANGES.key, topics.SERVO_STATE.key, topics.SPECTRUM_CALIBRATED.key,
                topics.OBJECT_CLOUD.key, topics.SCAN_PROGRESS.key):
        assert f'"{key}' in text
    fields = {"distance_m": pb.ToFRanges, "present_rad": pb.ServoState, "reflectance": pb.CalibratedSpectrum,
              "wavelengths_nm": pb.CalibratedSpectrum, "state": pb.ScanProgress}
    for field, msg in fields.items():  # the plotted paths exist in the messages
        assert field in msg.DESCRIPTOR.fields_by_name


def test_prospect_foxglove_bridges_a_live_zenoh_bus_until_stopped(zenoh_port):
    """`prospect foxglove` joins the Zenoh network (a real peer in another process), a Foxglove client
    sees a sample published on it, and Ctrl-C stops it cleanly."""
    import re
    import signal

    from conftest import spawn, wait_for_line

    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus

    proc = spawn("foxglove", "--port", "0")
    try:
        line = wait_for_line(proc, "foxglove: serving")
        url = re.search(r"(ws://127\.0\.0\.1:\d+)", line).group(1)
        with ZenohBus() as bus, connect(url, subprotocols=[SUBPROTOCOL]) as ws:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:  # until the bridge's subscription has matched ours
                bus.publish(topics.SCAN_PROGRESS.key, pb.ScanProgress(planned=9))
                try:
                    adv = _recv_json(ws, "advertise", timeout_s=0.3)
                    break
                except (AssertionError, TimeoutError):
                    continue
            else:
                raise AssertionError("the bridge advertised nothing")
            assert adv["channels"][0]["topic"] == topics.SCAN_PROGRESS.key
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0 and re.search(r"forwarded \d+ messages on 1 topics", out)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_every_message_of_a_replayed_recording_reaches_a_subscribed_client_with_its_schema_name():
    """The committed checker scan, published twice through the bridge: the first pass makes every channel
    (the client subscribes to each as it is advertised), the second must arrive whole, message for
    message, under the catalogue's schema names."""
    from collections import Counter
    from pathlib import Path

    from prospect_flow.runtime.recording.reader import RecordingReader

    path = Path(__file__).resolve().parents[1] / "recordings" / "scan-checker.mcap"
    with RecordingReader(path) as r:
        recorded = [rec.envelope for rec in r.messages()]
    bus = InProcessBus()
    with FoxgloveBridge(bus, BridgeConfig(port=0)) as bridge, \
            connect(bridge.url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        _recv_json(ws, "serverInfo")
        for env in recorded:
            bus.publish_envelope(env)
        bus.run_until_idle()
        channels: dict[int, dict] = {}
        wanted = {env.topic for env in recorded}
        deadline = time.monotonic() + 10
        while {c["topic"] for c in channels.values()} != wanted and time.monotonic() < deadline:
            for c in _recv_json(ws, "advertise")["channels"]:
                channels[c["id"]] = c
        assert {c["topic"] for c in channels.values()} == wanted
        for c in channels.values():
            assert c["schemaName"] == recorded[[e.topic for e in recorded].index(c["topic"])].schema
            assert c["encoding"] == "protobuf"
        subs = {i: c for i, c in enumerate(channels.values())}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c["id"]}
                                                                 for i, c in subs.items()]}))
        wait_until(lambda: all(bridge.subscribed(t) for t in wanted), timeout_s=10, what="the subscriptions")
        for env in recorded:
            bus.publish_envelope(env)
        bus.run_until_idle()
        got: list[tuple[str, bytes]] = []
        with pytest.raises(TimeoutError):
            while True:
                sub, _, payload = _recv_data(ws, timeout_s=3.0) if len(got) < len(recorded) else \
                    _recv_data(ws, timeout_s=0.5)
                got.append((subs[sub]["topic"], payload))
    assert Counter(t for t, _ in got) == Counter(e.topic for e in recorded)
    by_topic = {}
    for t, payload in got:
        by_topic.setdefault(t, []).append(payload)
    for topic, payloads in by_topic.items():
        assert payloads == [e.payload for e in recorded if e.topic == topic], topic
