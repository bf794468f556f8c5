"""A deterministic in-process bus: FIFO delivery, subscribers in subscription order, no threads."""

from __future__ import annotations

from collections import deque

from google.protobuf.message import Message

from prospect_flow.errors import BusError
from prospect_flow.runtime.bus.base import BusStats, Envelope, Handler, QueryHandler, SequenceCounter
from prospect_flow.runtime.topics import intersects


class _Sub:
    __slots__ = ("bus", "pattern", "handler")

    def __init__(self, bus: InProcessBus, pattern: str, handler) -> None:
        self.bus, self.pattern, self.handler = bus, pattern, handler

    def close(self) -> None:
        self.bus._remove(self)


class InProcessBus:
    """Publishing queues an envelope; `run_until_idle()` delivers queued envelopes one at a time,
    each to every matching subscriber before the next. Same inputs, same order, same outputs."""

    def __init__(self) -> None:
        self._subs: list[_Sub] = []
        self._servers: list[_Sub] = []
        self._queue: deque[Envelope] = deque()
        self._seq = SequenceCounter()
        self._closed = False
        self._idle_hooks: list = []
        self.delivered = 0

    def __enter__(self) -> InProcessBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def publish(self, topic: str, msg: Message) -> None:
        self.publish_envelope(Envelope.of(topic, msg, sequence=self._seq(topic)))

    def publish_envelope(self, envelope: Envelope) -> None:
        if self._closed:
            raise BusError("publish on a closed InProcessBus")
        self._queue.append(envelope)

    def subscribe(self, pattern: str, handler: Handler, *, urgent: bool = False) -> _Sub:
        # one thread, FIFO: an urgent subscription is delivered like any other
        sub = _Sub(self, pattern, handler)
        self._subs.append(sub)
        return sub

    def serve(self, key: str, handler: QueryHandler) -> _Sub:
        sub = _Sub(self, key, handler)
        self._servers.append(sub)
        return sub

    def query(self, key: str, payload: bytes = b"", *, timeout_s: float = 5.0) -> list[bytes]:
        self.run_until_idle()
        return [s.handler(payload) for s in list(self._servers) if intersects(s.pattern, key)]

    def _remove(self, sub: _Sub) -> None:
        for group in (self._subs, self._servers):
            if sub in group:
                group.remove(sub)

    def run_until_idle(self, *, max_messages: int = 10_000_000) -> int:
        """Deliver until the queue is empty (including what handlers publish); returns the count."""
        n = 0
        while self._queue:
            if n >= max_messages:
                raise BusError(f"InProcessBus did not settle after {max_messages} messages (a loop?)")
            env = self._queue.popleft()
            for sub in list(self._subs):
                if intersects(sub.pattern, env.topic):
                    sub.handler(env)
            n += 1
        self.delivered += n
        for hook in self._idle_hooks:
            hook()
        return n

    # LiveBus, trivially: the worker is the caller, nothing is ever dropped -------------------
    def stats(self) -> BusStats:
        return BusStats(self.delivered + len(self._queue), 0, len(self._queue))

    def run_on_worker(self, fn) -> None:
        self.run_until_idle()
        fn()

    def add_idle_hook(self, hook) -> None:
        self._idle_hooks.append(hook)

    def drain(self, timeout_s: float = 10.0) -> bool:
        self.run_until_idle()
        return True

    def has_subscribers(self, topic: str, schema: str) -> bool:
        return any(intersects(s.pattern, topic) for s in self._subs)

    def barrier(self, name: str = "recorder", *, timeout_s: float = 30.0) -> list:
        self.run_until_idle()
        return []

    def declare_alive(self, key: str) -> None:
        pass

    def wait_alive(self, pattern: str, count: int = 1, *, timeout_s: float = 10.0) -> set[str]:
        raise BusError("an InProcessBus has no liveliness: every node is in this process")

    def close(self) -> None:
        self._closed = True
        self._subs.clear()
        self._servers.clear()
