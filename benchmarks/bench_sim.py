"""Simulated rig speed: spectra on a 1M-point scene, depth frames, ToF readings, arm moves, scene builds.

A spectrum is one `capture(1)` after the probe moved (so the footprint is recomputed: cone query on
the 1M points, visibility ray casts, radiometry, detector noise); a repeated capture at the same pose
reuses the footprint and is timed too. Viewpoints: 3 cm along the true surface normal of random
upward-facing object samples. Medians over the viewpoints; wall time, one process.

Run: python benchmarks/bench_sim.py [--points 1000000] [--views 60] [--frames 10] [--scenes boulder checker]
Target (issue 5): < 20 ms per simulated spectrum on a 1M-point scene.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass

import numpy as np

from prospect_flow.errors import UnreachablePoseError
from prospect_flow.kinematics.stewart import StewartGeometry
from prospect_flow.sim import PartKind, SimRig, SimRigConfig, build_scene


@dataclass(frozen=True, slots=True)
class Config:
    points: int = 1_000_000
    views: int = 60
    frames: int = 10
    scenes: tuple[str, ...] = ("boulder", "checker", "slab")
    seed: int = 0


def median_ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


def bench_scene(name: str, cfg: Config) -> None:
    t = time.perf_counter()
    scene = build_scene(name, n_points=cfg.points, seed=cfg.seed)
    build = time.perf_counter() - t
    t = time.perf_counter()
    rig = SimRig(SimRigConfig(scene=name, n_points=cfg.points, seed=cfg.seed), geometry=StewartGeometry.prospect())
    rig_s = time.perf_counter() - t
    rng = np.random.default_rng(cfg.seed)
    upward = np.flatnonzero((scene.part == PartKind.OBJECT) & (scene.normals[:, 2] > 0.8))
    picks = rng.choice(upward, cfg.views + 1, replace=False)
    rig.tof_lamp.set_lamps(True)
    rig.wait(1_000_000_000)
    spectrum, repeat, moves, tof, hits = [], [], [], [], []
    first, unreachable = None, 0
    for i in picks:
        tip = scene.points[i] + 0.03 * scene.normals[i]
        t = time.perf_counter()
        try:
            rig.arm.move_tool(*rig.tool_pose_for_probe(tip, -scene.normals[i].astype(float)))
        except UnreachablePoseError:
            unreachable += 1
            continue
        t1 = time.perf_counter()
        rig.spectrometer.capture(1)
        t2 = time.perf_counter()
        rig.spectrometer.capture(1)
        t3 = time.perf_counter()
        rig.tof_lamp.read_ranges()
        t4 = time.perf_counter()
        if first is None:  # the first query also builds the associator's grid and the ray-casting scene
            first = t2 - t1
            continue
        moves.append(t1 - t)
        spectrum.append(t2 - t1)
        repeat.append(t3 - t2)
        tof.append(t4 - t3)
        hits.append(rig.spectrometer.last_footprint.indices.size)
    frames = []
    for _ in range(cfg.frames):
        t = time.perf_counter()
        cloud = rig.camera.capture()
        frames.append(time.perf_counter() - t)
    target = "met" if median_ms(spectrum) < 20 else "MISSED"
    print(
        f"[{name}] {len(scene):,} points, {scene.triangles.shape[0]:,} triangles: "
        f"build {build:.2f} s, rig {rig_s:.2f} s"
    )
    print(
        f"  spectrum, new pose (cone + visibility + radiometry + noise)  median {median_ms(spectrum):7.2f} ms"
        f"  (p90 {np.percentile(spectrum, 90) * 1e3:.2f} ms; {statistics.median(hits):.0f} visible points;"
        f" target < 20 ms: {target}); first call {first * 1e3:.0f} ms"
    )
    print(f"  spectrum, same pose (footprint cached)                       median {median_ms(repeat):7.2f} ms")
    print(f"  ToF reading (3 sensors × 19 rays)                            median {median_ms(tof):7.2f} ms")
    print(f"  arm move (UR3 IK)                                            median {median_ms(moves):7.2f} ms")
    c = rig.camera
    print(
        f"  depth frame {c.width}×{c.height} ({cloud.shape[0]:,} points)                   "
        f"median {median_ms(frames):7.2f} ms"
    )
    sim_s = rig.clock.now_ns() / 1e9
    print(
        f"  sim time {sim_s:.1f} s for {len(spectrum) + 1} viewpoints ({unreachable} unreachable for the arm, "
        f"skipped) and {cfg.frames} frames"
    )


def main(cfg: Config) -> None:
    for name in cfg.scenes:
        bench_scene(name, cfg)


def parse_args() -> Config:
    defaults = Config()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=defaults.points)
    parser.add_argument("--views", type=int, default=defaults.views)
    parser.add_argument("--frames", type=int, default=defaults.frames)
    parser.add_argument("--scenes", nargs="+", default=list(defaults.scenes))
    parser.add_argument("--seed", type=int, default=defaults.seed)
    args = parser.parse_args()
    return Config(args.points, args.views, args.frames, tuple(args.scenes), args.seed)


if __name__ == "__main__":
    main(parse_args())
