"""The node API: declared inputs and outputs, `on_message(topic, msg) -> publishes`, a clock and a
seeded generator given by the host. The same node code runs over Zenoh, in-process and in replay.
"""

from __future__ import annotations

import dataclasses
import functools
import socket
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from google.protobuf.message import Message

from prospect_flow.errors import ConfigError, MessageError, ProspectError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics
from prospect_flow.runtime.bus.base import Bus, Envelope
from prospect_flow.runtime.clock import MessageClock

Output = tuple[str, Message]


@dataclass(frozen=True, slots=True)
class NodeContext:
    """What a host gives a node: its name, seed, clock, seeded generator, parameters, and the document
    the graph was built from (opaque to the runtime: the application's scan document, or None)."""

    name: str
    seed: int
    clock: MessageClock
    rng: np.random.Generator
    params: Any
    document: Any = None


@dataclass(frozen=True, slots=True)
class NoParams:
    pass


class Node:
    """Subclass, set `name`, `inputs`, `outputs` (catalogued keys) and `Params`, implement on_message.

    A node may narrow `inputs`/`outputs` in its `__init__` from its configuration (the sim node serves
    only the devices simulated); the host subscribes to what the instance declares."""

    name: ClassVar[str]
    inputs: ClassVar[tuple[str, ...]] = ()
    outputs: ClassVar[tuple[str, ...]] = ()
    # inputs handled as soon as they arrive, beside the queue (live: on the transport's thread), for
    # what must not wait behind a long command, such as an e-stop stopping an arm move; the node's
    # handler for them must be safe to run concurrently with its other handlers
    urgent_inputs: ClassVar[tuple[str, ...]] = ()
    Params: ClassVar[type] = NoParams

    def __init__(self, ctx: NodeContext) -> None:
        self.ctx = ctx

    @property
    def params(self) -> Any:
        return self.ctx.params

    def on_message(self, topic: str, msg: Message) -> Iterable[Output]:
        raise NotImplementedError

    def error(self, code: int, detail: str, header: pb.Header | None = None) -> Output:
        """A NodeError about one input (`header`: its ids), to return among the node's outputs; the
        topic is this node's `prospect/node/NAME/error`, which must be among its outputs."""
        msg = pb.NodeError(node=self.name, code=code, detail=detail)
        if header is not None:
            msg.header.CopyFrom(header)
        msg.header.stamp_ns = self.ctx.clock.now_ns() if header is None else header.stamp_ns
        return topics.NODE_ERROR.key_for(self.name), msg

    def close(self) -> None:
        """Release what the node holds (leave devices safe); called once by the host, last."""


def node_rng(seed: int, name: str) -> np.random.Generator:
    """The generator a node gets: a function of the run seed and the node's name only."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode())])


def params_as_strings(params: Any) -> dict[str, str]:
    return {f.name: _to_str(getattr(params, f.name)) for f in dataclasses.fields(params)}


def _to_str(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """Everything a host needs to build one node: its class, seed, parameters, and the document."""

    cls: type[Node]
    seed: int
    params: Any
    document: Any = None

    @property
    def name(self) -> str:
        return self.cls.name

    def host(self, bus: Bus) -> NodeHost:
        return NodeHost(self.cls, bus, seed=self.seed, params=self.params, document=self.document)


class NodeHost:
    """Binds one node to a bus: subscribes its inputs, decodes, advances its clock, publishes outputs.

    Garbage payloads and handler faults are counted (published on the health topic), never fatal."""

    def __init__(
        self, node_cls: type[Node], bus: Bus, *, seed: int = 0, params: Any = None, document: Any = None
    ) -> None:
        self.node_cls = node_cls
        self.bus = bus
        self.seed = int(seed)
        self.params = params if params is not None else node_cls.Params()
        self.clock = MessageClock()
        ctx = NodeContext(node_cls.name, self.seed, self.clock, node_rng(self.seed, node_cls.name), self.params,
                          document)
        self.node = node_cls(ctx)
        self.received = 0
        self.processed = 0
        self.gaps = 0
        self._last_seq: dict[tuple[int, str], int] = {}
        self.decode_errors = 0
        self.handler_errors = 0
        # what the node instance declares (its class's declaration, or narrowed by its config)
        self.inputs, self.outputs = tuple(self.node.inputs), tuple(self.node.outputs)
        self._subs = [
            bus.subscribe(pattern, self._on_envelope, urgent=pattern in self.node.urgent_inputs)
            for pattern in self.inputs
        ]

    def _on_envelope(self, env: Envelope) -> None:
        self.received += 1
        if env.source:  # live: a jump in a publisher's sequence numbers is a sample lost in transit
            key = (env.source, env.topic)
            last = self._last_seq.get(key)
            if last is not None and env.sequence > last + 1:
                self.gaps += env.sequence - last - 1
            self._last_seq[key] = env.sequence
        try:
            topic = topics.lookup(env.topic)
            if env.schema and env.schema != topic.schema:
                raise MessageError(f"{env.topic}: schema {env.schema!r}, expected {topic.schema!r}")
            msg = topic.type.FromString(env.payload)
        except Exception:  # garbage, truncated or wrong-schema payloads: dropped and counted
            self.decode_errors += 1
            return
        if not topic.wall_clock:
            self.clock.advance_to(env.stamp_ns)
        try:
            outputs = list(self.node.on_message(env.topic, msg) or ())
        except ProspectError:
            self.handler_errors += 1
            raise
        for topic, out in outputs:
            if not any(topics.intersects(p, topic) for p in self.outputs):
                raise ConfigError(f"node {self.node_cls.name} published on undeclared output {topic}")
            self.bus.publish(topic, out)
        self.processed += 1

    def info(self, stamp_ns: int = 0) -> pb.NodeInfo:
        import os

        msg = pb.NodeInfo(name=self.node_cls.name, seed=self.seed, host=socket.gethostname(), pid=os.getpid())
        msg.header.stamp_ns = stamp_ns
        msg.params.update(params_as_strings(self.params))
        msg.inputs.extend(self.inputs)
        msg.outputs.extend(self.outputs)
        return msg

    def health(
        self, stamp_ns: int, *, received: int | None = None, dropped: int = 0, queue_depth: int = 0
    ) -> pb.Health:
        """Counters; `received` and `dropped` come from the live bus's queue when there is one."""
        msg = pb.Health(
            source=self.node_cls.name,
            received=self.received if received is None else received,
            processed=self.processed,
            dropped=dropped,
            decode_errors=self.decode_errors,
            handler_errors=self.handler_errors,
            gaps=self.gaps,
            queue_depth=queue_depth,
        )
        msg.header.stamp_ns = stamp_ns
        return msg

    def close(self) -> None:
        for s in self._subs:
            s.close()
        if self._subs:
            self.node.close()
        self._subs = []


ENTRY_POINT_GROUP = "prospect_flow.nodes"


@functools.cache
def _registered() -> dict:
    """name -> entry point, read once per process (scanning the installed distributions costs ~15 ms)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def node_names() -> list[str]:
    return sorted(_registered())


@functools.cache
def load_node(name: str) -> type[Node]:
    """The node class registered under `name` (entry point group `prospect_flow.nodes`)."""
    ep = _registered().get(name)
    if ep is None:
        raise ConfigError(f"unknown node {name!r} (known: {', '.join(node_names()) or 'none installed'})")
    cls = ep.load()
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ConfigError(f"entry point {name!r} is not a prospect_flow Node")
    return cls
