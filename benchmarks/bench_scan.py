"""The default scan end to end, and replay reprocessing speed.

    python benchmarks/bench_scan.py [--repeats 3]

Runs `prospect scan`'s default (the boulder, 5 cm voxels, every node in its own process over Zenoh)
and reports simulated duration and wall time (target < 60 s wall); then reprocesses the recording
through planner, calibrator and annotator and reports the speed against the scan's simulated
duration (target >= 50x). Medians over repeats.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from prospect_flow.apps.graph import reprocess_recording
from prospect_flow.apps.scan import run_scan
from prospect_flow.runtime.supervisor import free_port


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    walls, sims, replays = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            os.environ["PROSPECT_ZENOH_PORT"] = str(free_port())
            out = Path(tmp) / f"scan{i}"
            res = run_scan(out, view=False, log=lambda s: None)
            walls.append(res.wall_s)
            sims.append(res.sim_duration_s)
            t = time.perf_counter()  # the nodes rebuilt from the recording's scan document, then reprocessed
            reprocess_recording(res.recording, out / "re.mcap", ["planner", "calibrator", "annotator"])
            replays.append(time.perf_counter() - t)
            print(f"run {i}: {res.done}/{res.planned} viewpoints, {res.sim_duration_s:.1f} s simulated, "
                  f"{res.wall_s:.1f} s wall, reprocessing {replays[-1]:.2f} s", flush=True)
    wall, sim, replay = statistics.median(walls), statistics.median(sims), statistics.median(replays)
    print(f"default scan (boulder, 5 cm voxels, nodes over Zenoh): {sim:.1f} s simulated in {wall:.1f} s wall "
          f"({sim / wall:.1f}x real time; target < 60 s wall: {'met' if wall < 60 else 'MISSED'})")
    print(f"reprocessing planner+calibrator+annotator: {replay:.2f} s = {sim / replay:.0f}x the simulated duration "
          f"(target >= 50x: {'met' if sim / replay >= 50 else 'MISSED'})")


if __name__ == "__main__":
    main()
