"""Ablation of normal matching (paper §VI, Table I, Fig. 8): each scene scanned in every planner mode.

Scenes: the boulder (the paper's), the checker and the slab; modes: normal matching (the paper's
PROSPECT, the reference), arm-assisted (the default planner mode: the arm tilts the Stewart base,
normals still matched) and the paper's two ablations, three-axis and no-rotation. Every mode scans
the same simulated world (same seed: same scene, same depth frame, same object cloud), so the 4D
clouds of one scene share their points and are compared point by point: SAM between the mode's
spectrum and the normal-matching spectrum over the points both observed, and SAM of every mode to
the sim's true reflectance over the points all modes observed.

Tilt of a point = angle between its surface normal and vertical, from normals estimated with Open3D
on the scan's object cloud (the 4D cloud's points; radius 1 cm, 30 neighbours). The sign of an
estimated normal is arbitrary, so the tilt is arccos|n_z| in [0, π/2].

With the probe held vertical the safety checks drop the tilted viewpoints, so the scans compare the
modes on near-level surface only; beside them (`matched`) every mode's placement is measured at the
same tilt-stratified points with the safety checks aside, the optics alone (matched.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prospect_flow import topics
from prospect_flow.apps.experiments.matched import MatchedScene, format_matched, run_matched
from prospect_flow.apps.experiments.paper import PAPER_SAM
from prospect_flow.errors import ProspectError
from prospect_flow.spectral.sam import SamSummary, compare_clouds, sam

__all__ = ["ABLATIONS", "SCENES", "AblationComparison", "AblationResult", "ModeScan", "SceneAblation", "TiltBin",
           "format_ablation", "run_ablation"]

BASELINE = "normal"
ABLATIONS = ("three-axis", "no-rotation")
ARM_ASSISTED = "arm-assisted"  # scanned beside them: the arm tilts the Stewart base, normals still matched
SCANNED = (BASELINE, ARM_ASSISTED, *ABLATIONS)
COMPARED = SCANNED[1:]  # each against normal matching
SCENES = ("boulder", "checker", "slab")
FULL_VOXEL_M = 0.05  # paper: sparse scans at 5 cm
QUICK_VOXEL_M = 0.06  # enough viewpoints survive the clearance check with the probe held vertical
NORMAL_RADIUS_M = 0.01
NORMAL_MAX_NN = 30
TILT_EDGES_DEG = (0.0, 15.0, 30.0, 45.0, 60.0, 90.0)


@dataclass(frozen=True, slots=True)
class ModeScan:
    """One scan of the ablation: what the sequencer did and how far its spectra are from the truth."""

    mode: str
    recording: Path
    planned: int  # feasible viewpoints
    dropped: int  # viewpoints the planner dropped, for any reason (`drops`)
    done: int
    skipped: int  # by the sequencer
    observed_fraction: float  # of the object cloud
    truth_sam_mean: float  # mean SAM (rad) to the true reflectance of the nearest surface sample, common points
    drops: dict[str, int] = field(default_factory=dict)  # "DROP_COLLISION" -> how many
    truth_tilt_spearman: float = math.nan  # rank correlation of the per-point SAM to the truth with tilt


@dataclass(frozen=True, slots=True)
class TiltBin:
    """Mean SAM (rad) of the compared points whose tilt lies in [lo_rad, hi_rad)."""

    lo_rad: float
    hi_rad: float
    n_points: int
    mean_sam: float


@dataclass(frozen=True, slots=True)
class AblationComparison:
    """One ablation against normal matching: the paper's SAM statistics and their dependence on tilt."""

    mode: str
    sam: SamSummary  # per point, over the points observed by both scans
    tilt_pearson: float  # correlation of per-point SAM with tilt from vertical
    tilt_spearman: float
    tilt_bins: tuple[TiltBin, ...]


@dataclass(frozen=True, slots=True)
class SceneAblation:
    """One scene in every mode."""

    scene: str
    n_points: int  # points of the object cloud (shared by the scans)
    n_common: int  # points every scan observed (where SAM to the truth is taken)
    scans: tuple[ModeScan, ...]
    comparisons: tuple[AblationComparison, ...]
    tilt_rad: np.ndarray  # (N,) tilt from vertical of each cloud point
    view: Path  # Rerun view: the clouds coloured by SAM
    matched: MatchedScene | None = None  # every mode's placement at the same points, optics alone (matched.py)

    def scan(self, mode: str) -> ModeScan:
        return next(s for s in self.scans if s.mode == mode)

    def comparison(self, mode: str) -> AblationComparison:
        return next(c for c in self.comparisons if c.mode == mode)


@dataclass(frozen=True, slots=True)
class AblationResult:
    """Every scene's ablation; the first scene's (the paper's boulder) figures are also read directly."""

    seed: int
    voxel_m: float
    scenes: tuple[SceneAblation, ...]

    def scene(self, name: str) -> SceneAblation:
        return next(s for s in self.scenes if s.scene == name)

    @property
    def n_points(self) -> int:
        return self.scenes[0].n_points

    @property
    def n_common(self) -> int:
        return self.scenes[0].n_common

    @property
    def scans(self) -> tuple[ModeScan, ...]:
        return self.scenes[0].scans

    @property
    def comparisons(self) -> tuple[AblationComparison, ...]:
        return self.scenes[0].comparisons

    @property
    def tilt_rad(self) -> np.ndarray:
        return self.scenes[0].tilt_rad

    @property
    def view(self) -> Path:
        return self.scenes[0].view

    def scan(self, mode: str) -> ModeScan:
        return self.scenes[0].scan(mode)

    def comparison(self, mode: str) -> AblationComparison:
        return self.scenes[0].comparison(mode)


def run_ablation(
    out: Path, *, seed: int = 0, quick: bool = False, voxel_m: float | None = None, log: Callable[[str], None] = print,
    document=None, scenes: tuple[str, ...] | None = None, matched: bool = True,
) -> AblationResult:
    """Scan each scene (default SCENES; quick: the boulder only) in every planner mode (in-process, seed
    `seed`) into `out/<scene>/<mode>/` and compare; `matched`: also every mode's placement at the same
    tilt-stratified points with the safety checks aside (matched.py), the optics alone."""
    voxel = voxel_m if voxel_m is not None else (QUICK_VOXEL_M if quick else FULL_VOXEL_M)
    names = scenes if scenes is not None else (SCENES[:1] if quick else SCENES)
    out.mkdir(parents=True, exist_ok=True)
    return AblationResult(seed, voxel, tuple(_run_scene(out / name, name, seed=seed, voxel=voxel, log=log,
                                                        document=document, matched=matched, quick=quick)
                                             for name in names))


def _run_scene(out: Path, scene: str, *, seed: int, voxel: float, log: Callable[[str], None],
               document, matched: bool, quick: bool) -> SceneAblation:
    from prospect_flow.apps.scan import run_scan
    from prospect_flow.spectral.storage import load_mcap

    clouds, scans = {}, []
    for mode in SCANNED:
        log(f"ablation: scanning the {scene}, mode {mode}, voxel {voxel:g} m")
        res = run_scan(out / mode, document=document, scene=scene, mode=mode, voxel_m=voxel, seed=seed,
                       in_process=True, view=False, log=log)
        if not res.finished:
            raise ProspectError(f"ablation: the {scene} {mode} scan did not finish (see {res.recording})")
        clouds[mode] = load_mcap(res.recording)
        scans.append(res)
    base = clouds[BASELINE]
    for mode in COMPARED:
        if not np.array_equal(clouds[mode].points, base.points):
            raise ProspectError(f"ablation: the {scene} {mode} scan built its cloud on other points than the "
                                f"{BASELINE} scan; the comparison needs one object cloud (same seed, same camera)")
    truth = _truth_reflectance(base.points, base.wavelengths_nm, seed=seed, scene=scene)
    common = np.all([c.observed for c in clouds.values()], axis=0)
    tilt = tilt_from_vertical(base.points)
    mode_scans = []
    for mode, r in zip(SCANNED, scans, strict=True):
        to_truth = sam(clouds[mode].reflectance[common], truth[common])
        drops = {k.removeprefix("planner: "): n for k, n in r.reasons.items() if k.startswith("planner:")}
        mode_scans.append(ModeScan(mode, r.recording, r.planned, sum(drops.values()), r.done, r.skipped,
                                   r.observed_fraction, _nanmean(to_truth), drops,
                                   _spearman(tilt[common], to_truth)))
    comparisons = tuple(_compare(mode, base.reflectance, clouds[mode].reflectance, tilt) for mode in COMPARED)
    view = out / "ablation.rrd"
    placed = None
    if matched:
        log(f"ablation: every mode's placement at the same points of the {scene} (optics alone)")
        placed = run_matched(scene, seed=seed, quick=quick, document=document)
    result = SceneAblation(scene, len(base), int(common.sum()), tuple(mode_scans), comparisons, tilt, view, placed)
    _write_view(result, base, view, AblationResult(seed, voxel, (result,)))
    return result


def _spearman(tilt: np.ndarray, values: np.ndarray) -> float:
    from scipy.stats import spearmanr

    ok = np.isfinite(values)
    t, v = tilt[ok], values[ok]
    return float(spearmanr(t, v).statistic) if v.size > 2 and np.ptp(v) > 0 and np.ptp(t) > 0 else math.nan


def tilt_from_vertical(points: np.ndarray) -> np.ndarray:
    """(N,) angle (rad, in [0, π/2]) between vertical and the Open3D normal estimated at each point."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=NORMAL_MAX_NN))
    nz = np.abs(np.asarray(pcd.normals)[:, 2])
    return np.arccos(np.clip(nz, 0.0, 1.0))


def _compare(mode: str, reference: np.ndarray, other: np.ndarray, tilt: np.ndarray) -> AblationComparison:
    from scipy.stats import pearsonr, spearmanr

    summary = compare_clouds(reference, other)
    both = np.isfinite(summary.per_point)
    s, t = summary.per_point[both], tilt[both]
    enough = s.size > 2 and np.ptp(s) > 0 and np.ptp(t) > 0
    pearson = float(pearsonr(t, s).statistic) if enough else math.nan
    spearman = float(spearmanr(t, s).statistic) if enough else math.nan
    edges = np.radians(TILT_EDGES_DEG)
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (t >= lo) & ((t < hi) | (hi == edges[-1]))
        bins.append(TiltBin(float(lo), float(hi), int(inside.sum()), float(s[inside].mean()) if inside.any()
                            else math.nan))
    return AblationComparison(mode, summary, pearson, spearman, tuple(bins))


def _truth_reflectance(points: np.ndarray, wavelengths_nm: np.ndarray, *, seed: int, scene: str) -> np.ndarray:
    """True reflectance (N, B) of the scene surface sample nearest each cloud point (the sim's ground truth)."""
    from scipy.spatial import cKDTree

    from prospect_flow.sim.config import SimRigConfig
    from prospect_flow.sim.scenes import build_scene

    cfg = SimRigConfig()
    built = build_scene(scene, n_points=cfg.n_points, seed=seed, center_m=cfg.scene_center_m,
                        wavelengths_nm=wavelengths_nm)
    _, nearest = cKDTree(built.points).query(points)
    return built.reflectance(nearest)


def _nanmean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


# --- printing and the Rerun view -----------------------------------------------------------------


def format_ablation(result: AblationResult) -> str:
    """Per scene: the paper's Table I from the simulation, the paper's figures beside it, the tilt dependence."""
    lines = [f"ablation: seed {result.seed}, viewpoint voxel {result.voxel_m:g} m; SAM in rad; spearman: rank "
             "correlation of per-point SAM with the tilt of the surface from vertical"]
    for sc in result.scenes:
        lines += ["", f"[{sc.scene}] {sc.n_points} object-cloud points, {sc.n_common} observed by every mode",
                  f"  {'mode':<12} {'planned':>7} {'dropped':>7} {'done':>5} {'skipped':>7} {'observed':>9} "
                  f"{'SAM→truth':>9} {'spearman':>8} | {'SAM→normal':>10} {'σ':>6} {'range':>6} {'points':>6} "
                  f"{'spearman':>8}   dropped because"]
        for s in sc.scans:
            why = ", ".join(f"{n} {k.removeprefix('DROP_').lower().replace('_', ' ')}"
                            for k, n in sorted(s.drops.items()))
            c = next((c for c in sc.comparisons if c.mode == s.mode), None)
            vs = f"{'(reference)':>10} {'':>6} {'':>6} {'':>6} {'':>8}"
            if c is not None:
                vs = (f"{c.sam.mean:>10.4f} {c.sam.std:>6.3f} {c.sam.range:>6.3f} {c.sam.n_points:>6} "
                      f"{c.tilt_spearman:>8.3f}")
            lines.append(f"  {s.mode:<12} {s.planned:>7} {s.dropped:>7} {s.done:>5} {s.skipped:>7} "
                         f"{s.observed_fraction:>9.3f} {s.truth_sam_mean:>9.4f} {s.truth_tilt_spearman:>8.3f} | "
                         f"{vs}   {why or '-'}")
        head = " ".join(f"{f'{math.degrees(b.lo_rad):.0f}-{math.degrees(b.hi_rad):.0f}°':>14}"
                        for b in sc.comparisons[0].tilt_bins)
        lines.append(f"  SAM→normal per tilt bin: {'mode':<12} {head}")
        for c in sc.comparisons:
            cells = " ".join(f"{f'{b.mean_sam:.4f} ({b.n_points})':>14}" for b in c.tilt_bins)
            lines.append(f"  {'':<25}{c.mode:<12} {cells}")
    placed = tuple(sc.matched for sc in result.scenes if sc.matched is not None)
    if placed:
        lines += ["", format_matched(placed)]
    lines += ["", "paper (boulder, SAM to normal matching): mean    σ   range"]
    for mode in ABLATIONS:
        p = PAPER_SAM[mode]
        lines.append(f"  {p.label:<40} {p.mean:>6.3f} {p.std:>6.3f} {p.range:>6.3f}")
    lines.append("wrote " + ", ".join(str(sc.view) for sc in result.scenes) + " and the scans beside them")
    return "\n".join(lines)


# viridis anchors: low SAM dark blue, high SAM yellow
_RAMP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float)
_UNOBSERVED = np.array([128, 128, 128], dtype=np.uint8)


def sam_colours(values: np.ndarray, *, vmax: float) -> np.ndarray:
    """(N,) SAM (rad, NaN = not compared) -> (N, 3) uint8 on a viridis ramp over [0, vmax]; NaN grey."""
    v = np.asarray(values, dtype=float)
    x = np.clip(np.nan_to_num(v, nan=0.0) / (vmax if vmax > 0 else 1.0), 0.0, 1.0) * (len(_RAMP) - 1)
    knots = np.arange(len(_RAMP))
    rgb = np.column_stack([np.interp(x, knots, _RAMP[:, k]) for k in range(3)]).astype(np.uint8)
    rgb[~np.isfinite(v)] = _UNOBSERVED
    return rgb


def _write_view(result: SceneAblation, base, path: Path, table: AblationResult) -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    from prospect_flow.viz.rerun_view import pseudo_colour
    from prospect_flow.viz.rrd_file import rrd_file

    views = [rrb.Spatial3DView(origin="/world", contents=["/world/normal/**"], name="normal matching (spectra)")]
    views += [rrb.Spatial3DView(origin="/world", contents=[f"/world/{m}/**"], name=f"SAM: {m} vs normal")
              for m in COMPARED]
    blueprint = rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*views), rrb.TextDocumentView(origin="/table"),
                                           row_shares=[4, 1]), collapse_panels=True)
    rec = rr.RecordingStream("prospect_flow_ablation")
    with rrd_file(rec, path, blueprint=blueprint):
        rec.log("/world/normal/cloud", rr.Points3D(base.points, colors=pseudo_colour(base.reflectance,
                                                                                      base.wavelengths_nm, base.count),
                                                    radii=0.002), static=True)
        vmax = max(float(np.nanmax(c.sam.per_point)) if c.sam.n_points else 0.0 for c in result.comparisons)
        for c in result.comparisons:
            rec.log(f"/world/{c.mode}/sam", rr.Points3D(base.points, colors=sam_colours(c.sam.per_point, vmax=vmax),
                                                        radii=0.002), static=True)
        for s in result.scans:
            tips, axes = _plan_arrows(s.recording)
            if tips.size:
                rec.log(f"/world/{s.mode}/viewpoints", rr.Arrows3D(origins=tips, vectors=axes), static=True)
        text = format_ablation(table)
        text += f"\n\ncolour: SAM 0 (dark blue) .. {vmax:.4f} rad (yellow); grey: not compared"
        rec.log("/table", rr.TextDocument(f"```\n{text}\n```", media_type=rr.MediaType.MARKDOWN), static=True)


def _plan_arrows(recording: Path) -> tuple[np.ndarray, np.ndarray]:
    """Probe tips (V, 3) and axes scaled to the scan distance (V, 3) of the feasible planned viewpoints."""
    from prospect_flow.messages.geometry import from_pose
    from prospect_flow.runtime.recording.reader import RecordingReader

    tips, axes = [], []
    with RecordingReader(recording) as reader:
        for rec in reader.messages([topics.PLAN.key]):
            plan = rec.envelope.decode()
            for vp in plan.viewpoints:
                if vp.feasible:
                    t, r = from_pose(vp.probe_pose)
                    tips.append(t)
                    axes.append(r[:, 2] * plan.scan_distance_m)
    return np.array(tips).reshape(-1, 3), np.array(axes).reshape(-1, 3)
