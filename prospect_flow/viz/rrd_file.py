"""Writing a Rerun recording to an .rrd file that appears only when complete.

Rerun's own file sink (`RecordingStream.save`) hangs in `flush()` when a write fails (a full disk:
its writer thread exits and flush waits for it) and leaves a partial file. Here the recording is
encoded into memory (`rr.binary_stream`) and written by runtime.outputs.write_atomic: an OSError is
one line, nothing is left behind, no Rerun thread outlives the call.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["rrd_file"]


@contextlib.contextmanager
def rrd_file(rec, path: Path, *, blueprint=None, inputs: Sequence[Path] = (), force: bool = True) -> Iterator[None]:
    """Log to `rec` inside the block; on success the whole recording (with `blueprint` as its default)
    is written to `path` atomically (refused when `path` is one of `inputs`, or exists without `force`)."""
    import rerun as rr

    from prospect_flow.runtime.outputs import check_output, write_atomic

    check_output(path, inputs=inputs, force=force)
    stream = rr.binary_stream(recording=rec)
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=False, make_default=True)
    yield
    write_atomic(path, stream.read(flush=True) or b"", inputs=inputs, force=force)
