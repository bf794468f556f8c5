"""Robot time of the default scan with safe motions, in travel order against Algorithm 1's plan order.

    python benchmarks/bench_route.py

Both scans plan the same viewpoints (the default boulder, seed 0) and move between them on the same
checked paths (retreat, transit, approach); only the visiting order differs: `order = "travel"`
(nearest neighbour + 2-opt on the arm's transit time, the default) or `order = "plan"`. Robot time
is the scan's simulated duration (deterministic); the wall time of each is printed too.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from prospect_flow.apps.scan import run_scan
from prospect_flow.rig.document import default_document


def main() -> None:
    base = default_document().resolved()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for order in ("plan", "travel"):
            doc = base.with_overrides({"planner": {"order": f"\"{order}\""}})
            res = run_scan(Path(tmp) / order, document=doc, in_process=True, view=False, log=lambda s: None)
            results[order] = res
            print(f"order = {order!r}: {res.done}/{res.planned} viewpoints, {res.sim_duration_s:.1f} s robot time, "
                  f"{res.wall_s:.1f} s wall", flush=True)
    plan, travel = results["plan"].sim_duration_s, results["travel"].sim_duration_s
    print(f"robot time, travel order / plan order: {travel:.1f} s / {plan:.1f} s = {travel / plan:.2f}")


if __name__ == "__main__":
    main()
