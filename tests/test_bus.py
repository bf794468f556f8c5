"""Buses: deterministic in-process delivery, two real Zenoh peers in separate processes, bounded
queues that count drops, garbage payloads that never reach a node, loopback-only listening."""

import os
import subprocess
import sys
import textwrap
import threading

import psutil
import pytest
from conftest import free_port

from prospect_flow import topics
from prospect_flow.errors import BusError, ConfigError
from prospect_flow.messages import pb
from prospect_flow.runtime.bus import Envelope, InProcessBus
from prospect_flow.runtime.bus.dispatch import Dispatcher
from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
from prospect_flow.runtime.node import Node, NodeHost, NodeSpec


class Echo(Node):
    name = "echo"
    inputs = (topics.SPECTRUM_RAW.key,)
    outputs = (topics.SPECTRUM_CALIBRATED.key,)

    def on_message(self, topic, msg):
        out = pb.CalibratedSpectrum(reflectance=[self.ctx.rng.random()])
        out.header.CopyFrom(msg.header)
        return [(topics.SPECTRUM_CALIBRATED.key, out)]


def _raw(i: int) -> pb.RawSpectrum:
    m = pb.RawSpectrum(counts=[float(i)])
    m.header.stamp_ns = 1000 * i
    m.header.acquisition_id = i
    return m


def test_inprocess_bus_delivers_fifo_and_node_outputs_follow_inputs():
    bus = InProcessBus()
    seen = []
    bus.subscribe("prospect/**", lambda e: seen.append((e.topic, e.sequence)))
    host = NodeHost(Echo, bus, seed=7)
    for i in range(1, 4):
        bus.publish(topics.SPECTRUM_RAW.key, _raw(i))
    bus.run_until_idle()
    raw, cal = topics.SPECTRUM_RAW.key, topics.SPECTRUM_CALIBRATED.key
    assert seen == [(raw, 1), (raw, 2), (raw, 3), (cal, 1), (cal, 2), (cal, 3)]
    assert host.clock.now_ns() == 3000  # the node's clock is the latest message time


def test_node_rng_depends_on_seed_and_name_only():
    def run(seed):
        bus = InProcessBus()
        out = []
        bus.subscribe(topics.SPECTRUM_CALIBRATED.key, lambda e: out.append(e.payload))
        NodeHost(Echo, bus, seed=seed)
        bus.publish(topics.SPECTRUM_RAW.key, _raw(1))
        bus.run_until_idle()
        return out

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_garbage_and_wrong_schema_payloads_are_counted_not_delivered():
    bus = InProcessBus()
    host = NodeHost(Echo, bus)
    delivered = []
    bus.subscribe(topics.SPECTRUM_CALIBRATED.key, delivered.append)
    bus.publish_envelope(Envelope(topics.SPECTRUM_RAW.key, "prospect.RawSpectrum", b"\xff\xfe garbage", 0))
    bus.publish_envelope(Envelope(topics.SPECTRUM_RAW.key, "prospect.LampCommand", b"", 0))
    bus.publish(topics.SPECTRUM_RAW.key, _raw(5))
    bus.run_until_idle()
    assert host.decode_errors == 2
    assert host.processed == 1 and len(delivered) == 1


def test_dispatcher_counts_drops_when_a_slow_handler_overflows_it():
    gate = threading.Event()
    d = Dispatcher(capacity=5)
    handled = []
    d.submit(lambda _: gate.wait(10), None)  # blocks the worker
    accepted = sum(d.submit(handled.append, i) for i in range(20))
    gate.set()
    assert d.drain()
    assert d.received == 21
    assert d.dropped == 21 - 1 - accepted and d.dropped >= 14
    assert len(handled) == accepted
    d.close()


def test_dispatcher_survives_handler_errors_and_counts_them():
    d = Dispatcher()
    d.submit(lambda _: 1 / 0, None)
    ok = []
    d.submit(ok.append, 1)
    assert d.drain()
    assert d.handler_errors == 1 and ok == [1]
    d.close()


PUBLISHER = textwrap.dedent("""
    import sys
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    from prospect_flow.messages import pb
    from prospect_flow import topics
    port, n = int(sys.argv[1]), int(sys.argv[2])
    with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",))) as bus:
        bus.wait_alive("@prospect/alive/test/*", 1, timeout_s=20)
        for i in range(1, n + 1):
            m = pb.RawSpectrum(counts=[float(i)])
            m.header.stamp_ns = i
            bus.publish(topics.SPECTRUM_RAW.key, m)
        print("sent", n, flush=True)
        bus.query("@prospect/sync/test", timeout_s=10)
""")


def test_two_zenoh_peers_in_separate_processes_on_loopback():
    port = free_port()
    n = 2000
    got = []
    done = threading.Event()

    def on(env):
        got.append(env)
        if len(got) == n:
            done.set()

    with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
        bus.subscribe(topics.SPECTRUM_RAW.key, on)
        bus.serve("@prospect/sync/test", lambda _: b"ok")
        bus.declare_alive("@prospect/alive/test/sub")
        pub = subprocess.run([sys.executable, "-c", PUBLISHER, str(port), str(n)], capture_output=True, text=True,
                             timeout=60)
        assert pub.returncode == 0, pub.stderr
        assert done.wait(10)
    assert [e.sequence for e in got] == list(range(1, n + 1))
    assert [e.stamp_ns for e in got] == list(range(1, n + 1))
    assert {e.schema for e in got} == {"prospect.RawSpectrum"}
    assert pb.RawSpectrum.FromString(got[-1].payload).counts[0] == n


def test_default_session_listens_on_loopback_only(zenoh_port):
    with ZenohBus() as bus:
        listening = [c.laddr for c in psutil.Process(os.getpid()).net_connections("inet")
                     if c.status == psutil.CONN_LISTEN]
        assert listening, "the first peer must listen on the rendezvous port"
        assert all(addr.ip == "127.0.0.1" for addr in listening), listening
        assert any(addr.port == zenoh_port for addr in listening)
        assert bus.config.multicast is False
        assert not any(c.type == 2 for c in psutil.Process(os.getpid()).net_connections("inet")
                       if c.laddr.port == 7446), "multicast scouting socket opened"


def test_one_session_per_process_and_bad_endpoints(zenoh_port):
    with ZenohBus():
        with pytest.raises(BusError, match="one per process"):
            ZenohBus()
    with pytest.raises(ConfigError, match="PROTO/ADDRESS"):
        ZenohConfig(listen=("127.0.0.1:7447",))
    with pytest.raises(ConfigError, match="zenoh.mode"):
        ZenohConfig(mode="mesh")


class Slow(Node):
    name = "slow"
    inputs = (topics.SPECTRUM_RAW.key,)
    gate = threading.Event()

    def on_message(self, topic, msg):
        self.gate.wait(10)
        return []


def test_a_slow_node_drops_are_counted_and_published_on_its_health_topic():
    from prospect_flow.runtime.supervisor import NodeProcess

    port = free_port()
    n = 200
    health = []
    got_health = threading.Event()

    def on_health(env):
        health.append(pb.Health.FromString(env.payload))
        got_health.set()

    config = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), queue_capacity=10)
    with ZenohBus(config) as bus:
        proc = NodeProcess(NodeSpec(Slow, 0, Slow.Params()), bus)
        bus.subscribe(topics.HEALTH.key_for("slow"), on_health)

        def release(query):  # the publisher's barrier arrives after its last sample: let the node go
            Slow.gate.set()
            query.reply(query.key_expr, b"ok")

        # answered on Zenoh's thread, not the bus worker (the slow node holds that): a raw queryable
        queryable = bus.session.declare_queryable("@prospect/sync/test", release)
        bus.declare_alive("@prospect/alive/test/sub")
        pub = subprocess.run([sys.executable, "-c", PUBLISHER, str(port), str(n)], capture_output=True, text=True,
                             timeout=60)
        assert pub.returncode == 0, pub.stderr
        queryable.undeclare()
        bus.run_on_worker(proc.beat)
        assert got_health.wait(10)
        proc.close()
    h = health[-1]
    assert h.source == "slow"
    # + its own NodeInfo when it has arrived by then: every host learns who owns what from NodeInfos
    assert n <= h.received <= n + 1 and h.dropped > 0
    assert h.processed == n - h.dropped  # every sample is either handled or counted as dropped


def test_gaps_in_a_publishers_sequence_numbers_are_counted_as_lost():
    bus = InProcessBus()
    host = NodeHost(Echo, bus)
    raw = pb.RawSpectrum(counts=[1.0]).SerializeToString()
    for source, seqs in ((7, [1, 2, 5, 6]), (9, [1, 3])):  # two sessions: 2 + 1 samples missing
        for s in seqs:
            bus.publish_envelope(Envelope(topics.SPECTRUM_RAW.key, "prospect.RawSpectrum", raw, s, s, source))
    bus.run_until_idle()
    assert host.gaps == 3 and host.health(0).gaps == 3
    assert host.processed == 6
