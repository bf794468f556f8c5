"""`prospect sweep` on 1 and 2 Dask workers: the committed recordings x three cone depths.

    python benchmarks/bench_sweep.py [--repeats 3] [--nodes planner,calibrator,annotator]

Each repeat runs the same sweep (recordings/scan-*.mcap x annotator.epsilon_m = 0.002, 0.004, 0.008:
9 reprocessing runs) on a local cluster of 1 worker process and of 2, cluster start-up included (what a
user waits for), and checks the two give byte-identical outputs. Reported: median wall times and
their ratio (1 worker / 2 workers; the machine has 2 cores, so 2.0 is the ceiling).
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import tempfile
import time
from pathlib import Path

import psutil

from prospect_flow.apps.sweep import parse_sets, run_sweep

RECORDINGS = sorted((Path(__file__).resolve().parents[1] / "recordings").glob("scan-*.mcap"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--nodes", default="planner,calibrator,annotator")
    args = ap.parse_args()
    sets = parse_sets(["annotator.epsilon_m=0.002,0.004,0.008"])
    nodes = tuple(args.nodes.split(","))
    walls: dict[int, list[float]] = {1: [], 2: []}
    print(f"load before: {' '.join(f'{x:.1f}' for x in psutil.getloadavg())}; "
          f"{len(RECORDINGS)} recordings x 3 values, nodes {','.join(nodes)}")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            digests = {}
            for workers in (1, 2):
                out = Path(tmp) / f"w{workers}-{i}"
                t0 = time.perf_counter()
                results = run_sweep(RECORDINGS, sets, out, nodes=nodes, workers=workers, log=lambda s: None)
                walls[workers].append(time.perf_counter() - t0)
                digests[workers] = [hashlib.sha256(Path(r["out"]).read_bytes()).hexdigest() for r in results]
                print(f"  repeat {i}: {workers} worker(s) {walls[workers][-1]:.1f} s", flush=True)
            assert digests[1] == digests[2], "1 and 2 workers gave different outputs"
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"sweep wall time, median of {args.repeats}: 1 worker {one:.1f} s, 2 workers {two:.1f} s, "
          f"ratio {one / two:.2f} (outputs byte-identical)")
    print(f"load after: {' '.join(f'{x:.1f}' for x in psutil.getloadavg())}")


if __name__ == "__main__":
    main()
