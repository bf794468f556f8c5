"""Clearance queries on a recorded scan: the occupancy the planner node builds from its camera cloud, then
clearance() of every acquisition's measured end-effector pose (probe, platform, base; then with the
horns and rods; then only below a 5 mm horizon, as the planner asks).

Run: python benchmarks/bench_collision.py [--recording recordings/scan-boulder.mcap] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prospect_flow import topics
from prospect_flow.kinematics.collision import EndEffectorBodies, clearance
from prospect_flow.kinematics.rotations import Pose
from prospect_flow.kinematics.stewart import inverse_kinematics
from prospect_flow.messages.geometry import cloud_points_in_frame, from_pose
from prospect_flow.nodes.planner import Params, occupancy
from prospect_flow.planning.preprocess import PreprocessConfig, preprocess
from prospect_flow.rig.document import document_from_recording
from prospect_flow.runtime.recording import RecordingReader

BOULDER = Path(__file__).resolve().parent.parent / "recordings" / "scan-boulder.mcap"


@dataclass(frozen=True, slots=True)
class Config:
    recording: Path = BOULDER
    repeats: int = 5


def main(config: Config) -> None:
    with RecordingReader(config.recording) as reader:
        geometry = document_from_recording(reader.metadata(), source=str(config.recording)).rig.stewart
        camera = next(m.envelope.decode() for m in reader.messages([topics.CAMERA_POINTS.key]))
        acquisitions = [m.envelope.decode() for m in reader.messages([topics.ACQUISITION.key])]
    points = cloud_points_in_frame(camera)
    clean = preprocess(points, config=PreprocessConfig())
    t0 = time.perf_counter()
    seen = occupancy(points, clean, from_pose(camera.pose)[0], Params())
    built = time.perf_counter() - t0
    print(f"{config.recording.name}: {len(points)} camera points -> {seen.cells} cells of "
          f"{seen.resolution_m * 1e3:g} mm in {built * 1e3:.0f} ms")
    bodies = EndEffectorBodies.from_geometry(geometry)
    poses = []
    for acq in acquisitions:
        platform = Pose(*from_pose(acq.stewart_pose))
        ik = inverse_kinematics(platform.translation, platform.rotation, geometry)
        poses.append((Pose(*from_pose(acq.arm_pose)), platform, ik.angles if bool(ik.reachable) else None))
    for label, rods, horizon in (("probe + platform + base", False, np.inf), ("+ horns and rods", True, np.inf),
                                 ("probe + platform + base, 5 mm horizon", False, 0.005),
                                 ("+ horns and rods, 5 mm horizon", True, 0.005)):
        passes = []
        for _ in range(config.repeats):
            t0 = time.process_time()
            for tool, platform, angles in poses:
                clearance(seen, bodies, tool, platform, angles if rods else None, horizon_m=horizon)
            passes.append((time.process_time() - t0) / len(poses))
        print(f"  {label}: median {statistics.median(passes) * 1e6:.0f} µs CPU per query "
              f"(best pass {min(passes) * 1e6:.0f} µs; {len(poses)} poses x {config.repeats})")
    found = [clearance(seen, bodies, tool, platform, angles) for tool, platform, angles in poses]
    d = np.array([c.distance_m for c in found])
    print(f"  closest: {found[int(np.argmin(d))].describe()}; {int((d < 0.005).sum())} of {len(d)} within 5 mm, "
          f"{int((d <= 0).sum())} touching")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recording", type=Path, default=BOULDER)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    main(Config(args.recording, args.repeats))
