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
from dataclasses import dataclass, field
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
class NodeLaunch:
    name: str
    params: Mapping[str, str] = field(default_factory=dict)


class InProcessGroup:
    """The recorder and the nodes on one deterministic in-process bus (`--in-process`)."""

    def __init__(self, recording: Path, nodes: list[NodeLaunch], *, seed: int) -> None:
        self.bus = InProcessBus()
        self.recorder = Recorder(self.bus, RecordConfig(recording))
        self.hosts = []
        for launch in nodes:
            cls = load_node(launch.name)
            host = NodeHost(cls, self.bus, seed=seed, params=parse_params(cls.Params, launch.params, node=launch.name))
            self.hosts.append(host)
            self.bus.publish(topics.NODE_INFO.key_for(launch.name), host.info(0))

    def __enter__(self) -> InProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        for h in self.hosts:
            h.close()
        self.recorder.close()

    def pump(self) -> None:
        self.bus.run_until_idle()

    def counts(self) -> dict[str, int]:
        return dict(self.recorder.writer.counts)


class ProcessGroup:
    """The recorder and each node in its own process over Zenoh on loopback, on a private rendezvous
    port; this process joins as a peer to drive and watch them. Closing stops every child with
    SIGINT (they close their files and sessions) and fails if any did not exit cleanly."""

    def __init__(self, recording: Path, nodes: list[NodeLaunch], *, seed: int, log=print, ready_s: float = 60) -> None:
        self.port = free_port()
        os.environ[PORT_ENV] = str(self.port)
        env = {**os.environ}
        self.bus = ZenohBus(ZenohConfig())  # takes the rendezvous port: the others join it
        self.procs: list[subprocess.Popen] = [_spawn(["record", str(recording)], env)]
        try:
            for launch in nodes:
                sets = [a for k, v in launch.params.items() for a in ("--set", f"{k}={v}")]
                self.procs.append(_spawn(["node", launch.name, "--seed", str(seed), *sets], env))
            self.bus.wait_alive(f"{topics.CONTROL_PREFIX}/alive/**", len(self.procs), timeout_s=ready_s)
            deadline = time.monotonic() + ready_s
            wanted = [topics.NODE_INFO.key_for(n.name) for n in nodes]
            while not all(self.counts().get(k, 0) for k in wanted):  # every node -> recorder path works
                if time.monotonic() > deadline:
                    raise ProspectError("the recorder never heard from every node (are they connected?)")
                self._exited()
                time.sleep(0.05)
        except BaseException:
            self.close()
            raise
        log(f"recorder and {len(nodes)} nodes up on tcp/127.0.0.1:{self.port}")

    def _exited(self) -> None:
        dead = [p for p in self.procs if p.poll() is not None]
        if dead:
            raise ProspectError(f"{' '.join(dead[0].args[3:5])} exited with code {dead[0].returncode}")

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.close(check=exc[0] is None)

    def pump(self) -> None:
        self._exited()

    def counts(self) -> dict[str, int]:
        return dict(sync(self.bus).topic_counts)

    def close(self, *, check: bool = False) -> None:
        # nodes first, the recorder last, so it writes what they said on the way out
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.bus.close()
        codes = [p.returncode for p in self.procs]
        if check and any(codes):
            raise ProspectError(f"processes exited with {codes} (recorder first)")


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "prospect_flow.cli", *args], env=env, stdin=subprocess.DEVNULL)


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
    nodes = [NodeLaunch("demo_spectrometer", {"samples": str(samples)}), NodeLaunch("calibrator")]
    group = InProcessGroup(recording, nodes, seed=seed) if in_process else ProcessGroup(recording, nodes, seed=seed,
                                                                                        log=log)
    with group:
        t, deadline = 0, time.monotonic() + 120
        while group.counts().get(topics.SPECTRUM_CALIBRATED.key, 0) < samples:
            for _ in range(20):
                _tick(group.bus, t)
                t += 10_000_000
            group.pump()
            if time.monotonic() > deadline:
                raise ProspectError("demo did not produce its calibrated spectra within 120 s")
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
