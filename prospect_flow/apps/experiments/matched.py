"""The ablation's optics alone: every mode's probe placement at the same surface points, safety aside.

The scanned ablation (ablation.py) compares modes where each could stand: with the probe held vertical
the safety checks drop the tilted viewpoints (the platform disk would touch the flanks), so what is left
to compare is near-level surface where every mode sees the same geometry. This experiment asks the
optical question the paper's Table I answers on its rig — what does each mode's probe placement do to
the spectrum — at points spread over the surface's tilt:

- targets: object samples of the scene with their true (mesh) normals, stratified over tilt from
  vertical (TILT_BINS_DEG, the same number per bin, seeded);
- placements (planning.viewpoints.PlanMode, at the scan distance d):
  normal matching: tip p + d·n, axis −n (arm-assisted places the probe the same way);
  three-axis: tip p + d·up, axis −up (all normals = up);
  no rotation: tip p + d·n, axis −up (R_stew = I: the tip where normal matching puts it, not turned);
- the tool is set in place (experiments.bench.ProbeBench.place_probe): no arm motion, no contact
  check, so the platform body may overlap the rock; only the optics are measured. A placement whose
  tip is behind the surface (a ray from p to the tip hits the scene) or whose footprint is empty is
  not measured and counted;
- truth at p: the true reflectance averaged over the surface samples within the nominal footprint's
  radius d·tan(asin NA) of p (what normal matching is meant to see at the scan's resolution).

Reported per scene and mode: mean SAM to the truth and to normal matching over the points every mode
measured, and Spearman's rank correlation of each with the tilt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prospect_flow.errors import ProspectError

__all__ = ["MATCHED_MODES", "MatchedMode", "MatchedScene", "format_matched", "run_matched"]

MATCHED_MODES = ("normal", "three-axis", "no-rotation")
TILT_BINS_DEG = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0)
PER_BIN = 12
QUICK_PER_BIN = 4
SCAN_DISTANCE_M = 0.03  # paper: nominal working distance
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class MatchedMode:
    mode: str
    measured: int  # targets this mode's placement measured
    sam_truth_mean: float  # rad, over the targets every mode measured
    truth_spearman: float  # rank correlation of SAM to the truth with tilt
    sam_normal_mean: float  # rad, to the normal-matching spectrum at the same target (nan for normal)
    normal_spearman: float
    per_target_truth: np.ndarray  # (T,) rad, nan where not measured by every mode
    per_target_normal: np.ndarray  # (T,)


@dataclass(frozen=True, slots=True)
class MatchedScene:
    scene: str
    targets: np.ndarray  # (T, 3) m
    tilt_rad: np.ndarray  # (T,) true normal to vertical
    n_common: int  # targets every mode measured
    modes: tuple[MatchedMode, ...]

    def mode(self, name: str) -> MatchedMode:
        return next(m for m in self.modes if m.mode == name)


def placement(mode: str, point: np.ndarray, normal: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Fiber tip (3,) and probe axis (3,) of `mode` for a target `point` with unit outward `normal`."""
    if mode == "normal":
        return point + d * normal, -normal
    if mode == "three-axis":
        return point + d * _UP, -_UP
    if mode == "no-rotation":
        return point + d * normal, -_UP
    raise ProspectError(f"matched ablation: unknown mode {mode!r} (known: {', '.join(MATCHED_MODES)})")


def run_matched(scene_name: str, *, seed: int = 0, quick: bool = False, document=None) -> MatchedScene:
    """Every mode's placement at tilt-stratified object points of `scene_name` (seeded), optics alone."""
    from dataclasses import replace

    from scipy.spatial import cKDTree

    from prospect_flow.apps.experiments.ablation import _spearman
    from prospect_flow.apps.experiments.bench import probe_bench
    from prospect_flow.rig.config import sim_world
    from prospect_flow.rig.document import default_document
    from prospect_flow.sim.scenes import PartKind
    from prospect_flow.spectral.sam import sam

    rig_config = (document if document is not None else default_document()).rig
    sim = replace(rig_config.sim, scene=scene_name)
    with sim_world(replace(rig_config, sim=sim), seed=seed) as rig:
        scene = rig.scene
        targets = _stratified_targets(scene, PartKind.OBJECT, QUICK_PER_BIN if quick else PER_BIN, seed)
        if targets.size == 0:
            raise ProspectError(f"matched ablation: the {scene_name} has no upward-facing object samples")
        pts, nrm = scene.points[targets].astype(np.float64), scene.normals[targets].astype(np.float64)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        tilt = np.arccos(np.clip(nrm[:, 2], -1.0, 1.0))
        radius = SCAN_DISTANCE_M * math.tan(math.asin(rig.world.config.spectrometer.na))
        tree = cKDTree(scene.points)
        truth = np.stack([scene.reflectance(np.asarray(tree.query_ball_point(p, radius), dtype=np.int64)).mean(axis=0)
                          for p in pts])
        bench = probe_bench(rig)
        spectra = {m: np.full(truth.shape, np.nan) for m in MATCHED_MODES}
        for m in MATCHED_MODES:
            for k in range(targets.size):
                tip, axis = placement(m, pts[k], nrm[k], SCAN_DISTANCE_M)
                if not _tip_sees_target(rig, pts[k], nrm[k], tip):
                    continue
                bench.place_probe(tip, axis)
                reflectance = bench.calibrated()
                if rig.spectrometer.last_footprint.indices.size:
                    spectra[m][k] = reflectance
    common = np.all([np.isfinite(s).all(axis=1) for s in spectra.values()], axis=0)
    modes = []
    for m in MATCHED_MODES:
        to_truth = np.where(common, sam(np.nan_to_num(spectra[m]), truth), np.nan)
        to_normal = (np.full(targets.size, np.nan) if m == "normal"
                     else np.where(common, sam(np.nan_to_num(spectra[m]), np.nan_to_num(spectra["normal"])), np.nan))
        modes.append(MatchedMode(m, int(np.isfinite(spectra[m]).all(axis=1).sum()), _mean(to_truth),
                                 _spearman(tilt, to_truth), _mean(to_normal), _spearman(tilt, to_normal),
                                 to_truth, to_normal))
    return MatchedScene(scene_name, pts, tilt, int(common.sum()), tuple(modes))


def _stratified_targets(scene, object_kind, per_bin: int, seed: int) -> np.ndarray:
    """Indices of object samples, `per_bin` drawn (seeded) from each tilt bin of TILT_BINS_DEG (fewer
    where a bin holds fewer), in bin order."""
    rng = np.random.default_rng(seed)
    obj = np.flatnonzero(scene.part == object_kind)
    n = scene.normals[obj].astype(np.float64)
    tilt = np.degrees(np.arccos(np.clip(n[:, 2] / np.linalg.norm(n, axis=1), -1.0, 1.0)))
    picks = []
    for lo, hi in zip(TILT_BINS_DEG[:-1], TILT_BINS_DEG[1:], strict=True):
        inside = obj[(tilt >= lo) & (tilt < hi)]
        if inside.size:
            picks.append(np.sort(rng.choice(inside, min(per_bin, inside.size), replace=False)))
    return np.concatenate(picks) if picks else np.empty(0, np.int64)


def _tip_sees_target(rig, point: np.ndarray, normal: np.ndarray, tip: np.ndarray) -> bool:
    """The straight line from the target (lifted 1 mm off the surface) to the tip crosses no surface."""
    start = point + 1e-3 * normal
    v = tip - start
    dist = float(np.linalg.norm(v))
    t_hit = rig.world.cast_rays(start[None, :], (v / dist)[None, :])[0]
    return bool(t_hit[0] >= dist)


def _mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


def format_matched(scenes: tuple[MatchedScene, ...]) -> str:
    """Per scene and mode: targets measured, SAM to the truth and to normal matching, their tilt correlation."""
    lines = ["matched placements (optics alone: every mode at the same tilt-stratified surface points, no safety "
             "checks, the tool set in place; SAM in rad)"]
    for sc in scenes:
        lines.append(f"[{sc.scene}] {sc.targets.shape[0]} targets, tilt {math.degrees(float(sc.tilt_rad.min())):.0f}"
                     f"–{math.degrees(float(sc.tilt_rad.max())):.0f}°, {sc.n_common} measured by every mode")
        lines.append(f"  {'mode':<12} {'measured':>8} {'SAM→truth':>9} {'spearman':>8} {'SAM→normal':>10} "
                     f"{'spearman':>8}")
        for m in sc.modes:
            vs = f"{'(reference)':>10} {'':>8}" if m.mode == "normal" else \
                f"{m.sam_normal_mean:>10.4f} {m.normal_spearman:>8.3f}"
            lines.append(f"  {m.mode:<12} {m.measured:>8} {m.sam_truth_mean:>9.4f} {m.truth_spearman:>8.3f} {vs}")
    return "\n".join(lines)
