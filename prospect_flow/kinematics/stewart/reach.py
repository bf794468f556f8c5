"""Reachable fraction of the Stewart workspace over a box of poses (paper §IV-A validation)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prospect_flow.kinematics.stewart.failures import LegStatus
from prospect_flow.kinematics.stewart.geometry import StewartGeometry
from prospect_flow.kinematics.stewart.ik import inverse_kinematics

__all__ = ["PoseBox", "WorkspaceReport", "workspace"]


@dataclass(frozen=True, slots=True)
class PoseBox:
    """Box of poses around ``center`` = (x, y, z, ψ, θ, φ) (m, rad) with per-axis ``half_width``."""

    center: tuple[float, float, float, float, float, float]
    half_width: tuple[float, float, float, float, float, float]

    @classmethod
    def paper_validation(cls, geometry: StewartGeometry) -> PoseBox:
        """The paper's validation box: z ± 20 mm about the geometry's neutral height, θ and φ ± 0.4 rad."""
        return cls((0.0, 0.0, geometry.neutral_height, 0.0, 0.0, 0.0), (0.0, 0.0, 0.020, 0.0, 0.4, 0.4))

    def sample(self, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """n uniform poses: translations (n, 3) m and Euler angles (n, 3) rad."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-1.0, 1.0, size=(n, 6))
        x = np.asarray(self.center) + u * np.asarray(self.half_width)
        return x[:, :3], x[:, 3:]


@dataclass(frozen=True, slots=True)
class WorkspaceReport:
    """Reachable fraction over a pose box and why the rest fail, fractions of ``n`` that sum to 1.

    A pose failing several checks counts under the first, in LegStatus order: no solution, the servo
    window, the horn ball joint, the platform ball joint, rod–rod, then rod–plate interference.
    """

    n: int
    reachable_fraction: float
    no_solution_fraction: float
    window_fraction: float
    ball_joint_horn_fraction: float
    ball_joint_platform_fraction: float
    rod_interference_fraction: float
    platform_interference_fraction: float
    standard_error: float


def workspace(
    geometry: StewartGeometry,
    box: PoseBox | None = None,
    *,
    n: int = 200_000,
    seed: int = 0,
) -> WorkspaceReport:
    """Fraction of n uniform random poses in ``box`` (default the paper's validation box) that IK reaches."""
    g = geometry
    box = box or PoseBox.paper_validation(g)
    t, e = box.sample(n, seed=seed)
    ik = inverse_kinematics(t, geometry=g, euler=e)
    frac = float(np.mean(ik.reachable))
    # the first failing check of each pose: the smallest non-zero status of its legs
    first = np.min(np.where(ik.leg_status == LegStatus.OK, 255, ik.leg_status), axis=-1)
    counts = np.bincount(first, minlength=256) / n

    def share(*statuses: LegStatus) -> float:
        return float(sum(counts[s] for s in statuses))

    return WorkspaceReport(
        n=n,
        reachable_fraction=frac,
        no_solution_fraction=share(LegStatus.NO_SOLUTION),
        window_fraction=share(LegStatus.BELOW_WINDOW, LegStatus.ABOVE_WINDOW),
        ball_joint_horn_fraction=share(LegStatus.BALL_JOINT_HORN),
        ball_joint_platform_fraction=share(LegStatus.BALL_JOINT_PLATFORM),
        rod_interference_fraction=share(LegStatus.ROD_INTERFERENCE),
        platform_interference_fraction=share(LegStatus.PLATFORM_INTERFERENCE),
        standard_error=math.sqrt(frac * (1.0 - frac) / n),
    )
