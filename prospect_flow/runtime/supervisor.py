"""Process supervision: a node hosted on a live bus (`prospect node`), the recorder process, and
groups of them — in one process on an in-process bus, or each in its own process over Zenoh."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from prospect_flow.errors import ConfigError, ProspectError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics
from prospect_flow.runtime.bus.base import LiveBus
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.runtime.bus.zenoh_bus import PORT_ENV, ZenohBus, ZenohConfig
from prospect_flow.runtime.node import NodeSpec
from prospect_flow.runtime.recording.recorder import RecordConfig, Recorder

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

    def __init__(self, spec: NodeSpec, bus: LiveBus) -> None:
        self.bus = bus
        self.name = spec.name
        self.host = spec.host(bus)
        bus.serve(topics.sync_key(self.name), lambda _: self.health().SerializeToString())
        bus.declare_alive(topics.liveliness_key("node", self.name))

    def health(self) -> pb.Health:
        stats = self.bus.stats()
        return self.host.health(time.time_ns(), received=stats.received, dropped=stats.dropped,
                                queue_depth=stats.queue_depth)

    def beat(self) -> None:
        """Publish NodeInfo and Health; runs on the bus worker, in order with the node's own work."""
        self.bus.publish(topics.NODE_INFO.key_for(self.name), self.host.info(time.time_ns()))
        self.bus.publish(topics.HEALTH.key_for(self.name), self.health())

    def close(self) -> None:
        self.bus.drain()  # the worker is done with the device before the node closes it
        self.host.close()


def run_node(spec: NodeSpec, *, zenoh: ZenohConfig, stop: threading.Event) -> None:
    """Host one node over Zenoh until `stop`, with a heartbeat once a second."""
    with ZenohBus(zenoh) as bus:
        proc = NodeProcess(spec, bus)
        try:
            bus.run_on_worker(proc.beat)
            while not stop.wait(HEARTBEAT_S):
                bus.run_on_worker(proc.beat)
        finally:
            proc.close()


def run_recorder(config: RecordConfig, *, zenoh: ZenohConfig, stop: threading.Event, on_ready=None) -> pb.Health:
    """Record until `stop`; returns the final counters."""
    with ZenohBus(zenoh) as bus:
        recorder = Recorder(bus, config)
        bus.declare_alive(topics.liveliness_key("recorder", config.name))
        if on_ready is not None:
            on_ready()
        stop.wait()
        bus.drain()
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
    """One node process: `prospect node NAME ARGS...` (e.g. `--config scan.toml`)."""

    name: str
    args: tuple[str, ...] = ()

    def cli_args(self) -> list[str]:
        """`prospect node ...` arguments that start this node."""
        return ["node", self.name, *self.args]


class InProcessGroup:
    """The recorder and the nodes on one deterministic in-process bus (`--in-process`)."""

    def __init__(self, recording: RecordConfig, nodes: Sequence[NodeSpec]) -> None:
        self.bus = InProcessBus()
        self.recorder = Recorder(self.bus, recording)
        self.hosts = []
        for spec in nodes:
            host = spec.host(self.bus)
            self.hosts.append(host)
            self.bus.publish(topics.NODE_INFO.key_for(spec.name), host.info(0))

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
    """The recorder and each node in its own process over Zenoh; this process joins to drive and
    watch them. By default: peers on loopback on a private rendezvous port. With `connect`, every
    process is a client of the Zenoh router there, and `prefixes` run chosen nodes elsewhere (a
    command put before each one: `ssh robot-pc`, `ip netns exec host2`). Closing stops every child
    with SIGINT (they close their files and sessions) and fails if any did not exit cleanly."""

    def __init__(
        self,
        recording: Path,
        nodes: list[NodeLaunch],
        *,
        cli: Sequence[str],
        recorder_args: Sequence[str] = (),
        log=print,
        ready_s: float = 60,
        connect: str | None = None,
        prefixes: Mapping[str, Sequence[str]] | None = None,
        zenoh_config: Path | None = None,
        remote: Sequence[tuple[NodeLaunch, str]] = (),
    ) -> None:
        """`remote`: (launch, host) of nodes started elsewhere: not launched here, but waited for like
        the others, with the command that starts each one printed."""
        self.log = log
        self.reported: set[subprocess.Popen] = set()
        self.names: dict[subprocess.Popen, str] = {}
        prefixes = prefixes or {}
        unknown = set(prefixes) - {n.name for n in nodes} - {"recorder"}
        if unknown:
            raise ConfigError(f"--launch-prefix names no node of this scan: {', '.join(sorted(unknown))}")
        if connect is None:
            self.port = free_port()
            where, zenoh_args = f"tcp/127.0.0.1:{self.port}", []
            self.bus = ZenohBus(ZenohConfig(rendezvous=self.port))  # takes the rendezvous: the others join it
        else:
            where, zenoh_args = f"the router at {connect}", ["--mode", "client", "--connect", connect]
            if zenoh_config is not None:  # e.g. credentials, TLS, lease: for every process
                zenoh_args += ["--zenoh-config", str(zenoh_config)]
            self.bus = ZenohBus(ZenohConfig(mode="client", connect=(connect,), config_file=zenoh_config))
        env = {**os.environ, **({PORT_ENV: str(self.port)} if connect is None else {})}
        self.procs: list[subprocess.Popen] = []
        self.cli = tuple(cli)
        self._start("recorder", ["record", str(recording), *recorder_args, *zenoh_args], env,
                    prefixes.get("recorder", ()))
        join = zenoh_args if connect is not None else ["--connect", where]
        for launch, host in remote:
            log(f"waiting for {launch.name} on {host}: start it there with "
                f"`prospect {' '.join([*launch.cli_args(), *join])}`")
        try:
            for launch in nodes:
                self._start(launch.name, [*launch.cli_args(), *zenoh_args], env, prefixes.get(launch.name, ()))
            self.bus.wait_alive(f"{topics.CONTROL_PREFIX}/alive/**", len(self.procs), timeout_s=ready_s)
            deadline = time.monotonic() + ready_s
            wanted = {topics.NODE_INFO.key_for(n.name): n.name for n in (*nodes, *(launch for launch, _ in remote))}
            while missing := [name for key, name in wanted.items() if not self.counts().get(key, 0)]:
                if time.monotonic() > deadline:  # every node -> recorder path works, or we say who is missing
                    raise ProspectError(f"no NodeInfo from {', '.join(missing)} within {ready_s:g} s "
                                        "(not started, or not connected to this scan's Zenoh network?)")
                self._exited()
                time.sleep(0.05)
        except BaseException:
            self.close()
            raise
        log(f"recorder and {len(nodes)} nodes up on {where}")

    def _start(self, name: str, args: list[str], env: dict[str, str], prefix: Sequence[str]) -> None:
        proc = subprocess.Popen([*prefix, *self.cli, *args], env=env, stdin=subprocess.DEVNULL)
        self.procs.append(proc)
        self.names[proc] = name

    def process(self, name: str) -> subprocess.Popen:
        return next(p for p, n in self.names.items() if n == name)

    def _exited(self) -> None:
        dead = [p for p in self.procs if p.poll() is not None]
        if dead:
            raise ProspectError(f"{self.names[dead[0]]} exited with code {dead[0].returncode}")

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.close(check=exc[0] is None and not self.reported)

    def pump(self) -> None:
        """Report (once) a child that exited; the sequencer's watchdog ends the scan cleanly."""
        for p in self.procs:
            if p.poll() is not None and p not in self.reported:
                self.reported.add(p)
                self.log(f"{self.names[p]} exited with code {p.returncode}")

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


