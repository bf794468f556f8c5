"""How cost grows with the work, measured in one run and drawn as log-log curves (issue 17 part 4).

    python benchmarks/curves.py [--quick] [--out docs/curves]

Five curves, each beside its baseline measured in the same run, with the fitted exponent k of
time ∝ size^k (least squares on the log-log points):
1. association vs cloud size (10⁴ … 10⁷ points; --quick: … 10⁶): ConeAssociator per query (warm, 100
   viewpoints through query_many) and the paper's method (delaunay_reference: sampled cone → hull →
   Delaunay → find_simplex over the whole cloud) per query, on bench_spectral's raw table-top scene;
2. association vs viewpoints on 1M points (10 … 3000): query_many, and the paper's per-query median
   times the viewpoint count;
3. scan wall time vs viewpoints (the boulder at 5 → 1 cm voxels; --quick: 5 → 2 cm), in-process, against
   the simulated robot time of the same scans;
4. recorder throughput vs message size (100 B … 4 MB) over Zenoh, against mcap's own writer
   (bench_recorder.py's two functions);
5. replay reprocessing (planner, calibrator, annotator) vs recording length (the scans of 3), against
   a plain read of the same file.
Writes OUT/*.png and OUT/curves.csv (one row per point); BENCHMARKS.md shows the plots.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_kinematics import median_time  # noqa: E402

DEPTH = 0.035  # d + ε of bench_spectral


@dataclass
class Curve:
    name: str
    x_label: str
    y_label: str
    series: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def add(self, label: str, x: float, y: float) -> None:
        self.series.setdefault(label, []).append((float(x), float(y)))
        print(f"  {self.name}: {label} at {x:,.0f}: {y:.4g}", flush=True)

    def exponent(self, label: str) -> float:
        pts = np.array(self.series[label])
        return float(np.polyfit(np.log(pts[:, 0]), np.log(pts[:, 1]), 1)[0]) if len(pts) > 1 else float("nan")


def association_vs_size(sizes: list[int], rng: np.random.Generator) -> Curve:
    from bench_spectral import raw_scene, viewpoints

    from prospect_flow.spectral.association import ConeAssociator, delaunay_reference, load_kernel

    curve = Curve("association_vs_points", "cloud points", "seconds per query")
    tips, axes = viewpoints(100, rng)
    kernel = load_kernel()  # the compiled kernel throughout (the default answers with numpy while numba loads)
    delaunay_reference(raw_scene(1000, rng), tips[0], axes[0], DEPTH)  # scipy's first call is no query's cost
    for n in sizes:
        cloud = raw_scene(n, rng)
        assoc = ConeAssociator(cloud, kernel=kernel)
        assoc.query_many(tips, axes, DEPTH)  # the grid built, the kernel loaded
        warm = median_time(lambda a=assoc: a.query_many(tips, axes, DEPTH), 3)
        curve.add("ConeAssociator (query_many, warm)", n, warm / len(tips))
        paper = [median_time(lambda i=i, c=cloud: delaunay_reference(c, tips[i], axes[i], DEPTH), 1)
                 for i in range(3)]
        curve.add("paper: Delaunay find_simplex", n, statistics.median(paper))
    return curve


def association_vs_views(counts: list[int], rng: np.random.Generator, points: int) -> Curve:
    from bench_spectral import raw_scene, viewpoints

    from prospect_flow.spectral.association import ConeAssociator, delaunay_reference, load_kernel

    curve = Curve("association_vs_viewpoints", "viewpoints", "seconds")
    cloud = raw_scene(points, rng)
    assoc = ConeAssociator(cloud, kernel=load_kernel())
    tips, axes = viewpoints(max(counts), rng)
    assoc.query_many(tips[:10], axes[:10], DEPTH)
    paper = statistics.median(median_time(lambda i=i: delaunay_reference(cloud, tips[i], axes[i], DEPTH), 1)
                              for i in range(3))
    for v in counts:
        batch = median_time(lambda v=v: assoc.query_many(tips[:v], axes[:v], DEPTH), 3)
        curve.add("ConeAssociator.query_many", v, batch)
        curve.add("paper: per-query median x viewpoints", v, paper * v)
    return curve


def scans(voxels: list[float], tmp: Path) -> tuple[Curve, Curve]:
    from prospect_flow.apps.graph import reprocess_recording
    from prospect_flow.apps.scan import run_scan
    from prospect_flow.runtime.recording.reader import RecordingReader

    scan = Curve("scan_vs_viewpoints", "viewpoints acquired", "seconds")
    replay = Curve("replay_vs_length", "messages in the recording", "seconds")
    for voxel in voxels:
        res = run_scan(tmp / f"scan-{voxel:g}", voxel_m=voxel, in_process=True, view=False, log=lambda s: None)
        scan.add("scan wall time (in-process)", res.done, res.wall_s)
        scan.add("simulated robot time", res.done, res.sim_duration_s)

        def read(path=res.recording) -> int:
            with RecordingReader(path) as r:
                return sum(1 for _ in r.messages())

        n = read()
        t = median_time(lambda r=res.recording, v=voxel: reprocess_recording(
            r, tmp / f"re-{v:g}.mcap", ["planner", "calibrator", "annotator"]), 2)
        replay.add("reprocessing planner+calibrator+annotator", n, t)
        replay.add("plain read of the file", n, median_time(read, 3))
    return scan, replay


def recorder(sizes: list[int], tmp: Path, budget_bytes: int) -> Curve:
    from bench_recorder import raw_writer, recorder_over_zenoh

    curve = Curve("recorder_vs_size", "message bytes", "messages per second")
    for size in sizes:
        n = int(min(200_000, max(40, budget_bytes // size)))
        rates = [recorder_over_zenoh(tmp / f"r{size}.mcap", size, n).rate for _ in range(3)]
        curve.add("recorder over Zenoh", size, statistics.median(rates))
        curve.add("mcap's own writer", size, statistics.median(raw_writer(tmp / f"w{size}.mcap", size, n)[0]
                                                               for _ in range(3)))
    return curve


def plot(curve: Curve, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for label, pts in curve.series.items():
        xs, ys = zip(*sorted(pts), strict=True)
        ax.loglog(xs, ys, marker="o", label=f"{label} (k = {curve.exponent(label):.2f})")
    ax.set_xlabel(curve.x_label)
    ax.set_ylabel(curve.y_label)
    ax.set_title(curve.name.replace("_", " "))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"{curve.name}.png"
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (minutes, not tens of minutes)")
    ap.add_argument("--out", type=Path, default=HERE.parent / "docs" / "curves")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="+", choices=("size", "views", "scan", "recorder"), help="a subset of curves")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    sizes = [10_000, 30_000, 100_000, 300_000, 1_000_000] + ([] if args.quick else [3_000_000, 10_000_000])
    views = [10, 30, 100, 300, 1000] + ([] if args.quick else [3000])
    voxels = [0.05, 0.04, 0.03, 0.02] + ([] if args.quick else [0.015, 0.01])
    msg_sizes = [100, 1000, 10_000, 100_000, 1_000_000, 4_000_000]
    only = set(args.only or ("size", "views", "scan", "recorder"))
    curves: list[Curve] = []
    with tempfile.TemporaryDirectory() as tmp:
        if "size" in only:
            curves.append(association_vs_size(sizes, rng))
        if "views" in only:
            curves.append(association_vs_views(views, rng, 1_000_000 if not args.quick else 300_000))
        if "scan" in only:
            curves.extend(scans(voxels, Path(tmp)))
        if "recorder" in only:
            curves.append(recorder(msg_sizes, Path(tmp), 20_000_000 if args.quick else 160_000_000))
    table = args.out / "curves.csv"
    kept = []  # --only: the other curves' rows of the last run stay
    if args.only and table.exists():
        with open(table, newline="") as f:
            kept = [row for row in list(csv.reader(f))[1:] if row and row[0] not in {c.name for c in curves}]
    with open(table, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["curve", "series", "x", "y", "exponent"])
        w.writerows(kept)
        for c in curves:
            for label, pts in c.series.items():
                k = c.exponent(label)
                for x, y in pts:
                    w.writerow([c.name, label, f"{x:g}", f"{y:.6g}", f"{k:.3f}"])
    print("\nfitted exponents (time or rate ∝ size^k):")
    for c in curves:
        path = plot(c, args.out)
        for label in c.series:
            print(f"  {c.name:28s} {label:45s} k = {c.exponent(label):5.2f}")
        print(f"  -> {path}")


if __name__ == "__main__":
    main()
