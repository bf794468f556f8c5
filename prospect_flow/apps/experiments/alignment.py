"""Probe alignment over a ColorChecker patch (paper §V-B, Fig. 7): nominal vs lifted vs tilted probe.

The simulated rig's devices are driven directly (experiments.bench: platform at neutral through the
servos, warm lamps, dark and white references), the arm places the probe from the platform's true
pose, and each case is one calibrated capture. The footprint's
material shares are the sim's ground truth (collected power per endmember).

Cases (paper): the probe 3 cm along the patch normal looking at its centre; the same orientation
lifted 12 mm along world z; tilted by 11° and 17° about the fiber tip (the tip stays put: fixed
T_stew,xy as in Fig. 7), leaning toward `tilt_azimuth_rad` (0: toward +x, the next patch of the row).
A second nominal capture gives the noise floor of SAM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prospect_flow.errors import ConfigError
from prospect_flow.spectral.sam import sam

__all__ = ["AlignmentCase", "AlignmentResult", "format_alignment", "run_alignment"]

SCAN_DISTANCE_M = 0.03  # paper: nominal working distance
LIFT_M = 0.012  # paper: +12 mm along z
TILTS_DEG = (11.0, 17.0)  # paper: two angular offsets
NORMAL_RADIUS_M = 0.005  # scene samples averaged for the patch normal
QUICK_POINTS = 100_000  # scene samples in quick mode (the sim default is 400 000)


@dataclass(frozen=True, slots=True)
class AlignmentCase:
    """One probe placement: its calibrated spectrum and what its footprint held."""

    label: str
    tip: np.ndarray  # (3,) m, world: true fiber tip during the capture
    axis: np.ndarray  # (3,) true probe axis
    distance_m: float  # tip to the patch plane along its normal
    tilt_rad: float  # probe axis to −normal
    reflectance: np.ndarray  # (B,) calibrated
    sam_to_nominal: float  # rad
    sam_to_truth: float  # rad, to the patch's true reflectance
    target_fraction: float  # share of collected power from the target patch
    neighbour_fraction: float  # from the other ColorChecker patches
    frame_fraction: float  # from the chart's frame (gaps between patches, border)
    footprint_points: int  # scene samples in the footprint (the integrated elements × the samples each stands for)
    footprint_radius_m: float  # power-weighted RMS distance of the footprint from its centroid


@dataclass(frozen=True, slots=True)
class AlignmentResult:
    seed: int
    patch: str
    wavelengths_nm: np.ndarray
    cases: tuple[AlignmentCase, ...]
    view: Path | None

    def case(self, label: str) -> AlignmentCase:
        return next(c for c in self.cases if c.label == label)


def run_alignment(
    out: Path | None = None,
    *,
    seed: int = 0,
    quick: bool = False,
    patch: str = "red",
    tilt_azimuth_rad: float = 0.0,
    document=None,
) -> AlignmentResult:
    """Nominal, repeat, +12 mm lift and 11°/17° tilts over checker patch `patch`; a Rerun view in `out`."""
    from dataclasses import replace

    from prospect_flow.apps.experiments.bench import probe_bench
    from prospect_flow.rig.config import sim_world
    from prospect_flow.rig.document import default_document
    from prospect_flow.sim.spectra import COLORCHECKER_NAMES

    rig_config = (document if document is not None else default_document()).rig  # [sim] and [stewart]
    sim = replace(rig_config.sim, scene="checker", **({"n_points": QUICK_POINTS} if quick else {}))
    with sim_world(replace(rig_config, sim=sim), seed=seed) as rig:
        scene, spec = rig.scene, rig.spectrometer
        key = f"patch:{patch}"
        if key not in scene.landmarks:
            names = ", ".join(k.removeprefix("patch:") for k in scene.landmarks if k.startswith("patch:"))
            raise ConfigError(f"alignment: no checker patch {patch!r} (known: {names})")
        centre = np.asarray(scene.landmarks[key])
        normal = _surface_normal(scene, centre)
        target = scene.endmember_names.index(patch)
        others = [scene.endmember_names.index(n) for n in COLORCHECKER_NAMES if n != patch]
        frame = scene.endmember_names.index("frame")
        bench = probe_bench(rig)  # the platform at neutral through the servos: its true pose carries their errors

        nominal_tip = centre + SCAN_DISTANCE_M * normal
        placements = [("nominal", nominal_tip, -normal), ("nominal (repeat)", nominal_tip, -normal),
                      (f"lift +{LIFT_M * 1e3:.0f} mm", nominal_tip + LIFT_M * np.array([0.0, 0.0, 1.0]), -normal)]
        lean = np.array([math.cos(tilt_azimuth_rad), math.sin(tilt_azimuth_rad), 0.0])
        lean -= (lean @ normal) * normal  # in the patch plane
        lean /= np.linalg.norm(lean)
        for deg in TILTS_DEG:
            a = math.radians(deg)
            placements.append((f"tilt {deg:.0f}°", nominal_tip, -math.cos(a) * normal + math.sin(a) * lean))

        truth = scene.endmembers[target]
        cases, footprints = [], []
        for label, tip, axis in placements:
            rig.arm.move_tool(*rig.tool_pose_for_probe(tip, axis, platform=rig.platform_pose()))
            reflectance = bench.calibrated()
            fp = spec.last_footprint
            shares = fp.material_fractions(scene)
            true_tip, true_axis = rig.probe()
            nominal = cases[0].reflectance if cases else reflectance
            footprints.append(fp)
            cases.append(AlignmentCase(
                label=label, tip=true_tip, axis=true_axis,
                distance_m=float((true_tip - centre) @ normal),
                tilt_rad=float(np.arccos(np.clip(-true_axis @ normal, -1.0, 1.0))),
                reflectance=reflectance,
                sam_to_nominal=float(sam(nominal, reflectance)),
                sam_to_truth=float(sam(reflectance, truth)),
                target_fraction=float(shares[target]),
                neighbour_fraction=float(shares[others].sum()),
                frame_fraction=float(shares[frame]),
                footprint_points=round(fp.indices.size * fp.stride),
                footprint_radius_m=_footprint_radius(scene.points[fp.indices], fp.weights),
            ))
        result_cases = tuple(cases)
        view = None
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            view = out / "alignment.rrd"
            _write_view(view, scene, spec.wavelengths_nm, result_cases, footprints, truth)
    return AlignmentResult(seed, patch, np.array(spec.wavelengths_nm), result_cases, view)


def _surface_normal(scene, centre: np.ndarray) -> np.ndarray:
    """Mean unit normal of the scene samples within NORMAL_RADIUS_M of `centre`, pointing up."""
    near = np.linalg.norm(scene.points - centre, axis=1) < NORMAL_RADIUS_M
    if not near.any():
        raise ConfigError(f"alignment: no surface sample within {NORMAL_RADIUS_M} m of {centre.tolist()}")
    n = scene.normals[near].astype(np.float64).mean(axis=0)
    n /= np.linalg.norm(n)
    return n if n[2] >= 0 else -n


def _footprint_radius(points: np.ndarray, weights: np.ndarray) -> float:
    if points.shape[0] == 0 or not weights.sum() > 0:
        return math.nan
    w = weights / weights.sum()
    c = w @ points
    return float(math.sqrt(w @ np.sum((points - c) ** 2, axis=1)))


def format_alignment(result: AlignmentResult) -> str:
    """One row per probe placement: geometry, SAM to nominal and to the truth, footprint composition."""
    lines = [
        f"alignment: checker patch {result.patch!r}, seed {result.seed}; footprint shares are of collected power",
        f"  {'case':<17} {'dist mm':>7} {'tilt°':>6} {'SAM→nominal':>11} {'SAM→truth':>9} {'target':>7} "
        f"{'neighbours':>10} {'frame':>6} {'points':>6} {'r_fp mm':>7}",
    ]
    for c in result.cases:
        lines.append(
            f"  {c.label:<17} {c.distance_m * 1e3:>7.1f} {math.degrees(c.tilt_rad):>6.1f} {c.sam_to_nominal:>11.4f} "
            f"{c.sam_to_truth:>9.4f} {c.target_fraction:>7.3f} {c.neighbour_fraction:>10.3f} {c.frame_fraction:>6.3f} "
            f"{c.footprint_points:>6} {c.footprint_radius_m * 1e3:>7.2f}"
        )
    lines.append("  paper (Fig. 7): lift and tilts change the spectrum's shape; no numbers published")
    if result.view is not None:
        lines.append(f"wrote {result.view}")
    return "\n".join(lines)


def _write_view(path: Path, scene, wavelengths: np.ndarray, cases, footprints, truth: np.ndarray) -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    from prospect_flow.viz.rrd_file import rrd_file

    blueprint = rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="/world", name="footprints"),
                                             rrb.Spatial2DView(origin="/spectra", name="reflectance vs nm")),
                              collapse_panels=True)
    rec = rr.RecordingStream("prospect_flow_alignment")
    with rrd_file(rec, path, blueprint=blueprint):
        palette = [(230, 230, 230), (160, 160, 160), (255, 170, 0), (0, 170, 255), (170, 0, 255)]
        strip = np.column_stack([wavelengths, truth])
        rec.log("/spectra/truth", rr.LineStrips2D([strip], colors=[(255, 0, 0)]), static=True)
        for k, (case, fp) in enumerate(zip(cases, footprints, strict=True)):
            name = "".join(ch for ch in case.label.replace(" ", "_").replace("°", "deg") if ch.isalnum() or ch == "_")
            colour = palette[k % len(palette)]
            rec.log(f"/spectra/{name}", rr.LineStrips2D([np.column_stack([wavelengths, case.reflectance])],
                                                        colors=[colour]), static=True)
            rec.log(f"/world/{name}/footprint", rr.Points3D(scene.points[fp.indices], colors=[colour], radii=0.0005),
                    static=True)
            rec.log(f"/world/{name}/probe", rr.Arrows3D(origins=[case.tip], vectors=[case.axis * case.distance_m],
                                                         colors=[colour]), static=True)
        near = np.linalg.norm(scene.points[:, :2] - cases[0].tip[:2], axis=1) < 0.08
        rgb = np.clip(scene.reflectance(np.flatnonzero(near))[:, [int(np.argmin(np.abs(wavelengths - nm)))
                                                                  for nm in (650.0, 580.0, 520.0)]], 0, 1)
        rec.log("/world/chart", rr.Points3D(scene.points[near], colors=(rgb * 255).astype(np.uint8), radii=0.0004),
                static=True)
