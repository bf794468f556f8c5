"""Process wiring: a node in its own process, the recorder process, and the demo launcher."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow import topics
from prospect_flow.bus.inprocess import InProcessBus
from prospect_flow.bus.zenoh_bus import PORT_ENV, ZenohBus, ZenohConfig
from prospect_flow.errors import ConfigError, ProspectError, ReplayError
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
        self.bus.dispatcher.drain()  # the worker is done with the device before the node closes it
        self.host.close()


def run_node(name: str, *, seed: int, overrides: Mapping[str, str], zenoh: ZenohConfig, stop: threading.Event) -> None:
    """Host one node over Zenoh until `stop`, with a heartbeat once a second."""
    cls = load_node(name)
    params = parse_params(cls.Params, overrides, node=name)
    with ZenohBus(zenoh) as bus:
        proc = NodeProcess(cls, bus, seed=seed, params=params)
        try:
            bus.dispatcher.submit_control(proc.beat)
            while not stop.wait(HEARTBEAT_S):
                bus.dispatcher.submit_control(proc.beat)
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

    def cli_args(self, seed: int) -> list[str]:
        """`prospect node ...` arguments that start this node."""
        sets = [a for k, v in self.params.items() for a in ("--set", f"{k}={v}")]
        return ["node", self.name, "--seed", str(seed), *sets]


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
        seed: int,
        log=print,
        ready_s: float = 60,
        connect: str | None = None,
        prefixes: Mapping[str, Sequence[str]] | None = None,
        zenoh_config: Path | None = None,
    ) -> None:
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
        self._start("recorder", ["record", str(recording), *zenoh_args], env, prefixes.get("recorder", ()))
        try:
            for launch in nodes:
                self._start(launch.name, [*launch.cli_args(seed), *zenoh_args], env, prefixes.get(launch.name, ()))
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
        log(f"recorder and {len(nodes)} nodes up on {where}")

    def _start(self, name: str, args: list[str], env: dict[str, str], prefix: Sequence[str]) -> None:
        proc = subprocess.Popen([*prefix, sys.executable, "-m", "prospect_flow.cli", *args], env=env,
                                stdin=subprocess.DEVNULL)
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


SCENES = ("boulder", "checker", "slab")
MODES = ("normal", "three-axis", "no-rotation")


@dataclass
class ScanResult:
    recording: Path
    view: Path | None
    planned: int = 0
    done: int = 0
    skipped: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    coverage_planned: float = 0.0
    observed_fraction: float = 0.0
    sim_duration_s: float = 0.0
    wall_s: float = 0.0
    finished: bool = False
    crashed: list[str] = field(default_factory=list)


def scan_nodes(
    *, scene: str, mode: str, voxel_m: float, rig: Path | None, scan_id: str, camera_scale: float = 1.0
) -> list[NodeLaunch]:
    if scene not in SCENES:
        raise ConfigError(f"--scene: expected one of {', '.join(SCENES)}, got {scene!r}")
    if mode not in MODES:
        raise ConfigError(f"--mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if not voxel_m > 0:
        raise ConfigError(f"--voxel: must be > 0 m, got {voxel_m}")
    kinematics = {"rig": str(rig)} if rig is not None else {}
    return [
        NodeLaunch("sim", {"scene": scene, "camera_scale": repr(camera_scale)}),
        NodeLaunch("kinematics", kinematics),
        NodeLaunch("planner", {"mode": mode, "voxel_m": repr(voxel_m)}),
        NodeLaunch("calibrator"),
        NodeLaunch("annotator"),
        NodeLaunch("sequencer", {"scan_id": scan_id}),
    ]


def run_scan(
    out: Path,
    *,
    scene: str = "boulder",
    mode: str = "normal",
    voxel_m: float = 0.05,
    seed: int = 0,
    rig: Path | None = None,
    in_process: bool = False,
    view: bool = True,
    timeout_s: float = 900.0,
    camera_scale: float = 1.0,
    connect: str | None = None,
    prefixes: Mapping[str, Sequence[str]] | None = None,
    zenoh_config: Path | None = None,
    log=print,
    progress=None,
) -> ScanResult:
    """One simulated scan: recorder + nodes, SCAN_STARTED, wait for the end, then the Rerun view."""
    from prospect_flow.recording.reader import RecordingReader

    if rig is not None and not rig.is_file():
        raise ConfigError(f"--rig {rig}: no such file")
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "scan.mcap"
    nodes = scan_nodes(scene=scene, mode=mode, voxel_m=voxel_m, rig=rig, scan_id=f"{scene}-{mode}-{seed}",
                       camera_scale=camera_scale)
    wall0 = time.monotonic()
    ended = threading.Event()
    result = ScanResult(recording, None)

    def on_event(env) -> None:
        msg = env.decode()
        if msg.state == pb.SCAN_ACQUIRING and progress is not None:
            progress.start(int(msg.reason.split()[0]) if msg.reason else 0)
        elif msg.state in (pb.SCAN_VIEWPOINT_DONE, pb.SCAN_VIEWPOINT_SKIPPED) and progress is not None:
            progress.advance()
        elif msg.state in (pb.SCAN_FINISHED, pb.SCAN_ABORTED):
            result.finished = msg.state == pb.SCAN_FINISHED
            if msg.state == pb.SCAN_ABORTED:
                log(f"scan aborted: {msg.reason}")
            ended.set()

    start = pb.ScanEvent(state=pb.SCAN_STARTED, source="prospect scan")
    if in_process:
        with InProcessGroup(recording, nodes, seed=seed) as group:
            group.bus.subscribe(topics.SCAN_EVENT.key, on_event)
            group.bus.publish(topics.SCAN_COMMAND.key, start)
            group.pump()
    else:
        with ProcessGroup(recording, nodes, seed=seed, log=log, connect=connect, prefixes=prefixes,
                          zenoh_config=zenoh_config) as group:
            group.bus.subscribe(topics.SCAN_EVENT.key, on_event)
            group.bus.publish(topics.SCAN_COMMAND.key, start)
            deadline = time.monotonic() + timeout_s
            while not ended.wait(0.2):
                group.pump()
                if time.monotonic() > deadline:
                    raise ProspectError(f"the scan did not finish within {timeout_s:g} s")
            # the annotator answers the scan's end with the (partial) 4D cloud, or says why there is none
            answers = (topics.SPECTRAL_CLOUD.key, topics.NODE_EVENT.key_for("annotator"))
            while not any(group.counts().get(k, 0) for k in answers) and time.monotonic() < deadline:
                group.pump()
                time.sleep(0.05)
            group.pump()
            result.crashed = sorted(group.names[p] for p in group.reported)
    if not ended.is_set():
        raise ProspectError("the scan ended without a SCAN_FINISHED or SCAN_ABORTED event")
    result.wall_s = time.monotonic() - wall0
    _summarize(recording, result, RecordingReader)
    if view:
        from prospect_flow.viz.rerun_view import build_view

        result.view = out / "scan.rrd"
        build_view(recording, result.view)
    return result


def _summarize(recording: Path, result: ScanResult, reader_cls) -> None:
    from collections import Counter

    from prospect_flow.messages import from_ndarray

    reasons: Counter[str] = Counter()
    first = last = None
    with reader_cls(recording) as reader:
        for rec in reader.messages([topics.SCAN_EVENT.key, topics.PLAN.key, topics.SPECTRAL_CLOUD.key,
                                    topics.CLOCK.key]):
            env = rec.envelope
            if env.topic == topics.CLOCK.key:
                first = env.stamp_ns if first is None else first
                last = env.stamp_ns
                continue
            msg = env.decode()
            if env.topic == topics.PLAN.key:
                result.coverage_planned = msg.coverage
                result.planned = sum(1 for v in msg.viewpoints if v.feasible)
                for v in msg.viewpoints:
                    if not v.feasible:
                        reasons[f"planner: {v.reason.split(' (')[0].split(':')[0]}"] += 1
            elif env.topic == topics.SPECTRAL_CLOUD.key:
                count = from_ndarray(msg.observation_count)
                result.observed_fraction = float((count > 0).mean()) if count.size else 0.0
            elif msg.state == pb.SCAN_VIEWPOINT_DONE:
                result.done += 1
            elif msg.state == pb.SCAN_VIEWPOINT_SKIPPED:
                result.skipped += 1
                reasons[msg.reason.split(":")[0]] += 1
    result.reasons = dict(reasons)
    result.sim_duration_s = (last - first) / 1e9 if first is not None else 0.0
