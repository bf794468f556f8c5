"""Viewpoint planning (paper Algorithm 1) and its two ablations.

For every point of the voxel-downsampled object cloud: normal n (outward), probe tip at the
scan distance along n, arm point = tip + arm offset, Stewart pose (T = tip − arm point,
z ∥ n), arm frame z ∥ up, arm frames moved by the camera → arm-base transform. Viewpoints
whose Stewart pose is unreachable are dropped with a reason; coverage is the fraction of
cloud points inside at least one planned footprint.

Frames. The cloud, `up` and the arm offset are in the cloud (camera) frame. The Stewart pose
handed to `reachable` and stored in the plan follows the kinematics convention: the Stewart
base frame is the arm frame turned by π about x (its z runs from the base toward the platform,
i.e. toward the object) and T is the platform origin in it. With that convention the neutral
pose (R = I) looks straight down −up, and the paper's R_stew (z ∥ n in the arm frame) is
F·R_stew·F with F = diag(1, −1, −1). Algorithm 1 keeps T_stew = −arm offset for every
viewpoint, so the platform translation is always its home translation.

Collisions. Given an occupancy of what the camera saw (kinematics.collision, arm base frame), a
viewpoint whose end effector, at its planned tool and Stewart poses, comes closer than
`PlanConfig.clearance_m` to the object or the table is rolled about its probe axis: the whole end
effector turns rigidly about the ray from the fiber tip, which the symmetric acceptance cone allows.
The Stewart pose (so its reachability) and the probe ray stay as planned; the tool frame leaves
z ∥ up. The smallest roll that clears wins (+30°, −30°, +60°, …, 180° for 12 steps); a viewpoint no
roll clears is dropped as a collision.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from prospect_flow.errors import ConfigError, PlanningError
from prospect_flow.planning.preprocess import (
    PreprocessConfig,
    PreprocessResult,
    preprocess,
)
from prospect_flow.runtime.config import config_from_mapping
from prospect_flow.spectral.association import DEFAULT_EPSILON_M, DEFAULT_NA, ConeAssociator, footprint_area

if TYPE_CHECKING:
    from prospect_flow.kinematics.collision import EndEffectorBodies, ObjectOccupancy
    from prospect_flow.kinematics.stewart import StewartGeometry, StewartIK

__all__ = [
    "DropReason",
    "DroppedViewpoint",
    "PlanConfig",
    "PlanMode",
    "ReachabilityFn",
    "ViewpointPlan",
    "plan_from_raw",
    "plan_viewpoints",
    "stewart_reachable",
]

ReachabilityFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
_FLIP = np.diag([1.0, -1.0, -1.0])  # arm frame → Stewart base frame (π about x)
# a normal within this angle of the tangent to the centroid direction is oriented by `up`
_AMBIGUOUS_SIN = math.sin(math.radians(10.0))


class PlanMode(enum.Enum):
    """PROSPECT normal matching, or the paper's two ablations."""

    NORMAL = "normal"
    THREE_AXIS = "three-axis"  # all normals = up: a 3-axis gantry
    NO_ROTATION = "no-rotation"  # R_stew = identity: poor alignment
    ARM_ASSISTED = "arm-assisted"  # the arm tilts the Stewart base toward the normal, the platform the rest


class DropReason(enum.Enum):
    UNREACHABLE = "stewart-unreachable"
    COLLISION = "collision"  # closer than the clearance to the object or the table at every roll
    ARM_UNREACHABLE = "arm-unreachable"  # clear at some roll, but the arm reaches none of them


@dataclass(frozen=True, slots=True)
class PlanConfig:
    """Algorithm 1 parameters (metres). Config section: "plan"."""

    voxel_size_m: float = 0.01  # paper: 1 cm (5 cm for the sparse scans)
    scan_distance_m: float = 0.03  # paper: 3 cm
    arm_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.05)  # paper: [0, 0, 5 cm]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    normal_radius_m: float | None = None  # normal estimation radius; None: 3 voxels
    normal_max_nn: int = 30
    epsilon_m: float = DEFAULT_EPSILON_M  # footprint cone length = scan distance + ε
    na: float = DEFAULT_NA
    mode: PlanMode = PlanMode.NORMAL
    # Platform origin in the Stewart base frame for every viewpoint: the published geometry's neutral
    # pose (horns horizontal, z = 87.277 mm) rounded to 10 µm. Not derived from the geometry passed to
    # plan_viewpoints, so plans stay as they are: a rig with other rods or anchors sets its own.
    stewart_home_m: tuple[float, float, float] = (0.0, 0.0, 0.08728)
    clearance_m: float = 0.005  # end effector to the object or table (only with an occupancy)
    roll_steps: int = 12  # rolls about the probe axis tried, 360° / roll_steps apart
    check_arm: bool = True  # with an occupancy: the arm (UR3) must reach each viewpoint with its links clear

    def __post_init__(self) -> None:
        for key in ("voxel_size_m", "scan_distance_m"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"{key}: must be > 0 m, got {getattr(self, key)}")
        if self.normal_radius_m is not None and not self.normal_radius_m > 0:
            raise ConfigError(f"normal_radius_m: must be > 0 m, got {self.normal_radius_m}")
        if self.normal_max_nn < 3:
            raise ConfigError(f"normal_max_nn: a plane fit needs ≥ 3 neighbours, got {self.normal_max_nn}")
        if not self.epsilon_m >= 0:
            raise ConfigError(f"epsilon_m: must be ≥ 0 m, got {self.epsilon_m}")
        if not 0 < self.na < 1:
            raise ConfigError(f"na: must be in (0, 1), got {self.na}")
        if len(self.up) != 3 or not np.linalg.norm(self.up) > 0:
            raise ConfigError(f"up: expected a non-zero [x, y, z], got {self.up}")
        if len(self.arm_offset_m) != 3 or len(self.stewart_home_m) != 3:
            raise ConfigError("arm_offset_m/stewart_home_m: expected [x, y, z] in metres")
        if not (math.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise ConfigError(f"clearance_m: must be ≥ 0 m, got {self.clearance_m}")
        if self.roll_steps < 1:
            raise ConfigError(f"roll_steps: must be ≥ 1 (1: no roll), got {self.roll_steps}")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, object], *, section: str = "plan") -> PlanConfig:
        """From a config table; unknown or mistyped keys raise ConfigError("plan.<key>: …")."""
        return config_from_mapping(cls, mapping, section=section)

    @property
    def cone_depth_m(self) -> float:
        return self.scan_distance_m + self.epsilon_m


@dataclass(frozen=True, slots=True)
class DroppedViewpoint:
    index: int  # into ViewpointPlan.downsampled
    reason: DropReason
    detail: str


@dataclass(frozen=True, slots=True)
class ViewpointPlan:
    """Planned viewpoints (V rows, one per kept downsampled point) and what was dropped."""

    mode: PlanMode
    downsampled: np.ndarray  # (M, 3) cloud frame
    downsampled_normals: np.ndarray  # (M, 3) outward unit normals (estimated, in every mode)
    indices: np.ndarray  # (V,) int64 into downsampled
    normals: np.ndarray  # (V, 3) normals used (= up in three-axis mode)
    tips: np.ndarray  # (V, 3) probe tip (viewpoint), cloud frame
    probe_axes: np.ndarray  # (V, 3) unit direction the probe looks along, cloud frame
    arm_positions_m: np.ndarray  # (V, 3) arm point, arm-base frame
    arm_rotations: np.ndarray  # (V, 3, 3) arm frame, arm-base frame (z ∥ up unless rolled)
    stewart_offsets_m: np.ndarray  # (V, 3) paper's T_stew = viewpoint − arm point, cloud frame
    stewart_translations_m: np.ndarray  # (V, 3) kinematics convention (module docstring)
    stewart_rotations: np.ndarray  # (V, 3, 3) kinematics convention
    dropped: tuple[DroppedViewpoint, ...]
    cone_depth_m: float
    footprint_area_m2: float
    covered: np.ndarray  # (N,) bool over the planning cloud
    coverage: float  # fraction of the cloud inside at least one footprint
    rolls_rad: np.ndarray  # (V,) roll about the probe axis that cleared the object (0: as planned)

    def __len__(self) -> int:
        return int(self.indices.size)


def stewart_reachable(translations: np.ndarray, rotations: np.ndarray, geometry: StewartGeometry) -> np.ndarray:
    """Reachability mask (V,) of ``geometry`` from the Stewart inverse kinematics (imported on use)."""
    return np.asarray(_stewart_ik(translations, rotations, geometry).reachable, dtype=bool)


def _stewart_ik(translations: np.ndarray, rotations: np.ndarray, geometry: StewartGeometry) -> StewartIK:
    from prospect_flow.kinematics.stewart import inverse_kinematics

    return inverse_kinematics(translations, rotations, geometry)


def _leg_reasons(result: StewartIK) -> dict[int, str]:
    """Failing legs per viewpoint ("leg 2: …; leg 5: …") from the IK result."""
    reasons: dict[int, list[str]] = {}
    for failure in result.failures():
        text = failure.describe().removeprefix(f"pose {failure.pose} ")
        reasons.setdefault(int(failure.pose[0]), []).append(text)
    return {k: "; ".join(v) for k, v in reasons.items()}


def plan_viewpoints(
    cloud: np.ndarray,
    *,
    geometry: StewartGeometry,
    config: PlanConfig | None = None,
    camera_to_base: np.ndarray | None = None,
    reachable: ReachabilityFn | None = None,
    occupancy: ObjectOccupancy | None = None,
    bodies: EndEffectorBodies | None = None,
) -> ViewpointPlan:
    """Algorithm 1 over a clean object cloud (N, 3) m in the camera frame.

    `geometry` is the rig's Stewart platform (`StewartGeometry.prospect()` for the published one);
    `camera_to_base` (4, 4) maps camera-frame points to the arm base (default identity);
    `reachable(translations (V, 3), rotations (V, 3, 3)) -> (V,) bool` judges Stewart poses
    (default: the inverse kinematics of `geometry`). Every viewpoint's platform translation is
    `config.stewart_home_m` (see PlanConfig). With an `occupancy` (arm base frame) viewpoints closer
    than `config.clearance_m` are rolled or dropped (module docstring); `bodies`: the end effector
    (default: built from `geometry` and the PROSPECT ToF layout), with its horns and rods wherever
    the inverse kinematics of `geometry` gives the servo angles.
    """
    import open3d as o3d

    cfg = config if config is not None else PlanConfig()
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"cloud must be (N, 3) metres, got shape {pts.shape}")
    if pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
        raise PlanningError(f"planning needs a non-empty finite cloud, got {pts.shape[0]} points")
    rot_cb, trans_cb = _split_transform(camera_to_base)
    up = np.asarray(cfg.up, dtype=np.float64)
    up /= np.linalg.norm(up)

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).voxel_down_sample(cfg.voxel_size_m)
    radius = cfg.normal_radius_m if cfg.normal_radius_m is not None else 3.0 * cfg.voxel_size_m
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=cfg.normal_max_nn))
    down = np.asarray(pcd.points).copy()
    est_normals = _orient_outward(down, np.asarray(pcd.normals).copy(), up)

    if cfg.mode is PlanMode.THREE_AXIS:
        normals = np.broadcast_to(up, down.shape).copy()
    else:
        normals = est_normals
    tips = down + cfg.scan_distance_m * normals
    arm_points = tips + np.asarray(cfg.arm_offset_m)
    rot_arm = _arm_frame(up)  # cloud frame, same for every viewpoint
    if cfg.mode is PlanMode.ARM_ASSISTED:
        return _arm_assisted(pts, down, est_normals, tips, up, rot_arm, rot_cb, trans_cb, cfg, geometry, occupancy,
                             bodies)
    if cfg.mode is PlanMode.NORMAL:
        look = -normals
        stewart_rot = _rotation_z_to(look @ rot_arm @ _FLIP)  # look direction in the Stewart base frame
    else:
        look = np.broadcast_to(-up, down.shape).copy()
        stewart_rot = np.broadcast_to(np.eye(3), (down.shape[0], 3, 3)).copy()
    stewart_t = np.broadcast_to(np.asarray(cfg.stewart_home_m, dtype=np.float64), down.shape).copy()

    ik = None
    if reachable is None:
        ik = _stewart_ik(stewart_t, stewart_rot, geometry)
        ok, legs = np.asarray(ik.reachable), _leg_reasons(ik)
    else:
        ok, legs = np.asarray(reachable(stewart_t, stewart_rot)), {}
    if ok.shape != (down.shape[0],) or ok.dtype != bool:
        raise PlanningError(
            f"reachable() must return a ({down.shape[0]},) bool mask, got {ok.dtype} {ok.shape}"
        )
    ok = ok.copy()  # collisions clear more of it
    tilt = np.arccos(np.clip(stewart_rot[:, 2, 2], -1.0, 1.0))
    dropped = [
        DroppedViewpoint(
            int(i),
            DropReason.UNREACHABLE,
            f"Stewart pose unreachable (tilt {tilt[i]:.3f} rad)" + (f": {legs[i]}" if i in legs else ""),
        )
        for i in np.flatnonzero(~ok)
    ]
    arm_b = arm_points @ rot_cb.T + trans_cb
    arm_rot_b = np.broadcast_to(rot_cb @ rot_arm, (down.shape[0], 3, 3)).copy()
    offsets = tips - arm_points
    rolls = np.zeros(down.shape[0])
    if occupancy is not None:
        if ik is None:
            ik = _stewart_ik(stewart_t, stewart_rot, geometry)  # the servo angles of the horns and rods
        clear = _ClearanceCheck(occupancy, bodies, geometry, cfg, ik)
        for i in np.flatnonzero(ok):
            found = clear.roll(int(i), arm_b[i], arm_rot_b[i], stewart_t[i], stewart_rot[i],
                               rot_cb @ tips[i] + trans_cb, rot_cb @ look[i])
            if isinstance(found, DroppedViewpoint):
                ok[i] = False
                dropped.append(found)
            elif found[0] != 0.0:
                rolls[i], arm_b[i], arm_rot_b[i] = found
                offsets[i] = tips[i] - rot_cb.T @ (arm_b[i] - trans_cb)
        dropped.sort(key=lambda d: d.index)
    kept = np.flatnonzero(ok).astype(np.int64)
    if kept.size == 0:
        collided = sum(d.reason is DropReason.COLLISION for d in dropped)
        raise PlanningError(
            f"all {down.shape[0]} viewpoints were dropped ({len(dropped) - collided} unreachable, "
            f"{collided} closer than {cfg.clearance_m * 1e3:g} mm to the object): check the Stewart "
            "geometry/home pose, the cloud's up direction (plan.up) or the clearance (plan.clearance_m)"
        )

    return _plan(pts, cfg, down, est_normals, kept, normals, tips, look, arm_b, arm_rot_b, offsets, stewart_t,
                 stewart_rot, dropped, rolls)


def _plan(pts, cfg, down, est_normals, kept, normals, tips, look, arm_b, arm_rot_b, offsets, stewart_t, stewart_rot,
          dropped, rolls) -> ViewpointPlan:
    depth = cfg.cone_depth_m
    hits = ConeAssociator(pts, na=cfg.na).query_many(tips[kept], look[kept], depth)
    covered = np.zeros(pts.shape[0], dtype=bool)
    if hits:
        covered[np.concatenate(hits)] = True
    return ViewpointPlan(
        mode=cfg.mode,
        downsampled=down,
        downsampled_normals=est_normals,
        indices=kept,
        normals=normals[kept],
        tips=tips[kept],
        probe_axes=look[kept],
        arm_positions_m=arm_b[kept],
        arm_rotations=arm_rot_b[kept],
        stewart_offsets_m=offsets[kept],
        stewart_translations_m=stewart_t[kept],
        stewart_rotations=stewart_rot[kept],
        dropped=tuple(dropped),
        cone_depth_m=depth,
        footprint_area_m2=float(footprint_area(cfg.scan_distance_m, na=cfg.na)),
        covered=covered,
        coverage=float(covered.mean()),
        rolls_rad=rolls[kept],
    )


ARM_SHARES = (1.0, 0.75, 0.5, 0.25, 0.0)  # the arm's share of a viewpoint's tilt, tried in this order


@functools.cache
def arm_model():
    """The arm the planner checks reach and links with: the UR3 model with its collision meshes."""
    from prospect_flow.kinematics.arm import ArmModel

    return ArmModel.ur3(collision=True)


def tool_reachable(translation: np.ndarray, tool_rotation: np.ndarray) -> bool:
    """Whether the arm (the UR3 model, kinematics.arm) has an IK solution with the tool frame there."""
    return bool(arm_model().inverse(translation, tool_rotation).success)


def _arm_reaches(translation: np.ndarray, arm_rotation: np.ndarray) -> bool:
    from prospect_flow.kinematics.chain import tool_rotation

    return tool_reachable(translation, tool_rotation(arm_rotation))


def _arm_assisted(pts, down, est_normals, tips, up, rot_arm, rot_cb, trans_cb, cfg: PlanConfig, geometry,
                  occupancy, bodies) -> ViewpointPlan:
    """Arm-assisted orientation: the arm tilts the Stewart base toward the surface normal (a share of
    the tilt from `up`, the whole first), the platform makes the rest, so it keeps its workspace for
    the ToF correction. Per viewpoint the first share whose Stewart pose is reachable and (with an
    occupancy) clear, at some roll about the probe axis, wins; share 0 is Algorithm 1's pose."""
    from prospect_flow.kinematics.rotations import rotvec_to_matrix

    n = est_normals
    look = -n
    v = down.shape[0]
    axis = np.cross(np.broadcast_to(up, n.shape), n)
    sin = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(sin, n @ up)
    axis = np.divide(axis, sin[:, None], out=np.zeros_like(axis), where=sin[:, None] > 1e-12)
    stewart_t = np.broadcast_to(np.asarray(cfg.stewart_home_m, dtype=np.float64), down.shape).copy()
    offset = np.asarray(cfg.arm_offset_m, dtype=np.float64)
    options = []
    for share in ARM_SHARES:
        tilt = rotvec_to_matrix((share * angle)[:, None] * axis)  # (V, 3, 3) cloud frame
        arm_rot = tilt @ rot_arm
        arm_points = tips + np.einsum("vij,j->vi", tilt, offset)
        look_arm = np.einsum("vi,vij->vj", look, arm_rot)  # the look direction in each tilted arm frame
        stewart_rot = _rotation_z_to(look_arm @ _FLIP)
        ik = _stewart_ik(stewart_t, stewart_rot, geometry)
        options.append((arm_rot, arm_points, stewart_rot, ik))
    chosen = np.full(v, -1)
    rolls = np.zeros(v)
    arm_b = np.zeros((v, 3))
    arm_rot_b = np.zeros((v, 3, 3))
    stewart_rot = np.zeros((v, 3, 3))
    checks = [_ClearanceCheck(occupancy, bodies, geometry, cfg, o[3]) for o in options] if occupancy is not None else []
    why: dict[int, DroppedViewpoint] = {}
    for i in range(v):
        for k, (a_rot, a_pts, s_rot, ik) in enumerate(options):
            if not bool(ik.reachable[i]):
                continue
            t_b, r_b = rot_cb @ a_pts[i] + trans_cb, rot_cb @ a_rot[i]
            if checks:  # with check_arm, the arm's reach and links are checked with the roll
                found = checks[k].roll(i, t_b, r_b, stewart_t[i], s_rot[i], rot_cb @ tips[i] + trans_cb,
                                       rot_cb @ look[i])
                if isinstance(found, DroppedViewpoint):
                    why.setdefault(i, found)
                    continue
                rolls[i], t_b, r_b = found
            if not (checks and cfg.check_arm) and ARM_SHARES[k] > 0 and not _arm_reaches(t_b, r_b):
                why.setdefault(i, DroppedViewpoint(i, DropReason.ARM_UNREACHABLE, "the arm cannot reach the tool "
                                                   f"pose tilted by {ARM_SHARES[k]:g} of {angle[i]:.3f} rad"))
                continue  # a smaller share leaves more of the tilt to the platform
            chosen[i], arm_b[i], arm_rot_b[i], stewart_rot[i] = k, t_b, r_b, s_rot[i]
            break
    dropped = []
    for i in np.flatnonzero(chosen < 0):
        if i in why:
            first = why[i]  # the whole tilt's reason: the share tried first
            dropped.append(DroppedViewpoint(int(i), first.reason, f"{first.detail} (every arm share of the tilt "
                                            "tried)"))
        else:
            dropped.append(DroppedViewpoint(int(i), DropReason.UNREACHABLE, "Stewart pose unreachable at every "
                                            f"arm share of the tilt ({angle[i]:.3f} rad)"))
    kept = np.flatnonzero(chosen >= 0).astype(np.int64)
    if kept.size == 0:
        raise PlanningError(f"all {v} viewpoints were dropped in arm-assisted mode (unreachable or closer than "
                            f"{cfg.clearance_m * 1e3:g} mm at every arm share and roll)")
    offsets = tips - (arm_b - trans_cb) @ rot_cb  # back in the cloud frame
    return _plan(pts, cfg, down, est_normals, kept, n, tips, look, arm_b, arm_rot_b, offsets, stewart_t, stewart_rot,
                 tuple(dropped), rolls)


class _ClearanceCheck:
    """Clearance of one viewpoint's end effector and arm, and the smallest roll about its probe axis
    that clears them (and that the arm reaches: the UR3's closed-form IK, its links' collision hulls)."""

    def __init__(self, occupancy: ObjectOccupancy, bodies: EndEffectorBodies | None, geometry: StewartGeometry,
                 cfg: PlanConfig, ik: StewartIK | None) -> None:
        from prospect_flow.kinematics import collision

        self._clearance, self._clearances = collision.clearance, collision.clearances
        self._occupancy = occupancy
        self._bodies = bodies if bodies is not None else collision.EndEffectorBodies.from_geometry(geometry)
        self._limit = cfg.clearance_m
        self._ik = ik
        self._arm = arm_model() if cfg.check_arm else None
        self._fixed = self._bodies.turn_onto_themselves
        step = 2.0 * math.pi / cfg.roll_steps  # +1, -1, +2, -2, ... steps; each angle once
        self._rolls = [k * sign * step for k in range(1, cfg.roll_steps // 2 + 1) for sign in (1, -1)
                       if not (sign < 0 and 2 * k == cfg.roll_steps)]

    def roll(self, i: int, arm_t: np.ndarray, arm_r: np.ndarray, stewart_t: np.ndarray, stewart_r: np.ndarray,
             tip: np.ndarray, axis: np.ndarray) -> tuple[float, np.ndarray, np.ndarray] | DroppedViewpoint:
        """(roll rad, arm point, arm frame rotation) of viewpoint i's smallest clearing roll about the
        probe ray (`tip`, unit `axis`; arm base frame), else why none clears it (a DroppedViewpoint)."""
        from prospect_flow.kinematics.arm import UR3_HOME_RAD
        from prospect_flow.kinematics.rotations import Pose, rotvec_to_matrix

        platform = Pose(stewart_t, stewart_r)
        angles = None
        if self._ik is not None and bool(self._ik.reachable[i]):
            angles = self._ik.angles[i]
        tool_r = arm_r @ _FLIP  # the planner's arm frame → the tool (Stewart base) frame
        rolls = np.array([0.0, *self._rolls])
        turns = rotvec_to_matrix(rolls[:, None] * axis)  # (R, 3, 3) about the probe ray through the tip
        ts, rs = tip + (arm_t - tip) @ turns.transpose(0, 2, 1), turns @ tool_r

        def ee(sel: slice) -> list:
            count = len(rolls[sel])
            return self._clearances(self._occupancy, self._bodies, ts[sel], rs[sel], platform,
                                    None if angles is None else np.repeat(angles[None], count, axis=0),
                                    horizon_m=self._limit)

        planned = ee(slice(0, 1))[0]
        if planned.distance_m < self._limit and planned.body in self._fixed:  # no roll moves it: none clears it
            return DroppedViewpoint(i, DropReason.COLLISION, f"{planned.describe()} (clearance {self._limit * 1e3:g} "
                                    f"mm; no roll about the probe axis moves the {planned.body})")
        found = [planned]  # the other rolls' end effector, at once, when roll 0 does not do
        arm_out, first = 0, None
        for k in range(len(rolls)):
            if k == len(found):
                found += ee(slice(1, None))
            got = found[k]
            if got.distance_m < self._limit:
                first = first or got
                continue
            if self._arm is None:
                return float(rolls[k]), ts[k], rs[k] @ _FLIP
            reach = self._arm.inverse(ts[k], rs[k], q0=UR3_HOME_RAD)
            if not reach.success:
                arm_out += 1
                continue
            with_arm = self._clearance(self._occupancy, self._bodies, Pose(ts[k], rs[k]), platform, angles,
                                       horizon_m=self._limit, arm_links=self._arm.links(reach.q))
            if with_arm.distance_m >= self._limit:
                return float(rolls[k]), ts[k], rs[k] @ _FLIP
            first = first or with_arm
        tried = f"{len(rolls)} rolls about the probe axis" if self._rolls else "no roll"
        if first is None:  # clear at every roll the arm does not reach
            return DroppedViewpoint(i, DropReason.ARM_UNREACHABLE, f"the arm reaches none of the {arm_out} clear "
                                    f"tool poses ({tried} tried)")
        return DroppedViewpoint(i, DropReason.COLLISION, f"{first.describe()} (clearance {self._limit * 1e3:g} mm; "
                                f"{tried} tried)")


def plan_from_raw(
    raw: np.ndarray,
    *,
    geometry: StewartGeometry,
    preprocess_config: PreprocessConfig | None = None,
    config: PlanConfig | None = None,
    camera_to_base: np.ndarray | None = None,
    reachable: ReachabilityFn | None = None,
) -> tuple[PreprocessResult, ViewpointPlan]:
    """Preprocess a raw camera cloud, then plan viewpoints over the object that remains (`geometry`: see
    plan_viewpoints)."""
    clean = preprocess(raw, config=preprocess_config)
    plan = plan_viewpoints(
        clean.points, geometry=geometry, config=config, camera_to_base=camera_to_base, reachable=reachable
    )
    return clean, plan


def _orient_outward(points: np.ndarray, normals: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Unit normals flipped away from the cloud centroid; where that is ambiguous, toward `up`."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), np.finfo(float).tiny)
    radial = points - points.mean(axis=0)
    along = np.einsum("ij,ij->i", radial, n)
    ambiguous = np.abs(along) <= _AMBIGUOUS_SIN * np.linalg.norm(radial, axis=1)
    flip = np.where(ambiguous, n @ up < 0, along < 0)
    n[flip] *= -1.0
    return n


def _arm_frame(up: np.ndarray) -> np.ndarray:
    """Arm orientation in the cloud frame: z ∥ up, x the cloud x made orthogonal to up."""
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = seed - (seed @ up) * up
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(up, x), up])


def _rotation_z_to(targets: np.ndarray) -> np.ndarray:
    """(V, 3, 3) smallest rotations taking e_z onto each unit target (Rodrigues)."""
    t = targets / np.linalg.norm(targets, axis=1, keepdims=True)
    k = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))])  # e_z × t
    s2 = np.einsum("ij,ij->i", k, k)
    c = t[:, 2]
    kx = np.zeros((len(t), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2] = -k[:, 2], k[:, 1]
    kx[:, 1, 0], kx[:, 1, 2] = k[:, 2], -k[:, 0]
    kx[:, 2, 0], kx[:, 2, 1] = -k[:, 1], k[:, 0]
    scale = np.divide(1.0 - c, s2, out=np.zeros_like(c), where=s2 > 1e-24)
    rot = np.eye(3) + kx + (kx @ kx) * scale[:, None, None]
    antiparallel = (s2 <= 1e-24) & (c < 0)
    rot[antiparallel] = _FLIP  # π about x
    return rot


def _split_transform(transform: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if transform is None:
        return np.eye(3), np.zeros(3)
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4) or not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError(f"camera_to_base must be a 4×4 homogeneous transform, got shape {t.shape}")
    rot = t[:3, :3]
    if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
        raise ValueError("camera_to_base rotation is not a proper rotation")
    return rot, t[:3, 3]
