"""The paper's published figures the experiments are compared with (rad, m)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PAPER_KINEMATICS", "PAPER_SAM", "PaperKinematics", "PaperSam"]


@dataclass(frozen=True, slots=True)
class PaperSam:
    """One row of the paper's Table I: SAM to normal matching, mean, σ and range (rad)."""

    label: str
    mean: float
    std: float
    range: float


@dataclass(frozen=True, slots=True)
class PaperKinematics:
    """§IV-B, motion capture validation: position error (m) and quaternion error (rad), mean ± σ."""

    position_m: float
    position_std_m: float
    rotation_rad: float
    rotation_std_rad: float


# Table I of the paper, keyed by planner mode
PAPER_SAM = {
    "three-axis": PaperSam("Exclusively 3-axis viewpoint planning", 0.651, 0.088, 0.403),
    "no-rotation": PaperSam("Poor alignment to object surface normal", 0.350, 0.226, 0.783),
}
PAPER_KINEMATICS = PaperKinematics(3.73e-3, 3.10e-3, 0.036, 0.025)
