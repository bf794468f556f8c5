"""Kinematics speed: vectorised Stewart IK vs a per-pose loop of the same formula, FK, arm IK.

Run: python benchmarks/bench_kinematics.py [--poses 1000000] [--loop-poses 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prospect_flow.kinematics.rotations import euler_zyx_to_matrix
from prospect_flow.kinematics.stewart import (
    PoseBox,
    StewartGeometry,
    forward_kinematics,
    inverse_kinematics,
    workspace,
)


@dataclass(frozen=True, slots=True)
class Config:
    poses: int = 1_000_000
    loop_poses: int = 20_000
    repeats: int = 5
    fk_poses: int = 200
    arm_targets: int = 100
    seed: int = 0


def median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def scalar_ik(translations: list, rotations: list, g: StewartGeometry) -> list:
    """The same formula as the vectorised IK, one pose and one leg at a time, in plain Python floats."""
    b, p = g.base_anchors.tolist(), g.platform_anchors.tolist()
    cb, sb = np.cos(g.beta).tolist(), np.sin(g.beta).tolist()
    two_lh, k = 2.0 * g.horn_length, g.rod_length**2 - g.horn_length**2
    out = []
    for t, r in zip(translations, rotations, strict=True):
        angles = []
        for i in range(6):
            px, py, pz = p[i]
            lx = t[0] + r[0][0] * px + r[0][1] * py + r[0][2] * pz - b[i][0]
            ly = t[1] + r[1][0] * px + r[1][1] * py + r[1][2] * pz - b[i][1]
            lz = t[2] + r[2][0] * px + r[2][1] * py + r[2][2] * pz - b[i][2]
            a_ = two_lh * lz
            b_ = two_lh * (cb[i] * lx + sb[i] * ly)
            c_ = lx * lx + ly * ly + lz * lz - k
            d_ = math.sqrt(max(a_ * a_ + b_ * b_ - c_ * c_, 0.0))
            angles.append(math.atan2(c_ * a_ - d_ * b_, d_ * a_ + c_ * b_))
        out.append(angles)
    return out


def numpy_per_pose_ik(translations: np.ndarray, rotations: np.ndarray, g: StewartGeometry) -> list:
    """The public function called once per pose: what a caller without batching would do."""
    return [inverse_kinematics(t, r, g).angles for t, r in zip(translations, rotations, strict=True)]


def main(cfg: Config) -> dict[str, float]:
    g = StewartGeometry.prospect()
    box = PoseBox.paper_validation(g)
    t, e = box.sample(cfg.poses, seed=cfg.seed)
    r = euler_zyx_to_matrix(e)
    results: dict[str, float] = {}

    vec = median_time(lambda: inverse_kinematics(t, r, g), cfg.repeats)
    vec_euler = median_time(lambda: inverse_kinematics(t, geometry=g, euler=e), cfg.repeats)
    n_loop = min(cfg.loop_poses, cfg.poses)
    t_list, r_list = t[:n_loop].tolist(), r[:n_loop].tolist()
    loop = median_time(lambda: scalar_ik(t_list, r_list, g), cfg.repeats)
    ref = np.array(scalar_ik(t_list, r_list, g))
    agree = float(np.max(np.abs(ref - inverse_kinematics(t[:n_loop], r[:n_loop], g).angles)))
    n_np = min(n_loop, 2000)
    per_call = median_time(lambda: numpy_per_pose_ik(t[:n_np], r[:n_np], g), cfg.repeats)
    results["ik_vectorised_poses_per_s"] = cfg.poses / vec
    results["ik_vectorised_euler_poses_per_s"] = cfg.poses / vec_euler
    results["ik_loop_poses_per_s"] = n_loop / loop
    results["ik_speedup"] = (loop / n_loop) / (vec / cfg.poses)
    results["ik_speedup_vs_per_pose_calls"] = (per_call / n_np) / (vec / cfg.poses)
    print(f"Stewart IK, {cfg.poses} poses in the paper's validation box, median of {cfg.repeats}:")
    print(
        f"  vectorised (rotation matrices): {vec:.3f} s = "
        f"{results['ik_vectorised_poses_per_s'] / 1e6:.2f} M poses/s"
    )
    print(
        f"  vectorised (Euler angles):      {vec_euler:.3f} s = "
        f"{results['ik_vectorised_euler_poses_per_s'] / 1e6:.2f} M poses/s"
    )
    print(
        f"  scalar loop ({n_loop} poses):     {loop:.3f} s = "
        f"{results['ik_loop_poses_per_s'] / 1e3:.1f} k poses/s"
    )
    print(f"  speed-up vectorised/loop: {results['ik_speedup']:.0f}x (max |Δα| between them {agree:.1e} rad)")
    print(
        f"  per-pose calls of inverse_kinematics ({n_np} poses): {per_call / n_np * 1e6:.1f} µs per pose, "
        f"vectorised is {results['ik_speedup_vs_per_pose_calls']:.0f}x faster"
    )

    ok = inverse_kinematics(t[: cfg.fk_poses * 50], r[: cfg.fk_poses * 50], g)
    angles = ok.angles[ok.reachable]
    single = angles[: cfg.fk_poses]
    per_pose = []
    for a in single:
        t0 = time.perf_counter()
        forward_kinematics(a, g)
        per_pose.append(time.perf_counter() - t0)
    batch = median_time(lambda: forward_kinematics(angles, g), cfg.repeats)
    results["fk_single_s"] = statistics.median(per_pose)
    results["fk_batched_per_pose_s"] = batch / len(angles)
    print("Stewart FK (Newton on rod lengths, from the neutral pose, to 1e-12 m):")
    print(f"  one pose per call: median {results['fk_single_s'] * 1e6:.0f} µs over {len(single)} poses")
    print(f"  batched ({len(angles)} poses): {results['fk_batched_per_pose_s'] * 1e6:.2f} µs per pose")

    rep = workspace(g, n=200_000, seed=cfg.seed)
    results["workspace_fraction"] = rep.reachable_fraction
    print(
        f"Workspace, paper validation box (z ± 20 mm, θ, φ ± 0.4 rad), {rep.n} poses: "
        f"{rep.reachable_fraction:.3f} ± {rep.standard_error:.3f} reachable "
        f"({rep.no_solution_fraction:.3f} no IK solution, {rep.window_fraction:.3f} outside servo window)"
    )

    from prospect_flow.kinematics.arm import ArmModel  # pinocchio only for this part

    arm = ArmModel.ur3()
    rng = np.random.default_rng(cfg.seed)
    qs = rng.uniform(-math.pi, math.pi, (cfg.arm_targets, 6))
    tt, rr = arm.forward(qs)
    per_target, successes = [], 0
    for ti, ri in zip(tt, rr, strict=True):
        t0 = time.perf_counter()
        res = arm.inverse(ti, ri)
        per_target.append(time.perf_counter() - t0)
        successes += res.success
    results["arm_ik_median_s"] = statistics.median(per_target)
    results["arm_ik_mean_s"] = statistics.fmean(per_target)
    print(
        f"UR3 IK (DLS, random FK targets): median {results['arm_ik_median_s'] * 1e3:.2f} ms, "
        f"mean {results['arm_ik_mean_s'] * 1e3:.2f} ms per target, {successes}/{cfg.arm_targets} reached"
    )
    return results


def parse_args() -> Config:
    default = Config()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=default.poses)
    parser.add_argument("--loop-poses", type=int, default=default.loop_poses)
    parser.add_argument("--repeats", type=int, default=default.repeats)
    parser.add_argument("--arm-targets", type=int, default=default.arm_targets)
    a = parser.parse_args()
    return Config(poses=a.poses, loop_poses=a.loop_poses, repeats=a.repeats, arm_targets=a.arm_targets)


if __name__ == "__main__":
    main(parse_args())
