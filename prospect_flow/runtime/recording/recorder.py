"""The recorder: subscribes to the bus and writes every sample, with its schema, to MCAP."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow.errors import MessageError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics
from prospect_flow.runtime.bus.base import Envelope, LiveBus
from prospect_flow.runtime.recording.writer import McapWriter


@dataclass(frozen=True, slots=True)
class RecordConfig:
    path: Path
    patterns: tuple[str, ...] = (topics.ALL,)
    excludes: tuple[str, ...] = ()
    name: str = "recorder"
    flush_interval_s: float = 0.25  # bounds what a SIGKILL loses
    fsync: bool = False
    health_period_s: float = 1.0
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)  # written first (the scan document)


class Recorder:
    """Bind an McapWriter to a bus. All writes happen on the bus's worker thread, in arrival order.

    `<sync key>` queries (see topics.sync_key) answer with a Health message once everything received
    before the query is written: a barrier for tests, benchmarks and launchers."""

    def __init__(self, bus: LiveBus, config: RecordConfig) -> None:
        self.bus = bus
        self.config = config
        self.writer = McapWriter(config.path, flush_interval_s=config.flush_interval_s, fsync=config.fsync,
                                 metadata=config.metadata)
        self.received = 0
        self.sources: Counter[int] = Counter()
        self._last_log = 0
        self._next_health = time.monotonic() + config.health_period_s
        self._health_topic = topics.HEALTH.key_for(config.name)
        self._subs = [bus.subscribe(p, self._on_envelope) for p in config.patterns]
        self._subs.append(bus.serve(topics.sync_key(config.name), self._on_sync))
        bus.add_idle_hook(self._on_idle)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_envelope(self, env: Envelope) -> None:
        if self.writer.closed:
            return
        if self.config.excludes and any(topics.intersects(p, env.topic) for p in self.config.excludes):
            return
        self.received += 1
        self.sources[env.source] += 1
        if not env.schema:
            try:
                env = Envelope(env.topic, topics.lookup(env.topic).schema, env.payload, env.stamp_ns, env.sequence)
            except MessageError:
                pass
        now = time.time_ns()
        self._last_log = now if now > self._last_log else self._last_log
        self.writer.write(env, self._last_log)
        if not self.received & 1023 and time.monotonic() >= self._next_health:
            self._publish_health()

    def health(self) -> pb.Health:
        stats = self.bus.stats()
        msg = pb.Health(source=self.config.name, received=stats.received, processed=self.writer.written,
                        dropped=stats.dropped, queue_depth=stats.queue_depth)
        msg.header.stamp_ns = time.time_ns()
        msg.topic_counts.update(self.writer.counts)
        msg.source_counts.update({f"{s:016x}": n for s, n in self.sources.items()})
        return msg

    def _publish_health(self) -> None:
        self._next_health = time.monotonic() + self.config.health_period_s
        self.bus.publish(self._health_topic, self.health())

    def _on_idle(self) -> None:
        if self.writer.closed:
            return
        self.writer.tick()
        if time.monotonic() >= self._next_health:
            self._publish_health()

    def _on_sync(self, payload: bytes) -> bytes:
        return self.health().SerializeToString()

    def close(self) -> None:
        """Stop subscribing, write what was already received, then the summary."""
        for s in self._subs:
            s.close()
        self._subs = []
        self.bus.run_on_worker(self._finish)
        self.bus.drain()
        self._finish()

    def _finish(self) -> None:
        if self.writer.closed:
            return
        final = self.health()  # the file always ends with the recorder's own final counters
        self.writer.write_message(self._health_topic, final, max(self._last_log, final.header.stamp_ns))
        self.writer.close()
