"""Kinematic validation (paper §IV-B): random platform poses commanded through the kinematics node and
the sim's servos; the true pose comes from the sim (FK of the true servo output angles), standing in
for the paper's motion capture.

Poses are drawn uniformly in the paper's box (z ± 20 mm about neutral, θ and φ ± 0.4 rad, x = y =
ψ = 0) and only those IK reaches are kept, in draw order; each is commanded from where the last one
left the servos, as on the bench. The kinematics and sim nodes run on one in-process bus: STEWART_TARGET
→ kinematics (IK, ticks) → SERVO_COMMAND → sim servos (settle) → SERVO_STATE → kinematics (FK of the
encoders) → STEWART_MEASURED.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prospect_flow import topics
from prospect_flow.apps.experiments.paper import PAPER_KINEMATICS
from prospect_flow.errors import ProspectError
from prospect_flow.kinematics.metrics import PoseErrorStats, pose_error_stats, rotation_error

__all__ = ["KinematicsResult", "format_kinematics", "run_kinematics"]

FULL_POSES = 500
QUICK_POSES = 30
SIM_POINTS = 1000  # the scene is not looked at: the smallest sim scene


@dataclass(frozen=True, slots=True)
class KinematicsResult:
    """Commanded vs true platform poses (Stewart base frame) and the paper's error statistics."""

    seed: int
    drawn: int  # poses drawn from the box
    refused: int  # refused by the kinematics node after the reachability filter (expected 0)
    commanded_translation: np.ndarray  # (n, 3) m
    commanded_rotation: np.ndarray  # (n, 3, 3)
    true_translation: np.ndarray  # (n, 3) m, sim ground truth
    true_rotation: np.ndarray  # (n, 3, 3)
    measured_translation: np.ndarray  # (n, 3) m, FK of the present ticks (the node's STEWART_MEASURED)
    measured_rotation: np.ndarray  # (n, 3, 3)
    stats: PoseErrorStats  # true vs commanded, as the paper reports it
    encoder_stats: PoseErrorStats  # true vs measured: what the encoders miss
    csv: Path | None

    @property
    def n(self) -> int:
        return int(self.commanded_translation.shape[0])

    @property
    def reachable_fraction(self) -> float:
        return self.n / self.drawn if self.drawn else math.nan


def run_kinematics(
    out: Path | None = None, *, seed: int = 0, quick: bool = False, n_poses: int | None = None, document=None
) -> KinematicsResult:
    """Command `n_poses` reachable random poses (default 500, quick 30) and compare with the sim's truth,
    on the rig of `document` (a ScanDocument; default: the built-in one)."""
    from dataclasses import replace

    from prospect_flow.kinematics.rotations import euler_zyx_to_matrix
    from prospect_flow.kinematics.stewart import PoseBox, inverse_kinematics
    from prospect_flow.messages import pb
    from prospect_flow.messages.geometry import from_pose, to_pose
    from prospect_flow.rig.document import default_document
    from prospect_flow.runtime.bus.inprocess import InProcessBus

    n = n_poses if n_poses is not None else (QUICK_POSES if quick else FULL_POSES)
    doc = document if document is not None else default_document()
    doc = replace(doc, rig=replace(doc.rig, sim=replace(doc.rig.sim, scene="checker", n_points=SIM_POINTS)))
    doc = doc.with_nodes(("sim", "kinematics")).with_scan(seed=seed).resolved()
    geometry = doc.rig.stewart
    box = PoseBox.paper_validation(geometry)
    rng = np.random.default_rng(seed)
    translations, rotations, drawn = [], [], 0
    while (need := n - len(translations)) > 0:
        t, e = box.sample(max(2 * need, 16), seed=int(rng.integers(2**63)))
        keep = np.flatnonzero(inverse_kinematics(t, geometry=geometry, euler=e).reachable)[:need]
        drawn += int(keep[-1]) + 1 if keep.size == need else t.shape[0]  # draws up to the last one kept
        translations.extend(t[keep])
        rotations.extend(euler_zyx_to_matrix(e[keep]))

    with InProcessBus() as bus:
        sim, kin = doc.host("sim", bus), doc.host("kinematics", bus)
        measured: list[pb.StewartPose] = []
        refusals: list[str] = []
        bus.subscribe(topics.STEWART_MEASURED.key, lambda env: measured.append(env.decode()))
        bus.subscribe(topics.NODE_ERROR.key_for("kinematics"), lambda env: refusals.append(env.decode().detail))
        bus.subscribe(topics.NODE_ERROR.key_for("servo"), lambda env: refusals.append(env.decode().detail))
        rig = sim.node.rig
        true_t, true_r, meas_t, meas_r, cmd_t, cmd_r = [], [], [], [], [], []
        for k, (t, r) in enumerate(zip(translations, rotations, strict=True)):
            target = pb.StewartPose()
            target.header.stamp_ns = rig.clock.now_ns()
            target.header.acquisition_id = k
            to_pose(t, r, out=target.pose)
            before, refused_before = len(measured), len(refusals)
            bus.publish(topics.STEWART_TARGET.key, target)
            bus.run_until_idle()
            if len(refusals) > refused_before:
                continue
            if len(measured) != before + 1:
                raise ProspectError(f"kinematics: pose {k} got {len(measured) - before} measured poses, expected 1")
            pose = rig.platform_pose()
            mt, mr = from_pose(measured[before].pose)
            cmd_t.append(t)
            cmd_r.append(r)
            true_t.append(pose.translation)
            true_r.append(pose.rotation)
            meas_t.append(mt)
            meas_r.append(mr)
        kin.close()
        sim.node.rig.close()
        sim.close()
    if not cmd_t:
        raise ProspectError(f"kinematics: every pose was refused ({refusals[0] if refusals else 'no reason'})")
    arrays = [np.array(a) for a in (cmd_t, cmd_r, true_t, true_r, meas_t, meas_r)]
    stats = pose_error_stats(arrays[2], arrays[3], arrays[0], arrays[1])
    encoder = pose_error_stats(arrays[2], arrays[3], arrays[4], arrays[5])
    path = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        path = out / "kinematics.csv"
        _write_csv(path, *arrays[:4])
    return KinematicsResult(seed, drawn, len(refusals), *arrays, stats, encoder, path)


def _write_csv(path: Path, cmd_t, cmd_r, true_t, true_r) -> None:
    """Per pose: commanded x, y, z (m), ψ, θ, φ (rad, ZYX), true x, y, z, position error (m), quaternion error (rad)."""
    from prospect_flow.kinematics.rotations import matrix_to_euler_zyx

    pos = np.linalg.norm(true_t - cmd_t, axis=1)
    rot = rotation_error(true_r, cmd_r)
    euler = matrix_to_euler_zyx(cmd_r).reshape(-1, 3)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x_m", "y_m", "z_m", "psi_rad", "theta_rad", "phi_rad", "true_x_m", "true_y_m", "true_z_m",
                    "position_error_m", "rotation_error_rad"])
        for row in zip(*cmd_t.T, *euler.T, *true_t.T, pos, rot, strict=True):
            w.writerow([f"{v:.9g}" for v in row])


def format_kinematics(result: KinematicsResult) -> str:
    """The paper's kinematic accuracy line from the simulation, with the paper's figures beside it."""
    s, e, p = result.stats, result.encoder_stats, PAPER_KINEMATICS
    lines = [
        f"kinematics: {result.n} reachable poses of {result.drawn} drawn ({result.reachable_fraction:.1%}) in the "
        f"paper's box (z ± 20 mm, θ, φ ± 0.4 rad), seed {result.seed}; {result.refused} refused by the nodes",
        f"  {'true vs commanded':<22} {'RMSE mm':>8} {'|Δp| mm mean ± σ':>18} {'q_err rad mean ± σ':>20}",
        f"  {'sim':<22} {s.position_rmse * 1e3:>8.2f} {s.position_mean * 1e3:>9.2f} ± {s.position_std * 1e3:<6.2f} "
        f"{s.rotation_mean:>10.4f} ± {s.rotation_std:<7.4f}",
        f"  {'paper (mocap)':<22} {'':>8} {p.position_m * 1e3:>9.2f} ± {p.position_std_m * 1e3:<6.2f} "
        f"{p.rotation_rad:>10.4f} ± {p.rotation_std_rad:<7.4f}",
        f"  {'sim, true vs encoders':<22} {e.position_rmse * 1e3:>8.2f} {e.position_mean * 1e3:>9.2f} ± "
        f"{e.position_std * 1e3:<6.2f} {e.rotation_mean:>10.4f} ± {e.rotation_std:<7.4f}",
    ]
    if result.csv is not None:
        lines.append(f"wrote {result.csv}")
    return "\n".join(line.rstrip() for line in lines)
