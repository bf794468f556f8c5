"""The default boulder scan on the hardware-in-the-loop rig next to the pure-sim scan, same run.

    python benchmarks/bench_hil.py [--repeats 3]

Both scan the boulder with seed 0, every node in its own process over Zenoh: the pure sim
(`prospect scan`) and config/rig.emulated.toml (each device node on its real driver against the
emulators, the world on the wall clock). Reports the median wall time of each and their ratio, and
the emulated scan's time on the rig's clock (what the same scan takes on hardware moving as the sim
does). The ratio is large by design: the emulated rig runs in real time, the sim as fast as it can.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from prospect_flow.apps.scan import run_scan
from prospect_flow.rig.document import load_document
from prospect_flow.runtime.supervisor import free_port

SHIPPED = Path(__file__).resolve().parent.parent / "config" / "rig.emulated.toml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    sims, hils, rig_clock = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "rig.emulated.toml"
        config.write_text(SHIPPED.read_text().replace("/tmp/prospect-emulated", f"{tmp}/dev"))
        for i in range(args.repeats):
            os.environ["PROSPECT_ZENOH_PORT"] = str(free_port())
            sim = run_scan(Path(tmp) / f"sim{i}", view=False, log=lambda s: None)
            os.environ["PROSPECT_ZENOH_PORT"] = str(free_port())
            hil = run_scan(Path(tmp) / f"hil{i}", document=load_document(config), view=False, log=lambda s: None)
            assert sim.finished and hil.finished and hil.done == sim.done
            sims.append(sim.wall_s)
            hils.append(hil.wall_s)
            rig_clock.append(hil.sim_duration_s)
            print(f"run {i}: pure sim {sim.wall_s:.1f} s wall ({sim.sim_duration_s:.1f} s simulated), emulated rig "
                  f"{hil.wall_s:.1f} s wall ({hil.sim_duration_s:.1f} s on the rig's clock), {hil.done} viewpoints",
                  flush=True)
    sim, hil = statistics.median(sims), statistics.median(hils)
    print(f"default boulder scan, median of {args.repeats}: pure sim {sim:.1f} s wall, emulated rig {hil:.1f} s wall "
          f"({statistics.median(rig_clock):.1f} s on the rig's clock): ratio {hil / sim:.1f}x")


if __name__ == "__main__":
    main()
