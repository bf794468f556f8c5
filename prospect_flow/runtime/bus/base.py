"""What every bus carries and offers: envelopes of encoded messages, publish, subscribe, query."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import NamedTuple, Protocol

from google.protobuf.message import Message

from prospect_flow.messages import codec

# Zenoh attachment: the sample's own timestamp, the per-topic sequence number, and the publishing
# session's id (barriers count what a recorder got from each session)
ATTACHMENT = struct.Struct("<qQQ")


class Envelope(NamedTuple):
    """One encoded message: what the bus carries, the recorder writes and replay re-feeds.

    Immutable; a NamedTuple rather than a frozen dataclass because the recorder builds 100k a second."""

    topic: str
    schema: str
    payload: bytes
    stamp_ns: int
    sequence: int = 0
    source: int = 0  # id of the session that published it (live only; 0 when read from a file)

    @classmethod
    def of(cls, topic: str, msg: Message, *, sequence: int = 0) -> Envelope:
        return cls(topic, codec.schema_name(msg), codec.encode(msg), codec.stamp_ns(msg), sequence)

    def decode(self) -> Message:
        return codec.decode(self.schema, self.payload, topic=self.topic)



Handler = Callable[[Envelope], None]
QueryHandler = Callable[[bytes], bytes]


class Subscription(Protocol):
    def close(self) -> None: ...


class Bus(Protocol):
    """Pub/sub with queries; ZenohBus (live) and InProcessBus (tests, replay) implement it."""

    def publish(self, topic: str, msg: Message) -> None: ...

    def publish_envelope(self, envelope: Envelope) -> None: ...

    def subscribe(self, pattern: str, handler: Handler, *, urgent: bool = False) -> Subscription:
        """Deliver matching envelopes to `handler`; `urgent` ones beside the queue, at once."""

    def serve(self, key: str, handler: QueryHandler) -> Subscription: ...

    def query(self, key: str, payload: bytes = b"", *, timeout_s: float = 5.0) -> list[bytes]: ...

    def close(self) -> None: ...


class BusStats(NamedTuple):
    """A bus's delivery counters: samples received for its subscriptions, dropped by its bounded
    queue, and waiting in it now."""

    received: int
    dropped: int
    queue_depth: int


class LiveBus(Bus, Protocol):
    """What a bus offers beyond pub/sub to the recorder, node processes and replay: one worker thread
    for handlers (jobs in order with them, idle hooks, drain), counters, subscriber presence, barriers
    and liveliness. ZenohBus implements it; InProcessBus too, trivially (its worker is the caller)."""

    def stats(self) -> BusStats: ...

    def run_on_worker(self, fn: Callable[[], None]) -> None:
        """Run `fn` on the handler worker, after everything received so far (never dropped)."""

    def add_idle_hook(self, hook: Callable[[], None]) -> None:
        """Run `hook` on the worker whenever it is idle (live: at least every 0.2 s)."""

    def drain(self, timeout_s: float = 10.0) -> bool:
        """Block until every handler job queued so far has run."""

    def has_subscribers(self, topic: str, schema: str) -> bool: ...

    def barrier(self, name: str = "recorder", *, timeout_s: float = 30.0) -> list:
        """Wait until every recorder answering `name` has written what this bus published."""

    def declare_alive(self, key: str) -> None: ...

    def wait_alive(self, pattern: str, count: int = 1, *, timeout_s: float = 10.0) -> set[str]: ...


class SequenceCounter:
    """Per-topic sequence numbers of one publisher, starting at 1."""

    __slots__ = ("_next",)

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def __call__(self, topic: str) -> int:
        n = self._next.get(topic, 1)
        self._next[topic] = n + 1
        return n
