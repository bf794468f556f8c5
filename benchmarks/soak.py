"""Soak: 30 minutes of simulated scanning through a live recorder, memory watched, losses counted.

    python benchmarks/soak.py [--minutes 30] [--recording recordings/scan-boulder.mcap]

Re-publishes a committed scan recording at full speed (replay --max-speed, with its flow control) as
many times as it takes to cover `--minutes` of simulated scan time, into `prospect record` in
another process; samples the recorder's resident memory every 0.1 s. Reports the message
count, lost samples (published minus written, per topic) and the memory trend (first vs last
quarter, median).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import psutil

from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
from prospect_flow.runtime.recording import info
from prospect_flow.runtime.replay import play
from prospect_flow.runtime.supervisor import free_port

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--recording", type=Path, default=ROOT / "recordings" / "scan-boulder.mcap")
    args = ap.parse_args()
    src = info(args.recording)
    sim_s = src.duration_s
    clock = {t.topic: t.count for t in src.topics}.get("prospect/clock", 0)
    if clock:  # the scan's own simulated duration, from its clock topic
        from prospect_flow.runtime.recording import RecordingReader

        with RecordingReader(args.recording) as r:
            stamps = [m.envelope.stamp_ns for m in r.messages(["prospect/clock"])]
        sim_s = (stamps[-1] - stamps[0]) / 1e9
    loops = max(1, int(args.minutes * 60 / sim_s + 0.999))
    port = free_port()
    os.environ["PROSPECT_ZENOH_PORT"] = str(port)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "soak.mcap"
        rec = subprocess.Popen([sys.executable, "-m", "prospect_flow", "record", str(out)],
                               stderr=subprocess.PIPE, text=True)
        for line in rec.stderr:
            if "recording" in line:
                break
        proc = psutil.Process(rec.pid)
        rss: list[int] = []
        stop = threading.Event()

        def watch() -> None:
            rss.append(proc.memory_info().rss)
            while not stop.wait(0.1):
                rss.append(proc.memory_info().rss)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        published: Counter = Counter()
        t0 = time.perf_counter()
        with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",))) as bus:
            for _ in range(loops):
                published.update(play(args.recording, bus, max_speed=True).counts)
            written = bus.barrier(timeout_s=120)[0].topic_counts
        wall = time.perf_counter() - t0
        stop.set()
        watcher.join()
        rss.append(proc.memory_info().rss)
        rec.terminate()
        rec.wait(60)
    published.pop("prospect/health/recorder", None)  # the live recorder writes its own health too
    lost = {t: n - written.get(t, 0) for t, n in published.items() if n != written.get(t, 0)}
    q = max(1, len(rss) // 4)
    first, last = statistics.median(rss[:q]), statistics.median(rss[-q:])
    total = sum(published.values())
    print(f"soak: {loops} x {args.recording.name} = {loops * sim_s / 60:.1f} min simulated scanning, "
          f"{total:,} messages in {wall:.1f} s wall ({total / wall:,.0f} msg/s)")
    print(f"lost samples: {sum(lost.values())} {lost if lost else ''}")
    print(f"recorder RSS: first quarter median {first / 2**20:.1f} MiB, last quarter {last / 2**20:.1f} MiB, "
          f"max {max(rss) / 2**20:.1f} MiB over {len(rss)} samples (growth {100 * (last - first) / first:+.1f} %)")


if __name__ == "__main__":
    main()
