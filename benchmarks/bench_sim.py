"""Simulated rig speed: spectra on a 1M-point scene, depth frames, ToF readings, arm moves, scene builds.

A spectrum is one `capture(1)` after the probe moved (so the footprint is recomputed: cone query on
the 1M points, visibility ray casts, radiometry, detector noise); a repeated capture at the same pose
reuses the footprint and is timed too. Viewpoints: 3 cm along the true surface normal of random
upward-facing object samples. Medians over the viewpoints; wall time, one process.

The previous light model (Lambertian bodies, lamps unshadowed, no room light, every cone sample
integrated: `old_footprint` below, from sim.optics.collection_weights) is timed at the same poses in
the same run, and the new-pose cost is reported as a ratio of the medians.

Run: python benchmarks/bench_sim.py [--points 1000000] [--views 60] [--frames 10] [--scenes boulder checker]
Target (issues 5, 14): ≤ 20 ms median per new-pose spectrum on a 1M-point scene.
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
from prospect_flow.sim.contact import ContactStopError
from prospect_flow.sim.optics import collection_weights


@dataclass(frozen=True, slots=True)
class Config:
    points: int = 1_000_000
    views: int = 60
    frames: int = 10
    scenes: tuple[str, ...] = ("boulder", "checker", "slab")
    seed: int = 0


def median_ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


def old_footprint(rig: SimRig) -> np.ndarray:
    """The previous model's footprint at the present pose: cone, visibility, Lambertian lamp light."""
    world, c = rig.world, rig.config.spectrometer
    scene, plat = world.scene, world.platform_world()
    tip, axis = plat.apply(world.layout.fiber_tip), plat.rotation @ world.layout.axis
    idx = scene.associator.query(tip, axis, world.cone_depth(tip, axis, c.max_cone_depth_m))
    pts, nrm = scene.points[idx], scene.normals[idx].astype(np.float64)
    v = pts - tip
    s = np.sqrt(np.einsum("ij,ij->i", v, v))
    front = (np.einsum("ij,ij->i", nrm, v) < 0.0) & (s > 0.0)
    idx, pts, nrm, v, s = idx[front], pts[front], nrm[front], v[front], s[front]
    t_hit, _, _ = world.cast_rays(np.broadcast_to(tip, pts.shape), v / s[:, None])
    seen = t_hit >= s - c.visibility_tolerance_m
    idx, pts, nrm = idx[seen], pts[seen], nrm[seen]
    lamps, axes = world.lamp_geometry()
    w = collection_weights(pts, nrm, scene.area_m2[idx].astype(np.float64), tip, axis, plat.apply(lamps),
                           axes @ plat.rotation.T, world.config.lamps.beam_exponent)
    return scene.endmember_weights(idx, w) @ scene.endmembers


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
    spectrum, repeat, moves, tof, hits, old = [], [], [], [], [], []
    first, unreachable = None, 0
    for i in picks:
        tip = scene.points[i] + 0.03 * scene.normals[i]
        t = time.perf_counter()
        try:
            rig.arm.move_tool(*rig.tool_pose_for_probe(tip, -scene.normals[i].astype(float)))
        except (UnreachablePoseError, ContactStopError):  # the arm cannot get there, or would touch on the way
            unreachable += 1
            continue
        t1 = time.perf_counter()
        rig.spectrometer.capture(1)
        t2 = time.perf_counter()
        rig.spectrometer.capture(1)
        t3 = time.perf_counter()
        rig.tof_lamp.read_ranges()
        t4 = time.perf_counter()
        old_footprint(rig)
        t5 = time.perf_counter()
        if first is None:  # the first query also builds the associator's grid and the ray-casting scene
            first = t2 - t1
            continue
        moves.append(t1 - t)
        spectrum.append(t2 - t1)
        repeat.append(t3 - t2)
        tof.append(t4 - t3)
        old.append(t5 - t4)
        hits.append(rig.spectrometer.last_footprint.indices.size)
    frames = []
    for _ in range(cfg.frames):
        t = time.perf_counter()
        cloud = rig.camera.capture()
        frames.append(time.perf_counter() - t)
    target = "met" if median_ms(spectrum) <= 20 else "MISSED"
    print(
        f"[{name}] {len(scene):,} points, {scene.triangles.shape[0]:,} triangles: "
        f"build {build:.2f} s, rig {rig_s:.2f} s"
    )
    print(
        f"  spectrum, new pose (cone + visibility + radiometry + noise)  median {median_ms(spectrum):7.2f} ms"
        f"  (p90 {np.percentile(spectrum, 90) * 1e3:.2f} ms; {statistics.median(hits):.0f} visible points;"
        f" target ≤ 20 ms: {target}); first call {first * 1e3:.0f} ms"
    )
    print(f"  previous model, same poses (Lambertian, no shadows/room)     median {median_ms(old):7.2f} ms"
          f"  → new / previous = {median_ms(spectrum) / median_ms(old):.2f}")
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
        f"  sim time {sim_s:.1f} s for {len(spectrum) + 1} viewpoints ({unreachable} unreachable or blocked, "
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
