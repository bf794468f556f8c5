"""The topic table (docs/topics.md): every catalogued key with its type, the nodes that publish and
subscribe to it (from the installed nodes' declarations), what it carries, and how many samples the
committed default boulder scan holds on it with their rate on the rig's clock.

Regenerate with `python -m prospect_flow.apps.topic_table > docs/topics.md` (a test holds the file equal).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from prospect_flow import topics
from prospect_flow.runtime.node import load_node, node_names

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "scan-boulder.mcap"


def _declared() -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """Catalogue key -> the nodes that declare it among their outputs, and among their inputs."""
    pubs: dict[str, list[str]] = {t.key: [] for t in topics.CATALOGUE}
    subs: dict[str, list[str]] = {t.key: [] for t in topics.CATALOGUE}
    for name in node_names():
        cls = load_node(name)
        for declared, table in ((cls.outputs, pubs), (cls.inputs, subs)):
            for pattern in declared:
                for t in topics.CATALOGUE:
                    if topics.intersects(pattern, t.key) and name not in table[t.key]:
                        table[t.key].append(name)
    return pubs, subs


def _counts(recording: Path) -> tuple[Counter[str], float]:
    """Samples per catalogue key in `recording` and the span of its rig clock (s)."""
    from prospect_flow.runtime.recording.reader import RecordingReader

    counts: Counter[str] = Counter()
    first = last = None
    with RecordingReader(recording) as reader:
        for rec in reader.messages():
            key = next((t.key for t in topics.CATALOGUE if topics.intersects(t.key, rec.topic)), None)
            if key is not None:
                counts[key] += 1
            if rec.topic == topics.CLOCK.key:
                first = rec.envelope.stamp_ns if first is None else first
                last = rec.envelope.stamp_ns
    return counts, ((last - first) / 1e9 if first is not None and last > first else 0.0)


def topic_table(recording: Path = RECORDING) -> str:
    pubs, subs = _declared()
    hosted = "every node's host (runtime.supervisor), once a second"
    pubs[topics.HEALTH.key] = [hosted + "; the recorder"]
    pubs[topics.NODE_INFO.key] = [hosted]
    counts, span = _counts(recording)
    lines = [
        "# Topics",
        "",
        "Generated from `prospect_flow/topics.py` and the installed nodes' declared inputs and outputs by",
        "`python -m prospect_flow.apps.topic_table > docs/topics.md`. Samples: in the committed default boulder",
        f"scan (`recordings/{recording.name}`, {span:.1f} s on the rig's clock); the rate is per second of that clock.",
        "A `*` in a key is a node's name (`prospect/health/planner`).",
        "",
        "| key | type | published by | subscribed by | samples | rate (Hz) | what |",
        "|---|---|---|---|---:|---:|---|",
    ]
    for t in topics.CATALOGUE:
        n = counts.get(t.key, 0)
        rate = f"{n / span:.2f}" if span and n else "–"
        lines.append(f"| `{t.key}` | `{t.schema}` | {', '.join(pubs[t.key]) or '–'} | "
                     f"{', '.join(subs[t.key]) or '–'} | {n} | {rate} | {t.doc} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(topic_table())
