"""A scan document wired into processes: the node specs it describes, the in-process and the
multi-process groups that run them with a recorder, and reprocessing a recording from the document
it holds. This is where the document is resolved once and handed to every process."""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from prospect_flow.errors import ConfigError
from prospect_flow.rig.document import ScanDocument, document_from_recording
from prospect_flow.runtime.node import NodeSpec, load_node
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.runtime.recording.recorder import RecordConfig
from prospect_flow.runtime.replay import ReprocessResult, reprocess
from prospect_flow.runtime.supervisor import InProcessGroup, NodeLaunch, ProcessGroup

CLI = (sys.executable, "-m", "prospect_flow")  # what a child process runs: `prospect ...`
DOCUMENT_FILE = "scan.toml"


def node_specs(doc: ScanDocument, names: Sequence[str] | None = None, *, seed: int | None = None) -> list[NodeSpec]:
    """The nodes `names` (default: every node of the document) as the document configures them."""
    run_seed = doc.seed if seed is None else int(seed)
    return [NodeSpec(load_node(n), run_seed, doc.node(n).params, doc) for n in (names or doc.names())]


def in_process(doc: ScanDocument, recording: Path) -> InProcessGroup:
    """Recorder and every node of `doc` on one deterministic in-process bus."""
    doc = doc.resolved()
    return InProcessGroup(RecordConfig(recording, metadata=doc.metadata()), node_specs(doc))


def write_document(doc: ScanDocument, directory: Path) -> Path:
    from prospect_flow.runtime.outputs import write_atomic

    path = directory / DOCUMENT_FILE
    write_atomic(path, doc.to_toml().encode(), force=True)  # a symlink there is replaced, never followed
    return path


def processes(
    doc: ScanDocument,
    recording: Path,
    *,
    log=print,
    connect: str | None = None,
    prefixes: Mapping[str, Sequence[str]] | None = None,
    zenoh_config: Path | None = None,
    ready_s: float = 60.0,
) -> ProcessGroup:
    """The recorder and every local node of `doc` in its own process over Zenoh, each reading the
    resolved document written beside the recording (`scan.toml`); nodes on other hosts (`host` in
    their table) are waited for, up to `ready_s`, with the command that starts each printed."""
    path = write_document(doc.resolved(), recording.parent)
    args = ("--config", str(path))
    launches = [NodeLaunch(e.name, args) for e in doc.nodes if e.local]
    remote = [(NodeLaunch(e.name, ("--config", DOCUMENT_FILE)), e.host) for e in doc.nodes if not e.local]
    return ProcessGroup(recording, launches, cli=CLI, recorder_args=("--document", str(path)), log=log,
                        connect=connect, prefixes=prefixes, zenoh_config=zenoh_config, remote=remote, ready_s=ready_s)


@dataclass(frozen=True, slots=True)
class Reprocessed:
    result: ReprocessResult
    document: ScanDocument


def reprocess_recording(
    src: Path,
    dst: Path,
    names: Sequence[str],
    *,
    overrides: Mapping[str, Mapping[str, str]] | None = None,
    seed: int | None = None,
    force: bool = True,
) -> Reprocessed:
    """Rebuild `names` from the scan document `src` holds (plus `--set` overrides) and reprocess into `dst`
    (an existing one is replaced unless `force` is False)."""
    with RecordingReader(src) as reader:
        doc = document_from_recording(reader.metadata(), source=str(src))
    missing = [n for n in names if n not in doc.names()]
    if missing:
        raise ConfigError(f"--nodes {','.join(missing)}: not in the recording's scan "
                          f"(nodes: {', '.join(doc.names())})")
    doc = doc.with_overrides(overrides).resolved() if overrides else doc
    specs = node_specs(doc, names, seed=seed)
    return Reprocessed(reprocess(src, dst, specs, metadata=doc.metadata(), force=force), doc)
