"""Safe arm motions between viewpoints: retreat along the probe axis, transit, approach along the next.

A move from one viewpoint to the next goes through via poses of the arm's tool frame (the Stewart
base, z toward the object): back off along the current probe axis to `standoff_m`, transit to the
next viewpoint's stand-off, where the platform takes the next viewpoint's pose, then come in along
its axis (the sequencer's two arm moves around the platform's). If that transit is not clear, the path rises to
`safe_z_m` (above the object) for the transit instead. Every segment is checked at a step of at most
`step_m` of translation and `step_rad` of rotation by `clearance(translations (n, 3), rotations (n, 3, 3),
state) -> ((n,) m, state)` (the end effector's and arm's distance to the object and the table, a whole
segment's poses at once); a path is kept only if it stays at least `clearance_m` away everywhere, the
target included. `state` is what the check carries from one pose to the next along a path and from a
path into the next — the arm's joints, which a Cartesian move takes from where the last one left them:
`clearance` gets the state at a segment's first pose and gives back the state at its last.

    path = safe_path(previous, target, clearance=lambda t, r, q: (..., q), config=MotionConfig(), state=q0)
    if path is None: ...  # no clear path: the viewpoint is dropped
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from prospect_flow.errors import ConfigError

if TYPE_CHECKING:
    from prospect_flow.kinematics.collision import EndEffectorBodies, ObjectOccupancy
    from prospect_flow.kinematics.stewart import StewartGeometry
    from prospect_flow.planning.viewpoints import ViewpointPlan

__all__ = [
    "MotionConfig", "PathCheck", "Route", "check_segment", "plan_route", "route", "safe_path", "segment_poses",
]

Pose = tuple[np.ndarray, np.ndarray]  # translation (3,) m, rotation (3, 3), arm base frame
Clearance = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (n, 3) m, (n, 3, 3) -> (n,) m
# (n, 3) m, (n, 3, 3), the state at the first pose -> (n,) m, the state at the last (module docstring)
Chained = Callable[[np.ndarray, np.ndarray, Any], tuple[np.ndarray, Any]]


@dataclass(frozen=True, slots=True)
class MotionConfig:
    standoff_m: float = 0.05  # how far back along the probe axis the arm retreats before a transit
    safe_z_m: float | None = None  # transit height when the direct one is blocked (None: above the object + standoff)
    clearance_m: float = 0.005
    step_m: float = 0.005  # the check step: at most 5 mm between checked poses
    step_rad: float = 0.05
    jump_rad: float = 0.5  # the most a joint may turn between two checked poses: more is a flip (a singularity)

    def __post_init__(self) -> None:
        for name in ("standoff_m", "step_m", "step_rad", "jump_rad"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if not self.clearance_m >= 0:
            raise ConfigError(f"clearance_m: must not be negative, got {self.clearance_m!r}")


@dataclass(frozen=True, slots=True)
class PathCheck:
    """The closest a checked path came (m) and where (the segment index, the fraction along it)."""

    min_clearance_m: float
    segment: int
    fraction: float
    checked: int  # poses checked


def segment_poses(a: Pose, b: Pose, *, step_m: float, step_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The poses checked along the straight segment a → b — translations (n+1, 3), rotations (n+1, 3, 3)
    (the rotation turning about one axis at a constant rate: the geodesic, as a slerp) and the fractions
    along it (n+1,), a and b included, at most `step_m` and `step_rad` apart."""
    import pinocchio as pin

    from prospect_flow.kinematics.rotations import rotvec_to_matrix

    length = float(np.linalg.norm(b[0] - a[0]))
    turn_vec = pin.log3(a[1].T @ b[1])  # in a's frame: R(f) = R_a exp(f [w]) (pinocchio's log: robust near π)
    turn = float(np.linalg.norm(turn_vec))
    n = max(1, math.ceil(length / step_m), math.ceil(turn / step_rad))
    f = np.linspace(0.0, 1.0, n + 1)
    rotations = a[1] @ rotvec_to_matrix(f[:, None] * turn_vec) if turn > 1e-12 else np.repeat(a[1][None], n + 1,
                                                                                                 axis=0)
    return a[0] + f[:, None] * (b[0] - a[0]), rotations, f


def check_segment(
    a: Pose, b: Pose, clearance: Clearance, *, step_m: float, step_rad: float
) -> tuple[float, float, int]:
    """(min clearance m, fraction where, poses checked) along the straight segment a → b (segment_poses)."""
    translations, rotations, f = segment_poses(a, b, step_m=step_m, step_rad=step_rad)
    d = np.asarray(clearance(translations, rotations), dtype=float)
    k = int(np.argmin(d))  # the first of the closest
    return float(d[k]), float(f[k]), len(f)


def _check(poses: Sequence[Pose], clearance: Chained, config: MotionConfig, state: Any) -> tuple[PathCheck, Any]:
    """The check of the path through `poses` from `state` at the first, and the state at the last."""
    best = PathCheck(math.inf, -1, 0.0, 0)
    checked = 0
    for i in range(len(poses) - 1):
        translations, rotations, f = segment_poses(poses[i], poses[i + 1], step_m=config.step_m,
                                                   step_rad=config.step_rad)
        d, state = clearance(translations, rotations, state)
        k = int(np.argmin(d))  # the first of the closest
        checked += len(f)
        if d[k] < best.min_clearance_m:
            best = PathCheck(float(d[k]), i, float(f[k]), 0)
        if d[k] < config.clearance_m:
            break  # blocked: no need to look further
    return PathCheck(best.min_clearance_m, best.segment, best.fraction, checked), state


def _backed_off(pose: Pose, distance: float) -> Pose:
    t, r = pose
    return t - distance * r[:, 2], r  # tool z points at the object: back off against it


def safe_path(
    previous: Pose | None, target: Pose, *, clearance: Chained, config: MotionConfig, top_z_m: float,
    arriving: Chained | None = None, reachable: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    state: Any = None,
) -> tuple[list[Pose], PathCheck, Any] | None:
    """Via poses (before `target`, the last one its stand-off) of a clear path from `previous` (None:
    the arm comes from above, out of the object's space), the check of it and the state at `target`;
    None if neither the direct nor the high transit is clear. `top_z_m`: the tool height that clears
    the object, for the default transit height. `clearance` checks the path to the stand-off from
    `state` at its start, `arriving` (default the same) the final approach from the stand-off, from
    the state the transit left: the platform takes the target's pose at the stand-off."""
    arriving = arriving or clearance
    safe_z = config.safe_z_m if config.safe_z_m is not None else top_z_m + config.standoff_m
    approach = _backed_off(target, config.standoff_m)
    candidates: list[list[Pose]] = []
    if previous is not None:
        retreat = _backed_off(previous, config.standoff_m)
        candidates.append([retreat, approach])
        up_from = (np.array([*retreat[0][:2], max(safe_z, retreat[0][2])]), retreat[1])
        up_to = (np.array([*approach[0][:2], max(safe_z, approach[0][2])]), approach[1])
        candidates.append([retreat, up_from, up_to, approach])
        start: Pose | None = previous
    else:
        start = None
        candidates.append([(np.array([*approach[0][:2], max(safe_z, approach[0][2])]), approach[1]), approach])
    for via in candidates:
        if reachable is not None and not all(reachable(t, r) for t, r in via):
            continue  # the arm cannot stand at a via pose (`reachable`: its IK)
        poses = [start, *via] if start is not None else via
        check, there = _check(poses, clearance, config, state)
        if check.min_clearance_m < config.clearance_m:
            continue
        final, end = _check([approach, target], arriving, config, there)  # from where this transit leaves the arm
        if final.min_clearance_m < config.clearance_m:
            continue
        worst = check if check.min_clearance_m <= final.min_clearance_m else final
        return via, PathCheck(worst.min_clearance_m, worst.segment, worst.fraction, check.checked + final.checked), end
    return None


@dataclass(frozen=True, slots=True)
class Route:
    """The viewpoints in visiting order with the via poses into each: ``order`` (K,) indices of the
    viewpoints kept, ``paths`` their via poses (before the viewpoint's own pose), ``blocked`` the
    indices no clear path reaches."""

    order: tuple[int, ...]
    paths: tuple[tuple[Pose, ...], ...]
    blocked: tuple[int, ...]
    checked: int  # poses checked along all paths


def route(
    tool_poses: Sequence[Pose],
    clearance_at: Callable[[int, np.ndarray, np.ndarray, Any], tuple[np.ndarray, Any]],
    *,
    config: MotionConfig,
    top_z_m: float,
    order: Sequence[int] | None = None,
    reachable: Callable[[np.ndarray, np.ndarray], bool] | None = None,
    settling: Callable[[int, int, Pose], float] | None = None,
    state: Any = None,
) -> Route:
    """Connect the viewpoints (their arm tool poses) in `order` (default: as given) with safe paths.

    `clearance_at(k, translations, rotations, state)`: the clearances (m) with the tool there while the
    platform holds viewpoint k's pose (the pose it settled at, for the move away from k; -1 before the
    first, the neutral pose), and the state at the last pose; at the stand-off the platform takes the
    next viewpoint's pose for the approach. The state is carried along the route: `state` before the
    first path, then the one each kept path leaves at its viewpoint.
    `settling(k, i, stand_off)`: the least clearance (m) while the platform moves from viewpoint k's
    pose to viewpoint i's with the tool at i's stand-off (-inf: it cannot go straight there; None: not
    checked).
    A viewpoint no clear path reaches from the last one kept is blocked and skipped."""
    sequence = list(range(len(tool_poses))) if order is None else [int(i) for i in order]
    kept: list[int] = []
    paths: list[tuple[Pose, ...]] = []
    blocked: list[int] = []
    checked = 0
    for i in sequence:
        previous = kept[-1] if kept else -1
        start = tool_poses[previous] if kept else None
        found = safe_path(start, tool_poses[i], clearance=lambda t, r, q, k=previous: clearance_at(k, t, r, q),
                          arriving=lambda t, r, q, k=i: clearance_at(k, t, r, q), config=config, top_z_m=top_z_m,
                          reachable=reachable, state=state)
        if found is not None and settling is not None and settling(previous, i, found[0][-1]) < config.clearance_m:
            found = None  # the platform's own move at the stand-off would come too close, or cannot be made
        if found is None:
            blocked.append(i)
            continue
        via, check, state = found
        checked += check.checked
        kept.append(i)
        paths.append(tuple(via))
    return Route(tuple(kept), tuple(paths), tuple(blocked), checked)


def plan_route(
    plan: ViewpointPlan,
    occupancy: ObjectOccupancy,
    bodies: EndEffectorBodies,
    geometry: StewartGeometry,
    *,
    config: MotionConfig,
    top_z_m: float,
    travel: bool = True,
) -> Route:
    """The route of a plan's kept viewpoints: in travel order (`travel`; else the plan's), each with a
    clear path from the one before, the platform holding the pose it settled at (neutral before the
    first), and the platform's own move at each stand-off clear too and one the kinematics node makes
    (its straight path inside the workspace: else the viewpoint is blocked). Every
    checked pose is checked with the arm there: its joints as a Cartesian move takes them — the UR3's
    closed-form IK, each solution nearest the one before, from home before the first path and then from where the route
    left the arm (the joints a path ends with at its viewpoint are those the next starts from) — and
    its links' collision hulls. A pose the arm cannot reach, or where a joint turns more than
    `config.jump_rad` since the pose checked before (the arm flipping its configuration near a
    singularity: where it goes in between is not what was checked), blocks the path."""
    from prospect_flow.kinematics.arm import UR3_HOME_RAD
    from prospect_flow.kinematics.chain import tool_rotation
    from prospect_flow.kinematics.collision import clearance, clearances
    from prospect_flow.kinematics.rotations import Pose as RigidPose
    from prospect_flow.kinematics.stewart import neutral_pose
    from prospect_flow.kinematics.stewart.path import path_reachable
    from prospect_flow.planning.ordering import travel_order
    from prospect_flow.planning.viewpoints import arm_model

    tools = [(plan.arm_positions_m[i], tool_rotation(plan.arm_rotations[i])) for i in range(len(plan))]
    if not tools:
        return Route((), (), (), 0)
    order = travel_order(np.array([t for t, _ in tools]), np.array([r for _, r in tools])) if travel else None
    platforms = [RigidPose(plan.stewart_translations_m[i], plan.stewart_rotations[i]) for i in range(len(plan))]
    neutral = RigidPose(*neutral_pose(geometry=geometry))
    horizon = config.clearance_m + 1e-3  # exact below it: enough to decide
    arm = arm_model()

    def clearance_at(k: int, translations: np.ndarray, rotations: np.ndarray, q0: np.ndarray):
        platform = platforms[k] if k >= 0 else neutral
        qs, reached = arm.solve_along(translations, rotations, q0)
        # a segment's first pose is where the state was taken (the last one's end; home before the first path)
        steps = np.concatenate([[0.0], np.abs(np.diff(qs, axis=0)).max(axis=1)])
        # the first pose the arm cannot reach, or reaches by a flip, and every one after it: blocked
        ok = np.logical_and.accumulate(reached & (steps <= config.jump_rad))
        got = clearances(occupancy, bodies, translations, rotations, platform, horizon_m=horizon,
                         arm_links=arm.links_many(qs))
        return np.where(ok, [c.distance_m for c in got], -np.inf), qs[-1]

    def held_clear(stand_off: Pose, a: RigidPose, b: RigidPose) -> float:
        # the servos' path approximated by the pose's: translation and rotation (geodesic) at a constant rate
        d, _, _ = check_segment((a.translation, a.rotation), (b.translation, b.rotation),
                                lambda ts, rs: np.array([clearance(occupancy, bodies, RigidPose(*stand_off),
                                                                   RigidPose(t, r), horizon_m=horizon).distance_m
                                                         for t, r in zip(ts, rs, strict=True)]),
                                step_m=config.step_m, step_rad=config.step_rad)
        return d

    def straight(a: RigidPose, b: RigidPose) -> bool:  # the kinematics node refuses a path that is not
        return path_reachable((a.translation, a.rotation), (b.translation, b.rotation), geometry).reachable

    def settling(k: int, i: int, stand_off: Pose) -> float:
        """The least clearance of the platform's straight move from k's pose to i's, a path the kinematics
        node takes (inside the workspace and on one IK branch all the way); -inf if it is not."""
        a, b = platforms[k] if k >= 0 else neutral, platforms[i]
        return held_clear(stand_off, a, b) if straight(a, b) else -math.inf

    return route(tools, clearance_at, config=config, top_z_m=top_z_m, order=order, settling=settling,
                 state=np.array(UR3_HOME_RAD))
