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


class SequenceCounter:
    """Per-topic sequence numbers of one publisher, starting at 1."""

    __slots__ = ("_next",)

    def __init__(self) -> None:
        self._next: dict[str, int] = {}

    def __call__(self, topic: str) -> int:
        n = self._next.get(topic, 1)
        self._next[topic] = n + 1
        return n
