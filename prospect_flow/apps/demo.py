"""`prospect demo`: record the demo spectrometer + calibrator, reprocess the calibrator, verify.
A stop signal (cmd_demo) unwinds it at once: the group stops every child and closes the files."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from prospect_flow import topics
from prospect_flow.apps import graph
from prospect_flow.errors import ProspectError, ReplayError
from prospect_flow.messages import pb
from prospect_flow.rig.document import ScanDocument, ScanSection


@dataclass(frozen=True, slots=True)
class DemoResult:
    recording: Path
    replayed: Path
    counts: dict[str, int]
    verified: int
    deterministic: bool


def _tick(bus, stamp_ns: int) -> None:
    bus.publish(topics.CLOCK.key, pb.Clock(stamp_ns=stamp_ns, rate=0.0))


def demo_document(*, seed: int = 0, samples: int = 40) -> ScanDocument:
    """The demo's graph: the demo spectrometer and the calibrator (no rig devices run)."""
    doc = ScanDocument(ScanSection("demo", seed)).with_nodes(("demo_spectrometer", "calibrator"))
    return doc.with_overrides({"demo_spectrometer": {"samples": str(samples)}}).resolved()


def run_demo(out: Path, *, seed: int = 0, samples: int = 40, in_process: bool = False, log=print) -> DemoResult:
    """Record the demo spectrometer + calibrator, reprocess the calibrator, verify, check determinism."""
    from prospect_flow.runtime.recording.reader import RecordingReader
    from prospect_flow.runtime.replay import verify

    out.mkdir(parents=True, exist_ok=True)
    recording = out / "demo.mcap"
    doc = demo_document(seed=seed, samples=samples)
    group = graph.in_process(doc, recording) if in_process else graph.processes(doc, recording, log=log)
    with group:
        t, deadline = 0, time.monotonic() + 120
        while group.counts().get(topics.SPECTRUM_CALIBRATED.key, 0) < samples:
            for _ in range(20):
                _tick(group.bus, t)
                t += 10_000_000
            group.pump()
            if len(group.segments) > 1:  # the demo compares one file with its replay
                raise ProspectError(f"the recorder died during the demo (restarted into {group.segments[-1]}); "
                                    "run the demo again")
            if time.monotonic() > deadline:
                raise ProspectError("demo did not produce its calibrated spectra within 120 s")
    with RecordingReader(recording) as reader:
        s = reader.summary
        counts = dict(sorted((s.channels[c].topic, n) for c, n in s.statistics.channel_message_counts.items()))
    replayed, again = out / "demo.replay.mcap", out / "demo.replay2.mcap"
    result = graph.reprocess_recording(recording, replayed, ["calibrator"]).result
    graph.reprocess_recording(recording, again, ["calibrator"])
    divergence, compared = verify(recording, replayed, result.derived_patterns())
    if divergence is not None:
        raise ReplayError(f"replay diverged from the recording: {divergence}")
    deterministic = replayed.read_bytes() == again.read_bytes()
    again.unlink()
    return DemoResult(recording, replayed, counts, sum(compared.values()), deterministic)


