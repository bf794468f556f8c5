"""Recorder throughput over Zenoh vs the raw mcap writer, and replay --max-speed throughput.

    python benchmarks/bench_recorder.py [--repeats 3] [--quick]

The recorder runs in this process on a real Zenoh session; the publisher is another process. The
baseline is mcap's own Writer in-process writing the same payloads with the same chunking and zstd.
Reports medians over repeats and ratios measured in the same run (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from prospect_flow import topics
from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
from prospect_flow.runtime.recording import RecordConfig, Recorder
from prospect_flow.runtime.supervisor import free_port, sync

SIZES = {"100B": (100, 200_000), "1KB": (1024, 200_000), "64KB": (64 * 1024, 4_000), "4MB": (4 * 1024 * 1024, 40)}
TOPIC = "prospect/bench/payload"
SCHEMA = "prospect.NdArray"

PUBLISHER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from prospect_flow.runtime.bus.base import Envelope
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus, ZenohConfig
    from prospect_flow.messages import pb, to_ndarray
    port, size, n = map(int, sys.argv[1:4])
    rng = np.random.default_rng(0)
    # point-cloud-like payload: float32 xyz, half of it noise (compresses like real data)
    arr = (rng.normal(size=max(size // 4 - 8, 1)) * 100).astype(np.float32)
    payload = to_ndarray(arr).SerializeToString()[:size]
    with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",))) as bus:
        bus.wait_alive("@prospect/alive/recorder/*", 1, timeout_s=20)
        while not bus.has_subscribers(TOPIC, SCHEMA):
            time.sleep(0.01)
        t0 = time.perf_counter()
        for i in range(1, n + 1):
            bus.publish_envelope(Envelope(TOPIC, SCHEMA, payload, i, i))
        t_pub = time.perf_counter() - t0
        bus.barrier(timeout_s=120)
        t_all = time.perf_counter() - t0
        print(t_pub, t_all, flush=True)
""").replace("TOPIC", repr(TOPIC)).replace("SCHEMA", repr(SCHEMA))


def payload(size: int) -> bytes:
    from prospect_flow.messages import to_ndarray

    rng = np.random.default_rng(0)
    arr = (rng.normal(size=max(size // 4 - 8, 1)) * 100).astype(np.float32)
    return to_ndarray(arr).SerializeToString()[:size]


def raw_writer(path: Path, size: int, n: int) -> float:
    data = payload(size)
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(SCHEMA, "protobuf", b"")
        cid = w.register_channel(TOPIC, "protobuf", sid)
        for i in range(1, n + 1):
            w.add_message(cid, time.time_ns(), data, i, i)
        w.finish()
    return n / (time.perf_counter() - t0)


def recorder_over_zenoh(path: Path, size: int, n: int) -> tuple[float, int]:
    port = free_port()
    with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), queue_capacity=1_000_000)) as bus:
        rec = Recorder(bus, RecordConfig(path, patterns=("prospect/bench/**",)))
        bus.declare_alive(topics.liveliness_key("recorder", "recorder"))
        out = subprocess.run([sys.executable, "-c", PUBLISHER, str(port), str(size), str(n)],
                             capture_output=True, text=True, timeout=600)
        if out.returncode != 0:
            raise SystemExit(out.stderr)
        _, t_all = map(float, out.stdout.split())
        written = sync(bus).topic_counts.get(TOPIC, 0)
        rec.close()
    return n / t_all, n - written


def replay_max_speed(path: Path) -> tuple[float, float, int]:
    """play() of a recording into a live recorder in another process vs plain reading of the file."""
    from prospect_flow.runtime.recording import RecordingReader
    from prospect_flow.runtime.replay import play

    with RecordingReader(path) as r:
        t0 = time.perf_counter()
        n = sum(1 for _ in r.messages())
        read_rate = n / (time.perf_counter() - t0)
    port = free_port()
    env = {**os.environ, "PROSPECT_ZENOH_PORT": str(port)}
    with tempfile.TemporaryDirectory() as tmp:
        rec = subprocess.Popen([sys.executable, "-m", "prospect_flow", "record", f"{tmp}/re.mcap"], env=env,
                               stderr=subprocess.PIPE, text=True)
        for line in rec.stderr:
            if "recording" in line:
                break
        os.environ["PROSPECT_ZENOH_PORT"] = str(port)
        with ZenohBus(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=("tcp/127.0.0.1:0",))) as bus:
            t0 = time.perf_counter()
            result = play(path, bus, max_speed=True)
            health = bus.barrier(timeout_s=120)[0]
            rate = result.published / (time.perf_counter() - t0)
        rec.terminate()
        rec.wait(30)
    lost = result.counts[TOPIC] - health.topic_counts.get(TOPIC, 0)
    return rate, read_rate, lost


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="a tenth of the messages")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for label, (size, n) in SIZES.items():
            n = max(n // 10, 10) if args.quick else n
            raw = [raw_writer(tmp / "raw.mcap", size, n) for _ in range(args.repeats)]
            rec = [recorder_over_zenoh(tmp / "rec.mcap", size, n) for _ in range(args.repeats)]
            r_raw, r_rec = statistics.median(raw), statistics.median(r for r, _ in rec)
            lost = max(lost for _, lost in rec)
            rows.append((label, n, r_raw, r_rec, r_rec / r_raw, lost))
            print(f"{label:>5}: raw writer {r_raw:>10,.0f} msg/s   recorder over zenoh {r_rec:>10,.0f} msg/s   "
                  f"ratio {r_rec / r_raw:.2f}   lost {lost}   ({n} msgs x {args.repeats})", flush=True)
        last_1k = tmp / "rec1k.mcap"
        recorder_over_zenoh(last_1k, 1024, 20_000 if args.quick else 100_000)
        plays = [replay_max_speed(last_1k) for _ in range(args.repeats)]
        play_rate = statistics.median(p for p, _, _ in plays)
        read_rate = statistics.median(r for _, r, _ in plays)
        print(f"replay --max-speed (1KB): {play_rate:,.0f} msg/s published into a live recorder, "
              f"plain file read {read_rate:,.0f} msg/s, ratio {play_rate / read_rate:.2f}, "
              f"lost {max(lost for *_, lost in plays)}")


if __name__ == "__main__":
    main()
