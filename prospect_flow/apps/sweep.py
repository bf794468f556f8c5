"""`prospect sweep`: reprocess recordings for every combination of parameter values, as Dask tasks.

    prospect sweep scan-a.mcap scan-b.mcap --set annotator.epsilon_m=0.002,0.004,0.008 --out sweep/

Each task is one `replay --nodes` (apps.graph.reprocess_recording: the recording's own scan document
with the run's overrides) into `OUT/<recording stem>/<run id>.mcap`, then the run's figures from the
4D cloud it derived:

- observed: the share of the object cloud's points with at least one observation;
- annotated: points with at least one observation;
- footprint_sam: the mean spectral angle (rad) between the spectra of acquisitions whose footprints
  overlap, weighted by the points they share (how consistent overlapping observations are);
- acquisitions: spectra annotated.

`OUT/sweep.csv` holds a row per run (recording, the swept values, the figures) and `OUT/sweep.png`
plots each figure against each swept parameter; both are byte-identical for the same sweep (the
runs are deterministic; rows are sorted; the plot is written without timestamps). Wall times
differ from run to run and go to `OUT/sweep-timings.csv` instead.

Tasks run on a local Dask cluster (worker processes on loopback, no dashboard) unless a scheduler
address is given (`--scheduler tcp://HOST:8786`: a cluster of machines that all see the recordings
and OUT at the same paths).
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prospect_flow.errors import ConfigError

__all__ = ["DEFAULT_NODES", "SweepRun", "parse_sets", "run_sweep", "sweep_runs"]

DEFAULT_NODES = ("planner", "calibrator", "annotator")
FIGURES = ("observed", "annotated", "acquisitions", "footprint_sam")


@dataclass(frozen=True, slots=True)
class SweepRun:
    """One task: a recording reprocessed with one combination of the swept values."""

    recording: Path
    values: tuple[tuple[str, str], ...]  # (("annotator.epsilon_m", "0.004"), ...)
    out: Path

    @property
    def run_id(self) -> str:
        return run_id(self.values)

    def overrides(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for key, value in self.values:
            node, _, param = key.partition(".")
            out.setdefault(node, {})[param] = value
        return out


def run_id(values: Sequence[tuple[str, str]]) -> str:
    """A file-name-safe id for a combination: readable, with a short hash against collisions."""
    text = ",".join(f"{k}={v}" for k, v in values)
    safe = "".join(c if c.isalnum() or c in "._=-" else "_" for c in text.replace(",", "__"))
    return f"{safe[:80]}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"


def parse_sets(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """`NODE.KEY=V1,V2,...` → [(NODE.KEY, [V1, V2, ...])], in the order given; one line on a bad item."""
    out: list[tuple[str, list[str]]] = []
    for item in items:
        key, sep, values = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not node or not param:
            raise ConfigError(f"--set {item!r}: expected NODE.KEY=VALUE[,VALUE...]")
        vals = [v.strip() for v in values.split(",")]
        if not vals or any(not v for v in vals):
            raise ConfigError(f"--set {item!r}: empty value in the list")
        if key in dict(out):
            raise ConfigError(f"--set {key}: given twice; list every value in one --set")
        out.append((key, vals))
    return out


def sweep_runs(recordings: Sequence[Path], sets: Sequence[tuple[str, list[str]]], out: Path) -> list[SweepRun]:
    """Every recording × every combination of the swept values (the product, in the order given)."""
    keys = [k for k, _ in sets]
    combos = list(itertools.product(*(vals for _, vals in sets))) if sets else [()]
    runs = []
    stems = [Path(r).stem for r in recordings]
    if len(set(stems)) != len(stems):
        raise ConfigError("sweep: two recordings share a file name; their results would collide")
    for rec in recordings:
        for combo in combos:
            values = tuple(zip(keys, combo, strict=True))
            runs.append(SweepRun(Path(rec), values, Path(out) / Path(rec).stem / f"{run_id(values)}.mcap"))
    return runs


def _task(run: SweepRun, nodes: tuple[str, ...], seed: int | None) -> dict:
    """One run on a worker: reprocess, then the figures (a plain dict: it crosses process boundaries)."""
    from prospect_flow.apps.graph import reprocess_recording

    t0 = time.perf_counter()
    run.out.parent.mkdir(parents=True, exist_ok=True)
    reprocess_recording(run.recording, run.out, list(nodes), overrides=run.overrides(), seed=seed)
    figures = run_figures(run.out)
    return {"recording": str(run.recording), "values": run.values, "out": str(run.out), **figures,
            "wall_s": time.perf_counter() - t0}


def run_figures(recording: Path) -> dict[str, float]:
    """The figures of one reprocessed recording, from its last 4D cloud."""
    from prospect_flow.spectral.sam import sam
    from prospect_flow.spectral.storage import load_mcap

    cloud = load_mcap(recording)
    observed = np.asarray(cloud.count) > 0
    obs = cloud.observations
    shared_sum, weight = 0.0, 0
    for i, j in itertools.combinations(range(len(obs)), 2):
        shared = np.intersect1d(obs[i].indices, obs[j].indices, assume_unique=True).size
        if shared:
            shared_sum += shared * float(sam(obs[i].reflectance.astype(np.float64),
                                             obs[j].reflectance.astype(np.float64)))
            weight += shared
    return {"observed": float(observed.mean()) if observed.size else 0.0, "annotated": int(observed.sum()),
            "acquisitions": len(obs), "footprint_sam": shared_sum / weight if weight else math.nan}


def run_sweep(recordings: Sequence[Path], sets: Sequence[tuple[str, list[str]]], out: Path, *,
              nodes: Sequence[str] = DEFAULT_NODES, scheduler: str | None = None, workers: int = 2,
              seed: int | None = None, force: bool = False, log=print) -> list[dict]:
    """Run every task on Dask; write OUT/sweep.csv, OUT/sweep.png and OUT/sweep-timings.csv."""
    from dask.distributed import Client, LocalCluster

    recordings = [Path(r) for r in recordings]
    for r in recordings:
        if not r.is_file():
            raise ConfigError(f"sweep: {r}: no such recording")
    out = Path(out)
    table = out / "sweep.csv"
    if table.exists() and not force:
        raise ConfigError(f"{table} exists; pass --force to overwrite the sweep")
    runs = sweep_runs(recordings, sets, out)
    out.mkdir(parents=True, exist_ok=True)
    nodes = tuple(nodes)
    if scheduler is None:
        cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=40)
        client = Client(cluster)
        where = f"a local Dask cluster of {max(1, int(workers))} worker processes"
    else:
        cluster = None
        try:
            client = Client(scheduler, timeout="5s")
        except OSError as e:
            raise ConfigError(f"sweep: no Dask scheduler at {scheduler} ({e})") from None
        where = f"the Dask scheduler at {scheduler}"
    log(f"sweep: {len(runs)} runs ({len(recordings)} recordings × {len(runs) // len(recordings)} combinations) "
        f"on {where}")
    try:
        futures = client.map(_task, runs, nodes=nodes, seed=seed, pure=False)
        results = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    results.sort(key=lambda r: (r["recording"], r["values"]))
    keys = [k for k, _ in sets]
    _write_table(table, results, keys)
    _write_timings(out / "sweep-timings.csv", results)
    _plot(out / "sweep.png", results, sets)
    return results


def _write_table(path: Path, results: list[dict], keys: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["recording", *keys, *FIGURES, "result"])
        for r in results:
            values = dict(r["values"])
            w.writerow([Path(r["recording"]).name, *(values[k] for k in keys),
                        *(_cell(r[name]) for name in FIGURES), Path(r["out"]).relative_to(path.parent)])


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def _write_timings(path: Path, results: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["result", "wall_s"])
        for r in results:
            w.writerow([Path(r["out"]).relative_to(path.parent), f"{r['wall_s']:.3f}"])


def _plot(path: Path, results: list[dict], sets: Sequence[tuple[str, list[str]]]) -> None:
    """One subplot per figure; x: the first swept parameter, a line per recording (× other values)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = ("observed", "footprint_sam", "annotated")
    fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.4), constrained_layout=True)
    key = sets[0][0] if sets else None
    groups: dict[str, list[dict]] = {}
    for r in results:
        rest = ", ".join(f"{k}={v}" for k, v in r["values"] if k != key)
        groups.setdefault(Path(r["recording"]).stem + (f" ({rest})" if rest else ""), []).append(r)
    for ax, name in zip(axes, shown, strict=True):
        for label, rows in sorted(groups.items()):
            xs = [_number(dict(r["values"]).get(key, "0")) for r in rows] if key else [0.0] * len(rows)
            ax.plot(xs, [r[name] for r in rows], marker="o", label=label)
        ax.set_xlabel(key or "run")
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.savefig(path, dpi=100, metadata={"Software": None})  # no version or date stamps: byte-identical
    plt.close(fig)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def format_sweep(results: Sequence[Mapping], out: Path) -> str:
    lines = [f"swept {len(results)} runs; wrote {out / 'sweep.csv'}, {out / 'sweep.png'} and "
             f"{out / 'sweep-timings.csv'}"]
    for r in results:
        values = ", ".join(f"{k}={v}" for k, v in r["values"]) or "(as recorded)"
        lines.append(f"  {Path(r['recording']).name:<24} {values:<40} observed {r['observed']:.3f}  "
                     f"annotated {r['annotated']:>6}  footprint SAM {_cell(r['footprint_sam']) or '-'}")
    return "\n".join(lines)
