"""How a scan document is stored in a recording (MCAP metadata), with nothing else imported: the
recorder stores the document text it is given without loading the rig's drivers and nodes."""

from __future__ import annotations

import tomllib
from pathlib import Path

from prospect_flow.errors import ConfigError

FORMAT = 1  # bump when the document's shape changes; recordings carry it
METADATA_NAME = "prospect.scan"  # the MCAP metadata record holding {"format", "document"}


def metadata_for(text: str) -> dict[str, dict[str, str]]:
    """The metadata record of one (resolved) document's TOML text."""
    return {METADATA_NAME: {"format": str(FORMAT), "document": text}}


def read_document_text(path: str | Path) -> str:
    """A document file's text, checked to be TOML (its keys are checked by whoever builds from it)."""
    path = Path(path)
    try:
        text = path.read_text()
        tomllib.loads(text)
    except FileNotFoundError as e:
        raise ConfigError(f"{path}: scan document not found") from e
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the scan document ({e})") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    return text
