"""Planning with every safety check: a 1M-point raw cloud to a checked, ordered plan at 1 cm voxels.

    python benchmarks/bench_checked_plan.py [--repeats 3]

The raw table-top scene of bench_spectral.py (table, boulder, clutter, flying pixels, a wall), where the
sim puts its objects (30 cm in front of the arm base), camera 1 m above it; the planner node's default
mode (arm-assisted). Timed, per repeat: preprocessing, the occupancy of everything seen (5 mm cells, filled
5 cm behind), Algorithm 1 with Stewart reachability (ball joints, rods) and 5 mm clearance (rolls
about the probe axis), the travel order and a checked safe path into every viewpoint; beside it the
same planning without the checks (no occupancy, no route), measured in the same run. Medians.
Target: the checked plan <= 3 s.
"""

from __future__ import annotations

import argparse
import statistics
import time
from types import SimpleNamespace

import numpy as np
from bench_spectral import raw_scene

from prospect_flow.kinematics.collision import EndEffectorBodies
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.nodes.planner import Params, occupancy
from prospect_flow.planning.motions import MotionConfig, plan_route
from prospect_flow.planning.preprocess import PreprocessConfig, preprocess
from prospect_flow.planning.viewpoints import PlanConfig, PlanMode, plan_viewpoints


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--target-s", type=float, default=3.0, help="the checked planning time aimed at")
    args = ap.parse_args()
    import open3d  # noqa: F401  (import cost is not planning time)

    # where the sim puts its objects (sim.scene_center_m): in the UR3's reach, camera 1 m above
    shift = np.array([0.30, 0.0, 0.0])
    raw = raw_scene(args.points, np.random.default_rng(0)) + shift
    camera = shift + [0.0, 0.0, 1.0]
    pre = PreprocessConfig(crop_min_m=tuple(shift + (-0.6, -0.6, -0.05)), crop_max_m=tuple(shift + (0.6, 0.6, 0.6)))
    g = StewartGeometry.prospect()
    bodies = EndEffectorBodies.from_geometry(g)
    home = (0.0, 0.0, float(g.neutral_height))
    # the planner node's: the default mode, the arm point the platform's home height above the tip
    config = PlanConfig(voxel_size_m=0.01, arm_offset_m=home, stewart_home_m=home, mode=PlanMode(Params().mode))
    plain, checked, last = [], [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        clean = preprocess(raw, config=pre)
        plan_viewpoints(clean.points, config=config, geometry=g)
        plain.append(time.perf_counter() - t0)

        t0 = time.perf_counter()
        clean = preprocess(raw, config=pre)
        seen = occupancy(raw, clean, camera, Params())
        t_occ = time.perf_counter() - t0
        plan = plan_viewpoints(clean.points, config=config, geometry=g, occupancy=seen)
        t_plan = time.perf_counter() - t0
        top = float(clean.points[:, 2].max()) + config.scan_distance_m + home[2]
        trip = plan_route(plan, seen, bodies, g, config=MotionConfig(), top_z_m=top)
        checked.append(time.perf_counter() - t0)
        last = SimpleNamespace(occ=t_occ, plan=t_plan, n=len(plan), dropped=len(plan.dropped), kept=len(trip.order),
                               blocked=len(trip.blocked), poses=trip.checked, coverage=plan.coverage)
        print(f"run: unchecked {plain[-1]:.2f} s; checked {checked[-1]:.2f} s (preprocess + occupancy {t_occ:.2f} s, "
              f"+ plan {t_plan - t_occ:.2f} s, + order and paths {checked[-1] - t_plan:.2f} s)", flush=True)
    p, c = statistics.median(plain), statistics.median(checked)
    print(f"{args.points:,}-point raw cloud, 1 cm voxels: unchecked {p:.2f} s, checked {c:.2f} s "
          f"({c / p:.1f}x; target <= {args.target_s:g} s: {'met' if c <= args.target_s else 'MISSED'}); "
          f"{last.n} viewpoints kept "
          f"({last.dropped} dropped), {last.kept} routed "
          f"({last.blocked} blocked, {last.poses} poses checked), coverage {last.coverage:.3f}")


if __name__ == "__main__":
    main()
