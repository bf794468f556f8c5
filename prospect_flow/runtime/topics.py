"""Topic machinery: key expressions, their message types, and the catalogue nodes and recorders look
keys up in. The runtime's own topics (clock, health, node info, node errors) are defined here; the
application registers the rest (prospect_flow/topics.py).

Keys with a `*` chunk are families (one key per node or source). Control keys (liveliness, sync
queries) live under the verbatim chunk `@prospect`, so `prospect/**` never matches them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from google.protobuf.message import Message

from prospect_flow.errors import ConfigError, MessageError
from prospect_flow.messages import prospect_pb2 as pb


@dataclass(frozen=True, slots=True)
class Topic:
    key: str
    type: type[Message]
    doc: str
    wall_clock: bool = False  # stamped by the host's wall clock: never advances a node's (sim) clock

    @property
    def schema(self) -> str:
        return self.type.DESCRIPTOR.full_name

    def key_for(self, name: str) -> str:
        """The concrete key of a family topic (`prospect/health/*` -> `prospect/health/NAME`)."""
        if "*" not in self.key:
            return self.key
        return self.key.replace("*", name, 1)


ALL = "prospect/**"
CONTROL_PREFIX = "@prospect"

CLOCK = Topic("prospect/clock", pb.Clock, "sim (or replayed) time")
HEALTH = Topic("prospect/health/*", pb.Health, "per node/recorder counters, once a second", wall_clock=True)
NODE_INFO = Topic("prospect/node/*/info", pb.NodeInfo, "node name, seed and params, once a second", wall_clock=True)
NODE_ERROR = Topic("prospect/node/*/error", pb.NodeError, "errors a node reports about its inputs (typed code)")

_catalogue: list[Topic] = [CLOCK, HEALTH, NODE_INFO, NODE_ERROR]


def register(*entries: Topic) -> None:
    """Add topics to the catalogue (idempotent); a key already catalogued with another type is refused."""
    for topic in entries:
        for known in _catalogue:
            if known.key == topic.key:
                if known != topic:
                    raise ConfigError(f"topic {topic.key} is already catalogued as {known.schema}")
                break
        else:
            _catalogue.append(topic)
    lookup.cache_clear()


def catalogue() -> tuple[Topic, ...]:
    return tuple(_catalogue)


def liveliness_key(role: str, name: str) -> str:
    return f"{CONTROL_PREFIX}/alive/{role}/{name}"


def sync_key(name: str) -> str:
    return f"{CONTROL_PREFIX}/sync/{name}"


def _chunks(key: str) -> list[str]:
    if not key or key.startswith("/") or key.endswith("/") or "//" in key:
        raise MessageError(f"invalid key expression {key!r}")
    return key.split("/")


@functools.lru_cache(maxsize=4096)
def intersects(pattern: str, key: str) -> bool:
    """Zenoh key-expression intersection for `*` (one chunk) and `**` (any chunks)."""
    return _match(tuple(_chunks(pattern)), tuple(_chunks(key)))


def _match(p: tuple[str, ...], k: tuple[str, ...]) -> bool:
    if not p:
        return not k or all(c == "**" for c in k)
    if p[0] == "**":
        return _match(p[1:], k) or (bool(k) and not k[0].startswith("@") and _match(p, k[1:]))
    if not k:
        return all(c == "**" for c in p)
    if k[0] == "**":
        return _match(k, p)
    if p[0] == "*" and not k[0].startswith("@") or k[0] == "*" and not p[0].startswith("@"):
        return _match(p[1:], k[1:])
    return p[0] == k[0] and _match(p[1:], k[1:])


@functools.lru_cache(maxsize=4096)
def lookup(key: str) -> Topic:
    """The catalogue entry for a concrete key; MessageError when the key is not catalogued."""
    for topic in _catalogue:
        if intersects(topic.key, key):
            return topic
    raise MessageError(f"{key!r} is not a catalogued topic (see prospect_flow/topics.py)")
