"""The scan document: one TOML file that says what a scan is.

    [scan]                      id, seed
    [nodes.NAME]                one table per node that runs, in launch order: its parameters, and
                                `host` (where it runs; "local", the default, means `prospect scan` starts it)
    [servo] [tof_lamp] [spectrometer] [arm]
                                each device's backend and settings (prospect_flow.rig.config)
    [stewart]                   the platform geometry and servo calibration
    [sim]                       the simulated world behind every `sim` backend
    [emulator]                  hardware-in-the-loop: the rig's hardware emulated on that world

`prospect scan` builds everything from it (the built-in default: the simulated boulder), writes the
resolved document — every key, defaults filled in — beside the recording and into it (MCAP metadata
`prospect.scan`), and `replay --nodes`, `check` and the experiments rebuild from the recording alone.
Every consumer of the geometry takes it from here. Unknown keys, wrong types, values outside their
bounds (every size, time and count has one) and two devices on one port are ConfigErrors naming the key
path; a file that is no readable UTF-8 TOML (a directory, a FIFO, a device, too large) one naming the file.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prospect_flow.errors import ConfigError, RecordingError
from prospect_flow.rig.config import RigConfig
from prospect_flow.rig.stored import FORMAT, METADATA_NAME, metadata_for
from prospect_flow.runtime.config import Bound, config_from_mapping, config_to_mapping, parse_toml, read_toml
from prospect_flow.runtime.node import Node, NodeHost, load_node

__all__ = [
    "FORMAT",
    "METADATA_NAME",
    "CORE_NODES",
    "DEFAULT_NODES",
    "DEVICE_NODES",
    "NodeEntry",
    "ScanDocument",
    "ScanSection",
    "default_document",
    "default_nodes",
    "document_from_recording",
    "load_document",
]

CORE_NODES = ("kinematics", "planner", "calibrator", "annotator", "sequencer")
DEVICE_NODES = ("servo", "tof_lamp", "spectrometer", "arm", "camera")
DEFAULT_NODES = ("sim", *CORE_NODES)  # every device simulated: one `sim` node holds the world
LOCAL = "local"
_RIG_SECTIONS = (*DEVICE_NODES, "stewart", "sim", "emulator")
MAX_SCAN_ID = 200


@dataclass(frozen=True, slots=True)
class ScanSection:
    """`[scan]`: the scan's id (every message's header.scan_id) and the run seed."""

    id: str = "scan"
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.id) > MAX_SCAN_ID:
            raise ConfigError(f"id: at most {MAX_SCAN_ID} characters (it is in every message header), "
                              f"got {len(self.id)}")
        Bound(0, 2**63 - 1, why="TOML integers are 64-bit").check("seed", self.seed)


@dataclass(frozen=True, slots=True)
class NodeEntry:
    """One `[nodes.NAME]` table: the node's parameters (its Params dataclass) and where it runs."""

    name: str
    params: Any
    host: str = LOCAL

    @property
    def local(self) -> bool:
        return self.host == LOCAL


@dataclass(frozen=True, slots=True)
class ScanDocument:
    scan: ScanSection = field(default_factory=ScanSection)
    nodes: tuple[NodeEntry, ...] = ()
    rig: RigConfig = field(default_factory=RigConfig)

    # --- reading ------------------------------------------------------------------------------
    @classmethod
    def from_mapping(cls, doc: Mapping[str, object], *, only: Sequence[str] | None = None) -> ScanDocument:
        """From a parsed TOML table. Without a `[nodes]` table the default nodes for the rig run with
        their defaults (`default_nodes`), so a rig file alone is a scan document."""
        if not isinstance(doc, Mapping):
            raise ConfigError(f"scan document: expected a table, got {type(doc).__name__}")
        known = ("scan", "nodes", *_RIG_SECTIONS)
        unknown = sorted(set(doc) - set(known))
        if unknown:
            raise ConfigError(f"{unknown[0]}: unknown section (known: {', '.join(known)})")
        scan = config_from_mapping(ScanSection, doc.get("scan", {}), section="scan")
        rig = RigConfig.from_mapping({k: v for k, v in doc.items() if k in _RIG_SECTIONS})
        tables = doc.get("nodes")
        if tables is None:
            tables = {name: {} for name in default_nodes(rig)}
        if not isinstance(tables, Mapping):
            raise ConfigError(f"nodes: expected tables [nodes.NAME], got {type(tables).__name__}")
        nodes = tuple(_node_entry(name, table) if only is None or name in only else _unchecked(name, table)
                      for name, table in tables.items())
        return cls(scan, nodes, rig)

    @classmethod
    def from_toml(cls, text: str, *, source: str = "scan document", only: Sequence[str] | None = None
                  ) -> ScanDocument:
        """`only`: check (and import) just these nodes' parameters, keeping the others' tables as
        written: a node process reads the document `prospect scan` already checked whole."""
        doc = parse_toml(text, source=source)
        try:
            return cls.from_mapping(doc, only=only)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from e

    # --- writing ------------------------------------------------------------------------------
    def to_mapping(self) -> dict:
        """The resolved document: every key of every section, defaults filled in."""
        out: dict = {"scan": config_to_mapping(self.scan), "nodes": {}}
        for entry in self.nodes:
            table = _table(entry.params)
            if not entry.local:
                table["host"] = entry.host
            out["nodes"][entry.name] = table
        out.update(self.rig.to_mapping())
        return out

    def to_toml(self) -> str:
        import tomli_w

        header = f"# prospect scan document, format {FORMAT} (resolved: every key, defaults filled in)\n"
        return header + tomli_w.dumps(self.to_mapping())

    def resolved(self, *, only: Sequence[str] | None = None) -> ScanDocument:
        """The document as every process will read it: parsed back from its own TOML, so a live
        process, an in-process run and a replay all see the same values, bit for bit."""
        return ScanDocument.from_toml(self.to_toml(), source="resolved scan document", only=only)

    # --- using --------------------------------------------------------------------------------
    @property
    def seed(self) -> int:
        return self.scan.seed

    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.nodes)

    def node(self, name: str) -> NodeEntry:
        for entry in self.nodes:
            if entry.name == name:
                return entry
        raise ConfigError(f"nodes.{name}: this scan has no such node (nodes: {', '.join(self.names()) or 'none'})")

    def with_nodes(self, names: Sequence[str]) -> ScanDocument:
        """The same document running `names` (existing tables kept, new ones with defaults)."""
        have = {e.name: e for e in self.nodes}
        return dataclasses.replace(self, nodes=tuple(have.get(n) or _node_entry(n, {}) for n in names))

    def with_overrides(self, overrides: Mapping[str, Mapping[str, str]]) -> ScanDocument:
        """`--set NODE.KEY=VALUE` applied (VALUE as TOML, or a bare string), checked like the file."""
        nodes = []
        for entry in self.nodes:
            sets = overrides.get(entry.name)
            if not sets:
                nodes.append(entry)
                continue
            table = {**_table(entry.params), **{k: _toml_value(v) for k, v in sets.items()}}
            nodes.append(_node_entry(entry.name, {**table, "host": entry.host}))
        unknown = sorted(set(overrides) - set(self.names()))
        if unknown:
            raise ConfigError(f"--set {unknown[0]}.*: no node {unknown[0]!r} in this scan "
                              f"(nodes: {', '.join(self.names())})")
        return dataclasses.replace(self, nodes=tuple(nodes))

    def with_scan(self, **changes: object) -> ScanDocument:
        return dataclasses.replace(self, scan=dataclasses.replace(self.scan, **changes))

    def host(self, name: str, bus, *, seed: int | None = None) -> NodeHost:
        """Host node `name` on `bus` with its parameters and this document."""
        entry = self.node(name)
        return NodeHost(load_node(name), bus, seed=self.seed if seed is None else seed, params=entry.params,
                        document=self)

    def metadata(self) -> dict[str, dict[str, str]]:
        """What goes into every recording of this scan (MCAP metadata)."""
        return metadata_for(self.to_toml())


def default_nodes(rig: RigConfig) -> tuple[str, ...]:
    """The nodes a rig scans with: one node per hardware device (servo, tof_lamp, spectrometer, arm,
    camera) on its backend, one `sim` node holding every simulated device on one world, then the core
    nodes."""
    if rig.emulator.enabled:  # the emulator holds the one world: each device, simulated or not, is its own node
        return (*DEVICE_NODES, *CORE_NODES)
    hardware = tuple(d for d in DEVICE_NODES if rig.section(d).backend.value != "sim")
    simulated = len(hardware) < len(DEVICE_NODES)
    return (*hardware, *(("sim",) if simulated else ()), *CORE_NODES)


def _node_entry(name: str, table: object) -> NodeEntry:
    if not isinstance(table, Mapping):
        raise ConfigError(f"nodes.{name}: expected a table of parameters, got {table!r}")
    try:
        cls: type[Node] = load_node(name)
    except ConfigError as e:
        raise ConfigError(f"nodes.{name}: {e}") from e
    values = dict(table)
    host = values.pop("host", LOCAL)
    if not isinstance(host, str) or not host:
        raise ConfigError(f"nodes.{name}.host: expected a host name ('local': started by prospect scan), "
                          f"got {host!r}")
    return NodeEntry(name, config_from_mapping(cls.Params, values, section=f"nodes.{name}"), host)


@dataclass(frozen=True, slots=True)
class UncheckedParams:
    """A node's table read but not checked (see ScanDocument.from_toml `only`); written back as read."""

    table: Mapping[str, object]


def _unchecked(name: str, table: object) -> NodeEntry:
    if not isinstance(table, Mapping):
        raise ConfigError(f"nodes.{name}: expected a table of parameters, got {table!r}")
    values = dict(table)
    host = values.pop("host", LOCAL)
    return NodeEntry(name, UncheckedParams(values), host if isinstance(host, str) and host else LOCAL)


def _table(params: object) -> dict:
    return dict(params.table) if isinstance(params, UncheckedParams) else config_to_mapping(params)


def _toml_value(raw: str) -> object:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw  # a bare word: a string
    except RecursionError:
        raise ConfigError(f"--set value {raw[:40]!r}...: arrays or tables nested too deeply") from None


def load_document(path: str | Path, *, only: Sequence[str] | None = None) -> ScanDocument:
    """Read and check a scan document (or a rig file: the default nodes then run on that rig)."""
    path = Path(path)
    doc = read_toml(path, what="scan document")
    try:
        return ScanDocument.from_mapping(doc, only=only)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from e


def default_document() -> ScanDocument:
    """The built-in scan: the simulated boulder at the paper's sparse settings, every device simulated."""
    from prospect_flow.sim.config import SimRigConfig

    doc = ScanDocument(ScanSection("boulder-arm-assisted-0", 0), rig=RigConfig(sim=SimRigConfig(scene="boulder")))
    return doc.with_nodes(DEFAULT_NODES)


def document_from_recording(metadata: Mapping[str, Mapping[str, str]], *, source: str) -> ScanDocument:
    """The scan document a recording holds; a clear error for recordings made before it existed."""
    record = metadata.get(METADATA_NAME)
    if record is None:
        raise RecordingError(
            f"{source} holds no scan document (MCAP metadata {METADATA_NAME!r}): it was recorded before "
            f"prospect_flow 0.2 (scan document format {FORMAT}), so its nodes cannot be rebuilt from it; "
            "`prospect replay FILE` (re-publishing) and `prospect info` still read it, or re-record the scan"
        )
    fmt = record.get("format", "")
    if fmt != str(FORMAT):
        raise RecordingError(f"{source}: scan document format {fmt!r}, this prospect_flow reads format {FORMAT}")
    return ScanDocument.from_toml(record.get("document", ""), source=f"{source}: scan document")


def node_document(ctx) -> ScanDocument:
    """The scan document a node was hosted with; a ConfigError if the host gave none."""
    doc = ctx.document
    if not isinstance(doc, ScanDocument):
        raise ConfigError(f"node {ctx.name} needs the scan document (its rig and geometry); host it with "
                          "ScanDocument.host() or `prospect node NAME --config SCAN.toml`")
    return doc
