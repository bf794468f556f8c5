"""The paper's experiments on the simulated rig (`prospect experiment NAME`)."""

from __future__ import annotations

from pathlib import Path

from prospect_flow.errors import ConfigError


def run(name: str, *, out: Path, seed: int = 0, quick: bool = False) -> int:
    """Run one experiment, print its table, return the exit code."""
    raise ConfigError(f"experiment {name!r} is not implemented yet")
