"""How a scan document is stored in a recording (MCAP metadata), with nothing else imported: the
recorder stores the document text it is given without loading the rig's drivers and nodes."""

from __future__ import annotations

from pathlib import Path

from prospect_flow.runtime.config import parse_toml, read_config_text

FORMAT = 1  # bump when the document's shape changes; recordings carry it
METADATA_NAME = "prospect.scan"  # the MCAP metadata record holding {"format", "document"}


def metadata_for(text: str) -> dict[str, dict[str, str]]:
    """The metadata record of one (resolved) document's TOML text."""
    return {METADATA_NAME: {"format": str(FORMAT), "document": text}}


def read_document_text(path: str | Path) -> str:
    """A document file's text, checked to be TOML (its keys are checked by whoever builds from it);
    a file that is missing, unreadable, not UTF-8 or not TOML is a one-line ConfigError naming it."""
    text = read_config_text(path, what="scan document")
    parse_toml(text, source=str(path))
    return text


def stored_scan_id(metadata: dict, *, source: str = "the recording") -> str:
    """The scan id of the document a recording's metadata stores ("" when it stores none); a stored document
    that is not TOML is a one-line ConfigError naming `source`."""
    text = metadata.get(METADATA_NAME, {}).get("document", "")
    if not text:
        return ""
    section = parse_toml(text, source=f"{source}'s scan document").get("scan", {})
    return str(section.get("id", "")) if isinstance(section, dict) else ""
