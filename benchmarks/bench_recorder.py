"""Recorder throughput over Zenoh vs the raw mcap writer, and replay --max-speed throughput.

    python benchmarks/bench_recorder.py [--repeats 3] [--quick] [--sizes 100B,1KB] [--no-replay]

The recorder runs in this process on a real Zenoh session; the publisher is another process. The
baseline is mcap's own Writer in-process writing the same payloads with the same chunking and zstd.
The ceiling is the same publisher into a subscriber that only counts (Zenoh's Python callback and
nothing else): no recorder over Zenoh can beat it. The three run interleaved, each repeat; reported
are medians and ratios from the same run (the machine is shared and noisy), with the CPU time this
process spent per message (Zenoh's own threads included), which load disturbs less than rates.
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
from typing import NamedTuple

import numpy as np
from mcap.writer import CompressionType, Writer

from prospect_flow import topics
from prospect_flow.messages import pb
from prospect_flow.runtime.bus.base import ATTACHMENT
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
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(1, n + 1):
            bus.publish_envelope(Envelope(TOPIC, SCHEMA, payload, i, i))
        t_pub = time.perf_counter() - t0
        bus.barrier(timeout_s=120)
        t_all, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(t_pub, t_all, cpu, flush=True)
""").replace("TOPIC", repr(TOPIC)).replace("SCHEMA", repr(SCHEMA))


def payload(size: int) -> bytes:
    from prospect_flow.messages import to_ndarray

    rng = np.random.default_rng(0)
    arr = (rng.normal(size=max(size // 4 - 8, 1)) * 100).astype(np.float32)
    return to_ndarray(arr).SerializeToString()[:size]


def raw_writer(path: Path, size: int, n: int) -> tuple[float, float]:
    """mcap's Writer: messages per second and CPU µs per message."""
    data = payload(size)
    t0, c0 = time.perf_counter(), time.process_time()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(SCHEMA, "protobuf", b"")
        cid = w.register_channel(TOPIC, "protobuf", sid)
        for i in range(1, n + 1):
            w.add_message(cid, time.time_ns(), data, i, i)
        w.finish()
    return n / (time.perf_counter() - t0), (time.process_time() - c0) / n * 1e6


class Run(NamedTuple):
    rate: float  # messages per second, from the first publish to the end of the publisher's barrier
    lost: int
    cpu_us: float  # CPU per message in this process (the subscriber), Zenoh's threads included
    publisher_cpu_us: float  # CPU per message in the publisher process from its first publish


def _publish(port: int, size: int, n: int) -> tuple[float, float, float]:
    """Run the publisher process against the subscriber listening on `port`: its rate (until its
    barrier says everything arrived) and this process's and the publisher's CPU µs per message."""
    c0 = time.process_time()
    out = subprocess.run([sys.executable, "-c", PUBLISHER, str(port), str(size), str(n)],
                         capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise SystemExit(out.stderr)
    cpu = (time.process_time() - c0) / n * 1e6
    _, t_all, publisher_cpu = map(float, out.stdout.split())
    return n / t_all, cpu, publisher_cpu / n * 1e6


def recorder_over_zenoh(path: Path, size: int, n: int) -> Run:
    port = free_port()
    with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), queue_capacity=1_000_000)) as bus:
        rec = Recorder(bus, RecordConfig(path, patterns=("prospect/bench/**",)))
        bus.declare_alive(topics.liveliness_key("recorder", "recorder"))
        rate, cpu, publisher = _publish(port, size, n)
        written = sync(bus).topic_counts.get(TOPIC, 0)
        rec.close()
    return Run(rate, n - written, cpu, publisher)


def counting_subscriber(size: int, n: int) -> Run:
    """The ceiling: the same publisher into a Zenoh subscriber whose Python callback only counts (and
    answers the publisher's barrier with that count)."""
    port = free_port()
    got = {"n": 0, "source": 0}

    def count(sample) -> None:
        if not got["n"]:  # the publisher's session id, for its barrier
            got["source"] = ATTACHMENT.unpack(sample.attachment.to_bytes())[2]
        got["n"] += 1

    def health(_: bytes) -> bytes:
        h = pb.Health(source="counter")
        h.source_counts[f"{got['source']:016x}"] = got["n"]
        return h.SerializeToString()

    with ZenohBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
        sub = bus.session.declare_subscriber("prospect/bench/**", count)
        bus.serve(topics.sync_key("recorder"), health)
        bus.declare_alive(topics.liveliness_key("recorder", "recorder"))
        rate, cpu, publisher = _publish(port, size, n)
        sub.undeclare()
    return Run(rate, n - got["n"], cpu, publisher)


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
    ap.add_argument("--sizes", default=",".join(SIZES), help=f"comma-separated, of {', '.join(SIZES)}")
    ap.add_argument("--no-replay", action="store_true", help="skip the replay --max-speed measurement")
    args = ap.parse_args()
    med = statistics.median
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for label in args.sizes.split(","):
            size, n = SIZES[label]
            n = max(n // 10, 10) if args.quick else n
            raw, rec, ceil = [], [], []
            for _ in range(args.repeats):  # interleaved: a change of load hits all three alike
                raw.append(raw_writer(tmp / "raw.mcap", size, n))
                ceil.append(counting_subscriber(size, n))
                rec.append(recorder_over_zenoh(tmp / "rec.mcap", size, n))
            r_raw, r_rec, r_ceil = med(r for r, _ in raw), med(r.rate for r in rec), med(r.rate for r in ceil)
            print(f"{label:>5}: raw writer {r_raw:>9,.0f} msg/s   recorder over zenoh {r_rec:>9,.0f} msg/s   "
                  f"ratio {r_rec / r_raw:.2f}   lost {max(r.lost for r in rec)}   ({n} msgs x {args.repeats})\n"
                  f"{'':>7}ceiling (subscriber that only counts) {r_ceil:>9,.0f} msg/s   ratio {r_ceil / r_raw:.2f}   "
                  f"recorder/ceiling {r_rec / r_ceil:.2f}   lost {max(r.lost for r in ceil)}\n"
                  f"{'':>7}CPU per message: raw writer {med(c for _, c in raw):.2f} us, "
                  f"recorder {med(r.cpu_us for r in rec):.2f} us, ceiling {med(r.cpu_us for r in ceil):.2f} us, "
                  f"publisher {med(r.publisher_cpu_us for r in rec + ceil):.2f} us", flush=True)
        if args.no_replay:
            return
        last_1k = tmp / "rec1k.mcap"
        recorder_over_zenoh(last_1k, 1024, 20_000 if args.quick else 100_000)
        plays = [replay_max_speed(last_1k) for _ in range(args.repeats)]
        play_rate = med(p for p, _, _ in plays)
        read_rate = med(r for _, r, _ in plays)
        print(f"replay --max-speed (1KB): {play_rate:,.0f} msg/s published into a live recorder, "
              f"plain file read {read_rate:,.0f} msg/s, ratio {play_rate / read_rate:.2f}, "
              f"lost {max(lost for *_, lost in plays)}")


if __name__ == "__main__":
    main()
