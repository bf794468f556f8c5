"""Why a Stewart pose or servo goal is refused: one status per leg, every failing leg reported at once."""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from prospect_flow.errors import UnreachablePoseError

__all__ = ["LegFailure", "LegStatus", "StewartUnreachableError"]


class LegStatus(enum.IntEnum):
    """Why one leg of one pose is (un)reachable; a leg failing several checks reports the first here."""

    OK = 0
    NO_SOLUTION = 1  # |C| / sqrt(A² + B²) > 1: the rod cannot reach the horn circle
    BELOW_WINDOW = 2  # α below the servo window
    ABOVE_WINDOW = 3  # α above the servo window
    BALL_JOINT_HORN = 4  # the rod leaves the horn pin's normal plane by more than the rod end allows
    BALL_JOINT_PLATFORM = 5  # the same at the platform anchor's pin
    ROD_INTERFERENCE = 6  # the rod touches another rod
    PLATFORM_INTERFERENCE = 7  # the rod touches the platform plate


@dataclass(frozen=True, slots=True)
class LegFailure:
    """One failing leg: pose index in the batch, leg number 1..6, reason and the offending value.

    ``value`` is |C|/sqrt(A²+B²) (NO_SOLUTION), α rad (window), the misalignment rad (ball joints)
    or the clearance m, negative when overlapping (interference); ``limit`` the misalignment limit
    rad or the rod diameter m (rod interference); ``other`` the leg touched (rod interference).
    """

    pose: tuple[int, ...]
    leg: int
    status: LegStatus
    value: float
    limit: float = math.nan
    other: int = 0

    def describe(self) -> str:
        where = f"pose {self.pose} leg {self.leg}: " if self.pose else f"leg {self.leg}: "
        status = self.status
        if status is LegStatus.NO_SOLUTION:
            return f"{where}no solution, |C|/sqrt(A²+B²) = {self.value:.4f} > 1"
        if status in (LegStatus.BALL_JOINT_HORN, LegStatus.BALL_JOINT_PLATFORM):
            end = "horn" if status is LegStatus.BALL_JOINT_HORN else "platform"
            return (
                f"{where}{end} ball joint at {math.degrees(self.value):.1f}° > "
                f"{math.degrees(self.limit):.4g}° limit"
            )
        if status is LegStatus.ROD_INTERFERENCE:
            return (
                f"{where}rod touches rod {self.other}, axes {(self.value + self.limit) * 1e3:.2f} mm apart "
                f"< {self.limit * 1e3:.4g} mm rod diameter"
            )
        if status is LegStatus.PLATFORM_INTERFERENCE:
            return f"{where}rod touches the platform plate, {-self.value * 1e3:.2f} mm overlap"
        if not math.isfinite(self.value):
            return f"{where}angle is {self.value}"
        side = "below" if status is LegStatus.BELOW_WINDOW else "above"
        return f"{where}α = {math.degrees(self.value):.2f}° {side} the servo window"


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
