"""4D spectral clouds in MCAP: written as `prospect/cloud/spectral` messages, read back bit for bit."""

from __future__ import annotations

from pathlib import Path

from prospect_flow import topics
from prospect_flow.errors import RecordingError
from prospect_flow.messages import pb
from prospect_flow.runtime.recording.reader import RecordingReader
from prospect_flow.runtime.recording.writer import McapWriter
from prospect_flow.spectral.cloud4d import SpectralCloud, from_message, to_message


def save_mcap(
    cloud: SpectralCloud, path: str | Path, *, stamp_ns: int = 0, scan_id: str = "", cloud_id: str = ""
) -> None:
    """Write the cloud as one SpectralCloud message in a new MCAP file."""
    msg = to_message(cloud, stamp_ns=stamp_ns, scan_id=scan_id, cloud_id=cloud_id)
    with McapWriter(path, flush_interval_s=None) as w:
        w.write_message(topics.SPECTRAL_CLOUD.key, msg, stamp_ns)


def load_mcap(path: str | Path, *, index: int = -1) -> SpectralCloud:
    """The `index`-th SpectralCloud message of a recording (default: the last, i.e. the final cloud)."""
    with RecordingReader(path) as reader:
        payloads = [rec.envelope.payload for rec in reader.messages([topics.SPECTRAL_CLOUD.key])]
    if not payloads:
        raise RecordingError(f"{path} holds no {topics.SPECTRAL_CLOUD.key} message")
    try:
        return from_message(pb.SpectralCloud.FromString(payloads[index]))
    except IndexError:
        raise RecordingError(f"{path} holds {len(payloads)} spectral clouds, no index {index}") from None
    except ValueError as e:
        raise RecordingError(f"{path}: spectral cloud message is inconsistent ({e})") from None
