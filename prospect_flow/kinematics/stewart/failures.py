"""Why a Stewart pose or servo goal is refused: one status per leg, every failing leg reported at once."""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from prospect_flow.errors import UnreachablePoseError

__all__ = ["LegFailure", "LegStatus", "StewartUnreachableError"]


class LegStatus(enum.IntEnum):
    """Why one leg of one pose is (un)reachable."""

    OK = 0
    NO_SOLUTION = 1  # |C| / sqrt(A² + B²) > 1: the rod cannot reach the horn circle
    BELOW_WINDOW = 2  # α below the servo window
    ABOVE_WINDOW = 3  # α above the servo window


@dataclass(frozen=True, slots=True)
class LegFailure:
    """One failing leg: pose index in the batch, leg number 1..6, reason and the offending value."""

    pose: tuple[int, ...]
    leg: int
    status: LegStatus
    value: float

    def describe(self) -> str:
        where = f"pose {self.pose} " if self.pose else ""
        if self.status is LegStatus.NO_SOLUTION:
            return f"{where}leg {self.leg}: no solution, |C|/sqrt(A²+B²) = {self.value:.4f} > 1"
        if not math.isfinite(self.value):
            return f"{where}leg {self.leg}: angle is {self.value}"
        side = "below" if self.status is LegStatus.BELOW_WINDOW else "above"
        return f"{where}leg {self.leg}: α = {math.degrees(self.value):.2f}° {side} the servo window"


class StewartUnreachableError(UnreachablePoseError):
    """An unreachable Stewart pose or servo goal; ``failures`` lists every failing leg."""

    def __init__(self, message: str, failures: tuple[LegFailure, ...]) -> None:
        super().__init__(message)
        self.failures = failures

    @classmethod
    def listing(cls, headline: str, failures: Sequence[LegFailure], *, limit: int = 24) -> StewartUnreachableError:
        """The error for ``failures``: the headline, then the first ``limit`` legs described."""
        lines = [f.describe() for f in failures[:limit]]
        if len(failures) > limit:
            lines.append(f"... and {len(failures) - limit} more")
        return cls(f"{headline}: " + "; ".join(lines), tuple(failures))
