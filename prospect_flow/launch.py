"""Process wiring: a node in its own process, the recorder process, and the demo launcher."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from prospect_flow import topics
from prospect_flow.bus.inprocess import InProcessBus
from prospect_flow.bus.zenoh_bus import PORT_ENV, ZenohBus, ZenohConfig
from prospect_flow.errors import ProspectError, ReplayError
from prospect_flow.messages import pb
from prospect_flow.node import NodeHost, load_node, parse_params
from prospect_flow.recording.recorder import RecordConfig, Recorder

HEARTBEAT_S = 1.0


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so every process closes its files and sessions cleanly."""
    stop = threading.Event()

    def handler(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


class NodeProcess:
    """One node hosted on a live bus: NodeInfo and Health (with the bus's drop counts) on demand,
    a sync barrier and a liveliness token. `prospect node NAME` runs one of these."""

    def __init__(self, cls, bus: ZenohBus, *, seed: int, params) -> None:
        self.bus = bus
        self.name = cls.name
        self.host = NodeHost(cls, bus, seed=seed, params=params)
        bus.serve(topics.sync_key(self.name), lambda _: self.health().SerializeToString())
        bus.declare_alive(topics.liveliness_key("node", self.name))

    def health(self) -> pb.Health:
        d = self.bus.dispatcher
        return self.host.health(time.time_ns(), received=d.received, dropped=d.dropped, queue_depth=d.depth)

    def beat(self) -> None:
        """Publish NodeInfo and Health; runs on the bus worker, in order with the node's own work."""
        self.bus.publish(topics.NODE_INFO.key_for(self.name), self.host.info(time.time_ns()))
        self.bus.publish(topics.HEALTH.key_for(self.name), self.health())

    def close(self) -> None:
        self.host.close()


def run_node(name: str, *, seed: int, overrides: Mapping[str, str], zenoh: ZenohConfig, stop: threading.Event) -> None:
    """Host one node over Zenoh until `stop`, with a heartbeat once a second."""
    cls = load_node(name)
    params = parse_params(cls.Params, overrides, node=name)
    with ZenohBus(zenoh) as bus:
        proc = NodeProcess(cls, bus, seed=seed, params=params)
        bus.dispatcher.submit_control(proc.beat)
        while not stop.wait(HEARTBEAT_S):
            bus.dispatcher.submit_control(proc.beat)
        proc.close()


def run_recorder(config: RecordConfig, *, zenoh: ZenohConfig, stop: threading.Event, on_ready=None) -> pb.Health:
    """Record until `stop`; returns the final counters."""
    with ZenohBus(zenoh) as bus:
        recorder = Recorder(bus, config)
        bus.declare_alive(topics.liveliness_key("recorder", config.name))
        if on_ready is not None:
            on_ready()
        stop.wait()
        bus.dispatcher.drain()
        health = recorder.health()
        recorder.close()
    return health


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sync(bus, name: str = "recorder", *, timeout_s: float = 5.0) -> pb.Health:
    """Ask a recorder (or node) for its counters once everything it received so far is handled."""
    replies = bus.query(topics.sync_key(name), timeout_s=timeout_s)
    if not replies:
        raise ProspectError(f"no answer from {name!r} within {timeout_s:g} s (is it running?)")
    return pb.Health.FromString(replies[0])


@dataclass(frozen=True, slots=True)
class DemoResult:
    recording: Path
    replayed: Path
    counts: dict[str, int]
    verified: int
    deterministic: bool


def _tick(bus, stamp_ns: int) -> None:
    bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=stamp_ns, rate=0.0))


def run_demo(out: Path, *, seed: int = 0, samples: int = 40, in_process: bool = False, log=print) -> DemoResult:
    """Record the demo spectrometer + calibrator, reprocess the calibrator, verify, check determinism."""
    from prospect_flow.recording.reader import RecordingReader
    from prospect_flow.replay import node_specs, reprocess, verify

    out.mkdir(parents=True, exist_ok=True)
    recording = out / "demo.mcap"
    overrides = {"samples": str(samples)}
    step_ns = 10_000_000
    if in_process:
        bus = InProcessBus()
        recorder = Recorder(bus, RecordConfig(recording))
        hosts = [
            NodeHost(load_node("demo_spectrometer"), bus, seed=seed,
                     params=parse_params(load_node("demo_spectrometer").Params, overrides, node="demo_spectrometer")),
            NodeHost(load_node("calibrator"), bus, seed=seed),
        ]
        for h in hosts:
            bus.publish(topics.NODE_INFO.key_for(h.node_cls.name), h.info(0))
        t = 0
        while recorder.writer.counts[topics.SPECTRUM_CALIBRATED.key] < samples:
            _tick(bus, t)
            bus.run_until_idle()
            t += step_ns
            if t > 3600 * 10**9:
                raise ProspectError("demo did not finish within an hour of sim time")
        recorder.close()
    else:
        _run_demo_processes(recording, seed=seed, overrides=overrides, samples=samples, step_ns=step_ns, log=log)
    with RecordingReader(recording) as reader:
        s = reader.summary
        counts = dict(sorted((s.channels[c].topic, n) for c, n in s.statistics.channel_message_counts.items()))
        infos = reader.node_infos()
    specs = node_specs(["calibrator"], infos, registry=load_node)
    replayed, again = out / "demo.replay.mcap", out / "demo.replay2.mcap"
    result = reprocess(recording, replayed, specs)
    reprocess(recording, again, specs)
    divergence, compared = verify(recording, replayed, result.derived_patterns())
    if divergence is not None:
        raise ReplayError(f"replay diverged from the recording: {divergence}")
    deterministic = replayed.read_bytes() == again.read_bytes()
    again.unlink()
    return DemoResult(recording, replayed, counts, sum(compared.values()), deterministic)


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "prospect_flow.cli", *args], env=env, stdin=subprocess.DEVNULL)


def _run_demo_processes(recording: Path, *, seed: int, overrides, samples: int, step_ns: int, log) -> None:
    port = free_port()
    env = {**os.environ, PORT_ENV: str(port)}
    os.environ[PORT_ENV] = str(port)
    sets = [a for k, v in overrides.items() for a in ("--set", f"{k}={v}")]
    with ZenohBus(ZenohConfig()) as bus:  # takes the rendezvous port: the others join it
        procs = [
            _spawn(["record", str(recording)], env),
            _spawn(["node", "demo_spectrometer", "--seed", str(seed), *sets], env),
            _spawn(["node", "calibrator", "--seed", str(seed)], env),
        ]
        try:
            bus.wait_alive(f"{topics.CONTROL_PREFIX}/alive/**", 3, timeout_s=30)
            deadline = time.monotonic() + 30
            wanted = [topics.NODE_INFO.key_for(n) for n in ("demo_spectrometer", "calibrator")]
            while not all(sync(bus).topic_counts.get(k, 0) for k in wanted):
                if time.monotonic() > deadline:
                    raise ProspectError("the recorder never heard from the nodes (are they connected?)")
                time.sleep(0.05)
            log(f"demo: recorder and 2 nodes up on tcp/127.0.0.1:{port}")
            t, deadline = 0, time.monotonic() + 60
            while True:
                for _ in range(20):
                    _tick(bus, t)
                    t += step_ns
                if sync(bus).topic_counts.get(topics.SPECTRUM_CALIBRATED.key, 0) >= samples:
                    break
                if time.monotonic() > deadline:
                    raise ProspectError("demo did not produce its calibrated spectra within 60 s")
        finally:
            for p in procs:
                p.send_signal(signal.SIGINT)
            for p in procs:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
        codes = [p.returncode for p in procs]
        if any(codes):
            raise ProspectError(f"demo processes exited with {codes}")
