"""The paper's experiments on the simulated rig (`prospect experiment NAME`).

- ablation (ablation.py): boulder, checker and slab in every planner mode, SAM to normal matching (Table I).
- alignment (alignment.py): nominal vs lifted vs tilted probe over a ColorChecker patch (Fig. 7).
- kinematics (kinematics.py): random platform poses, commanded vs true pose (§IV-B).

Each has a `run_*` function returning a frozen result and a `format_*` function printing its table.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from prospect_flow.apps.experiments.ablation import AblationResult, format_ablation, run_ablation
from prospect_flow.apps.experiments.alignment import AlignmentResult, format_alignment, run_alignment
from prospect_flow.apps.experiments.kinematics import KinematicsResult, format_kinematics, run_kinematics
from prospect_flow.errors import ConfigError
from prospect_flow.runtime.outputs import staged_directory

__all__ = [
    "EXPERIMENTS",
    "AblationResult",
    "AlignmentResult",
    "Experiment",
    "KinematicsResult",
    "run",
    "run_ablation",
    "run_alignment",
    "run_kinematics",
]


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


@dataclass(frozen=True, slots=True)
class Experiment:
    """How to run one experiment (out dir, seed, quick, scan document or None) -> result, and print it."""

    run: Callable[[Path, int, bool, object], object]
    format: Callable[[object], str]


EXPERIMENTS: dict[str, Experiment] = {
    "ablation": Experiment(lambda out, seed, quick, doc: run_ablation(out, seed=seed, quick=quick, log=_log,
                                                                      document=doc), format_ablation),
    "alignment": Experiment(lambda out, seed, quick, doc: run_alignment(out, seed=seed, quick=quick, document=doc),
                            format_alignment),
    "kinematics": Experiment(lambda out, seed, quick, doc: run_kinematics(out, seed=seed, quick=quick, document=doc),
                             format_kinematics),
}


def run(name: str, *, out: Path, seed: int = 0, quick: bool = False, document=None, force: bool = False,
        inputs: Sequence[Path] = ()) -> int:
    """Run one experiment on the rig of `document` (a ScanDocument; None: the built-in one), print its
    table, return the exit code. Its files are written into a new directory beside `out` and moved into
    `out` when the experiment is complete (runtime.outputs.staged_directory); a non-empty `out` needs
    `force`, and no file may replace one of `inputs` (the document's file)."""
    experiment = EXPERIMENTS.get(name)
    if experiment is None:
        raise ConfigError(f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    out = Path(out)
    with staged_directory(out, inputs=inputs, force=force) as stage:
        result = experiment.run(stage, int(seed), bool(quick), document)
        text = experiment.format(result).replace(str(stage), str(out))  # the paths the files will have
    print(text)
    return 0
