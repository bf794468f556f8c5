"""The node API: declared inputs and outputs, `on_message(topic, msg) -> publishes`, a clock and a
seeded generator given by the host. The same node code runs over Zenoh, in-process and in replay.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import socket
import zlib
from collections import Counter, OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from google.protobuf.message import DecodeError, Message

from prospect_flow.errors import ConfigError, MessageError, ProspectError
from prospect_flow.messages import pb
from prospect_flow.runtime import topics
from prospect_flow.runtime.bus.base import Bus, Envelope
from prospect_flow.runtime.clock import NS_PER_S, Clock, ManualClock, MessageClock, WallClock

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
    """Subclass, set `name`, `description`, `inputs`, `outputs` (catalogued keys) and `Params`, implement
    on_message. Declare Params fields with runtime.config.setting: `prospect node NAME --help` shows them.

    A node may narrow `inputs`/`outputs` in its `__init__` from its configuration (the sim node serves
    only the devices simulated); the host subscribes to what the instance declares."""

    name: ClassVar[str]
    description: ClassVar[str] = ""  # one line for `prospect node --help` and docs/nodes.md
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


DEFAULT_MAX_CLOCK_JUMP_S = 60.0


@dataclass(frozen=True, slots=True)
class Consistency:
    """What a node host refuses as inconsistent (counted in Health.refused; the node never sees it).

    - a stamp more than `max_clock_jump_s` (rig time) ahead of the node's clock, plus the wall time the
      host has waited since its clock last moved (a wall-clock rig idle for an hour is not a jump);
      only for live samples: in-process and in replay the host cannot know how long the rig waited
    - a stamp on the clock topic more than `clock_back_s` behind the latest clock tick (other topics
      may carry older stamps: a reply to an old request; they never move the clock back)
    - a second answer to one request id (and part: capture_index) within `answer_window_s` of the
      node's clock: the first one wins
    - once a topic's owners are known (the live sessions whose NodeInfo declares it among their
      outputs), a sample on it from any other session, or from a publisher without our attachment
    """

    max_clock_jump_s: float = DEFAULT_MAX_CLOCK_JUMP_S
    clock_back_s: float = 1.0
    answer_window_s: float = 30.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not value > 0:
                raise ConfigError(f"{f.name}: expected a positive number of seconds, got {value!r}")


class Refusal(enum.Enum):
    """Why a node host refused a sample."""

    CLOCK_AHEAD = "clock jumps ahead"
    CLOCK_BACK = "clock goes back"
    SECOND_ANSWER = "second answer"
    NOT_OWNER = "not from the topic's owner"


class StampGuard:
    """The clock rules of `Consistency` for one clock: a node's (NodeHost) or a recording's (check)."""

    def __init__(self, rules: Consistency, clock: ManualClock | None = None) -> None:
        self.clock = clock if clock is not None else ManualClock()
        self._jump_ns = int(rules.max_clock_jump_s * NS_PER_S)
        self._back_ns = int(rules.clock_back_s * NS_PER_S)
        self._moved_wall_ns: int | None = None
        self._tick_ns: int | None = None  # latest clock-topic stamp admitted

    @property
    def last_tick_ns(self) -> int | None:
        """The latest clock-topic stamp admitted (None: none yet)."""
        return self._tick_ns

    def waited_ns(self, wall_ns: int) -> int:
        """Wall time since the clock last moved (0 when it never moved on a known wall time)."""
        return max(0, wall_ns - self._moved_wall_ns) if self._moved_wall_ns is not None else 0

    def judge(self, stamp_ns: int, *, wall_ns: int | None, clock_topic: bool) -> Refusal | None:
        """Why `stamp_ns` is refused, or None. `wall_ns`: the wall time it arrived (None: not known,
        no forward limit). A clock at 0 has not been set: the first stamp sets it, whatever it is."""
        if clock_topic and self._tick_ns is not None and stamp_ns < self._tick_ns - self._back_ns:
            return Refusal.CLOCK_BACK
        now = self.clock.now_ns()
        if wall_ns is not None and now > 0 and stamp_ns - now > self._jump_ns + self.waited_ns(wall_ns):
            return Refusal.CLOCK_AHEAD
        return None

    def commit(self, stamp_ns: int, *, wall_ns: int | None, clock_topic: bool) -> None:
        """Admit `stamp_ns`: the clock moves to it if it is ahead."""
        if clock_topic:
            self._tick_ns = stamp_ns if self._tick_ns is None else max(self._tick_ns, stamp_ns)
        if stamp_ns > self.clock.now_ns():
            self.clock.advance_to(stamp_ns)
            if wall_ns is not None:
                self._moved_wall_ns = wall_ns


# an answer carries the id of the request it answers (RawSpectrum.request_id, LampState.command_id);
# the requests themselves (a *Request or *Command type) carry their own id and are not answers
_ANSWER_ID_FIELDS = ("request_id", "command_id")
_ANSWER_PART_FIELDS = ("capture_index",)  # one request, N answers: one per part


@functools.cache
def _answer_fields(cls: type[Message]) -> tuple[str, str | None, bool] | None:
    d = cls.DESCRIPTOR
    if d.name.endswith(("Request", "Command")):
        return None
    fields = d.fields_by_name
    id_field = next((f for f in _ANSWER_ID_FIELDS if f in fields), None)
    if id_field is None:
        return None
    part = next((f for f in _ANSWER_PART_FIELDS if f in fields), None)
    header = "header" in fields and fields["header"].message_type is pb.Header.DESCRIPTOR
    return id_field, part, header


def answer_key(topic: str, msg: Message) -> tuple[str, str, int, int] | None:
    """(topic, scan id, request id, part) of an answer, or None: not an answer, or unsolicited (id 0)."""
    fields = _answer_fields(type(msg))
    if fields is None:
        return None
    id_field, part, header = fields
    answered = getattr(msg, id_field)
    if not answered:
        return None
    return topic, msg.header.scan_id if header else "", answered, getattr(msg, part) if part else 0


class AnswerGuard:
    """One answer per request id and part: a second within the window (on the guard's clock) is refused."""

    MAX_REMEMBERED = 65_536

    def __init__(self, rules: Consistency) -> None:
        self._window_ns = int(rules.answer_window_s * NS_PER_S)
        self._seen: OrderedDict[tuple, int] = OrderedDict()  # answer key -> clock when admitted, in order

    def judge(self, key: tuple | None, now_ns: int) -> Refusal | None:
        first = self._seen.get(key) if key is not None else None
        if first is not None and now_ns - first <= self._window_ns:
            return Refusal.SECOND_ANSWER
        return None

    def commit(self, key: tuple | None, now_ns: int) -> None:
        if key is None:
            return
        seen = self._seen
        seen[key] = now_ns
        seen.move_to_end(key)
        while seen and (len(seen) > self.MAX_REMEMBERED or next(iter(seen.values())) < now_ns - self._window_ns):
            seen.popitem(last=False)


class Owners:
    """Which live sessions own which output patterns, learned from NodeInfo samples and their
    envelopes' `source` (a session publishing NodeInfo for a node declares that node's outputs)."""

    MAX_PATTERNS = 4096

    def __init__(self) -> None:
        self._by_pattern: dict[str, frozenset[int]] = {}  # replaced, never mutated: read from two threads
        self._of: dict[str, frozenset[int]] = {}

    def learn(self, source: int, patterns: Iterable[str]) -> None:
        by_pattern = self._by_pattern
        new = {}
        for p in patterns:
            if source in by_pattern.get(p, ()) or len(by_pattern) + len(new) >= self.MAX_PATTERNS:
                continue
            try:
                topics.intersects(p, p)
            except MessageError:  # not a key expression: nothing owned
                continue
            new[p] = by_pattern.get(p, frozenset()) | {source}
        if new:
            self._by_pattern = {**by_pattern, **new}
            self._of = {}

    def of(self, topic: str) -> frozenset[int]:
        """The sessions owning `topic` (empty: not known)."""
        owners = self._of.get(topic)
        if owners is None:
            owners = frozenset().union(*(s for p, s in self._by_pattern.items() if topics.intersects(p, topic)))
            if len(self._of) >= self.MAX_PATTERNS:  # a flood of keys on a wildcard input
                self._of = {}
            self._of[topic] = owners
        return owners

    def judge(self, topic: str, source: int) -> Refusal | None:
        owners = self.of(topic)
        return Refusal.NOT_OWNER if owners and source not in owners else None


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """Everything a host needs to build one node: its class, seed, parameters, the document, and
    what its host refuses as inconsistent."""

    cls: type[Node]
    seed: int
    params: Any
    document: Any = None
    consistency: Consistency = Consistency()

    @property
    def name(self) -> str:
        return self.cls.name

    def host(self, bus: Bus) -> NodeHost:
        return NodeHost(self.cls, bus, seed=self.seed, params=self.params, document=self.document,
                        consistency=self.consistency)


class NodeHost:
    """Binds one node to a bus: subscribes its inputs, decodes, advances its clock, publishes outputs.

    Garbage payloads and handler faults are counted (published on the health topic), never fatal.
    Samples inconsistent with what the host has seen (a clock jump, a second answer, a publisher
    that does not own the topic: see `Consistency`) are refused and counted (Health.refused): the
    node never sees them and its clock does not move. `wall` is the clock a live host measures its
    waits with (the rig's idle time allowed on top of `max_clock_jump_s`)."""

    def __init__(
        self, node_cls: type[Node], bus: Bus, *, seed: int = 0, params: Any = None, document: Any = None,
        consistency: Consistency | None = None, wall: Clock | None = None,
    ) -> None:
        self.node_cls = node_cls
        self.bus = bus
        self.seed = int(seed)
        self.params = params if params is not None else node_cls.Params()
        self.clock = MessageClock()
        self.consistency = consistency if consistency is not None else Consistency()
        self.wall = wall if wall is not None else WallClock()
        self.stamps = StampGuard(self.consistency, self.clock)
        self.answers = AnswerGuard(self.consistency)
        self.owners = Owners()
        self.refusals: Counter[Refusal] = Counter()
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
        # who owns which topic: from every NodeInfo (as an input of the node's, or on the side); set before
        # subscribing, since a live sample may arrive (on the transport's thread) before __init__ returns
        self._info_is_input = any(topics.intersects(p, topics.NODE_INFO.key) for p in self.inputs)
        self._subs = [
            bus.subscribe(pattern, self._on_envelope, urgent=pattern in self.node.urgent_inputs)
            for pattern in self.inputs
        ]
        if not self._info_is_input:
            self._subs.append(bus.subscribe(topics.NODE_INFO.key, self._on_info))

    @property
    def refused(self) -> int:
        return sum(self.refusals.values())

    def _on_info(self, env: Envelope) -> None:
        if not env.source or env.schema and env.schema != topics.NODE_INFO.schema:  # in-process or replayed:
            return  # no session to own anything
        try:
            info = pb.NodeInfo.FromString(env.payload)
        except DecodeError:  # not the node's input: nothing to count it against
            return
        self.owners.learn(env.source, info.outputs)

    def _refusal(self, env: Envelope, topic: topics.Topic, msg: Message) -> Refusal | None:
        """Why `msg` is refused, or None after admitting it (the clock moves, the answer is remembered)."""
        refusal = self.owners.judge(env.topic, env.source)
        if refusal is not None:
            return refusal
        timed = not topic.wall_clock
        wall_ns = self.wall.now_ns() if env.source else None
        on_clock = env.topic == topics.CLOCK.key
        if timed:
            refusal = self.stamps.judge(env.stamp_ns, wall_ns=wall_ns, clock_topic=on_clock)
            if refusal is not None:
                return refusal
        key = answer_key(env.topic, msg)
        arrived_ns = max(self.clock.now_ns(), env.stamp_ns) if timed else self.clock.now_ns()
        refusal = self.answers.judge(key, arrived_ns)
        if refusal is not None:
            return refusal
        if timed:
            self.stamps.commit(env.stamp_ns, wall_ns=wall_ns, clock_topic=on_clock)
        self.answers.commit(key, arrived_ns)
        return None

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
        if self._info_is_input and env.source and topics.intersects(topics.NODE_INFO.key, env.topic):
            self.owners.learn(env.source, msg.outputs)
        refusal = self._refusal(env, topic, msg)
        if refusal is not None:
            self.refusals[refusal] += 1
            return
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
            refused=self.refused,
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
