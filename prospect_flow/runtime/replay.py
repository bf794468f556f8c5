"""Replay: re-publish a recording on the live bus, or reprocess it through fresh node instances.

Reprocessing feeds the recorded inputs of the chosen nodes in lockstep (one recorded message
delivered, every resulting output collected, then the next), in file order, which is the order the
recorder wrote them. Derived messages inherit the log time of the input that caused them, and the
output is chunked by size only, so two runs write byte-identical files.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow.errors import ConfigError, RecordingError, ReplayError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics
from prospect_flow.runtime.bus.base import Envelope, LiveBus
from prospect_flow.runtime.bus.inprocess import InProcessBus
from prospect_flow.runtime.node import NodeSpec, params_as_strings
from prospect_flow.runtime.outputs import atomic_output, check_output, same_file
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.runtime.recording.writer import McapWriter


@dataclass
class ReprocessResult:
    path: Path
    nodes: list[NodeSpec]
    fed: int = 0
    copied: int = 0
    replaced: Counter = field(default_factory=Counter)
    derived: Counter = field(default_factory=Counter)

    outputs: tuple[str, ...] = ()  # what the reprocessed node instances declared

    def derived_patterns(self) -> tuple[str, ...]:
        return self.outputs


def reprocess(
    src: str | Path,
    dst: str | Path,
    specs: Sequence[NodeSpec],
    *,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    force: bool = True,
) -> ReprocessResult:
    """Feed the recorded inputs of `specs` to fresh instances; write inputs and outputs to `dst`.

    `metadata` (e.g. the document the nodes were built from) is written into `dst` with a
    `prospect.replay` record naming the nodes, their seeds and parameters. `dst` appears only when
    complete (runtime.outputs); an existing one is replaced unless `force` is False (the CLI's default)."""
    src, dst = Path(src), Path(dst)
    if same_file(src, dst):  # a hard link or a symlink to it too
        raise ReplayError(f"replay --out {dst} is the same file as the input {src}; give a different path")
    check_output(dst, inputs=[src], force=force)
    if not specs:
        raise ReplayError("no nodes to reprocess")
    bus = InProcessBus()
    hosts = [spec.host(bus) for spec in specs]
    outputs = tuple(p for h in hosts for p in h.outputs)
    inputs = tuple(p for h in hosts for p in h.inputs)
    result = ReprocessResult(dst, list(specs), outputs=outputs)
    collected: list[Envelope] = []
    for p in outputs:
        bus.subscribe(p, collected.append)
    metadata = {
        **{name: dict(data) for name, data in (metadata or {}).items()},
        "prospect.replay": {
            "source": src.name,
            "nodes": ",".join(s.name for s in specs),
            **{f"{s.name}.seed": str(s.seed) for s in specs},
            **{f"{s.name}.{k}": v for s in specs for k, v in params_as_strings(s.params).items()},
        }
    }
    with (RecordingReader(src) as reader, atomic_output(dst, inputs=[src], force=force) as tmp,
          McapWriter(tmp, flush_interval_s=None, metadata=metadata) as out):
        reader.require_catalogue_types()
        for rec in reader.messages():
            env = rec.envelope
            if any(topics.intersects(p, env.topic) for p in outputs):
                result.replaced[env.topic] += 1
                continue
            out.write(env, rec.log_time_ns)
            result.copied += 1
            if any(topics.intersects(p, env.topic) for p in inputs):
                bus.publish_envelope(env)
                bus.run_until_idle()
                result.fed += 1
                for derived in collected:
                    out.write(derived, rec.log_time_ns)
                    result.derived[derived.topic] += 1
                collected.clear()
    for h in hosts:
        h.close()
    return result


@dataclass(frozen=True, slots=True)
class Divergence:
    topic: str
    index: int
    stamp_ns: int
    detail: str

    def __str__(self) -> str:
        return f"{self.topic}[{self.index}] at {self.stamp_ns} ns: {self.detail}"


def verify(recorded: str | Path, replayed: str | Path, patterns: Sequence[str]) -> tuple[Divergence | None, Counter]:
    """Compare the derived topics of two recordings message by message; the first divergence or None."""
    def streams(path: Path) -> dict[str, list[Envelope]]:
        out: dict[str, list[Envelope]] = {}
        with RecordingReader(path) as reader:
            reader.require_catalogue_types()
            for rec in reader.messages(patterns):
                out.setdefault(rec.topic, []).append(rec.envelope)
        return out

    a, b = streams(Path(recorded)), streams(Path(replayed))
    compared: Counter = Counter()
    found: list[Divergence] = []  # the first per topic; the earliest of them is reported
    for topic in sorted(set(a) | set(b)):
        left, right = a.get(topic, []), b.get(topic, [])
        for i, (x, y) in enumerate(zip(left, right, strict=False)):
            if x.payload != y.payload or x.stamp_ns != y.stamp_ns:
                what = "payload differs" if x.payload != y.payload else f"stamp {x.stamp_ns} != {y.stamp_ns}"
                found.append(Divergence(topic, i, x.stamp_ns, what))
                break
            compared[topic] += 1
        else:
            if len(left) != len(right):
                i = min(len(left), len(right))
                stamp = (left[i] if len(left) > i else right[i]).stamp_ns
                detail = f"recorded {len(left)} messages, replay produced {len(right)}"
                found.append(Divergence(topic, i, stamp, detail))
    first = min(found, key=lambda d: d.stamp_ns, default=None)
    if not compared and first is None:
        raise ReplayError(f"nothing to verify: no message on {', '.join(patterns)} in either recording")
    return first, compared


@dataclass
class PlayResult:
    published: int = 0
    loops: int = 0
    counts: Counter = field(default_factory=Counter)


def play(
    src: str | Path,
    bus: LiveBus,
    *,
    rate: float = 1.0,
    max_speed: bool = False,
    patterns: Sequence[str] | None = None,
    loop: bool = False,
    start_s: float = 0.0,
    clock_period_s: float = 0.1,
    wait_subscribers_s: float = 2.0,
    window: int = 5000,
    stop=None,
) -> PlayResult:
    """Re-publish a recording with its recorded timing (scaled by `rate`) or as fast as possible.

    A clock topic is published from the recorded log time unless the recording carries its own.
    With `max_speed`, every `window` messages wait on the barrier of every recorder (until it has
    written all this session sent), so its bounded queue never overflows: nothing is lost."""
    if rate <= 0:
        raise ConfigError(f"--rate must be positive, got {rate}")
    if start_s < 0:
        raise ConfigError(f"--start must be >= 0 s, got {start_s}")
    result = PlayResult()
    announced: set[str] = set()
    with RecordingReader(src) as reader:
        reader.require_catalogue_types()
        statistics = reader.statistics()
        if not statistics.message_count:
            raise RecordingError(f"{src} holds no messages")
        has_clock = topics.CLOCK.key in reader.topics
        t_first = statistics.message_start_time
        while True:
            wall0 = time.monotonic_ns()
            t0 = t_first + int(start_s * 1e9)
            next_clock = t0
            for rec in reader.messages(patterns):
                if stop is not None and stop.is_set():
                    return result
                if rec.log_time_ns < t0:
                    continue
                if not max_speed:
                    delay = (wall0 + (rec.log_time_ns - t0) / rate) - time.monotonic_ns()
                    if delay > 0:
                        time.sleep(delay / 1e9)
                if not has_clock and rec.log_time_ns >= next_clock:
                    bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=rec.log_time_ns, rate=0.0 if max_speed else rate))
                    next_clock = rec.log_time_ns + int(clock_period_s * 1e9)
                env = rec.envelope
                if env.topic not in announced:
                    announced.add(env.topic)
                    deadline = time.monotonic() + wait_subscribers_s
                    while not bus.has_subscribers(env.topic, env.schema) and time.monotonic() < deadline:
                        time.sleep(0.01)
                bus.publish_envelope(env)
                result.published += 1
                result.counts[env.topic] += 1
                if max_speed and result.published % window == 0:
                    bus.barrier()
            result.loops += 1
            if not loop:
                return result
