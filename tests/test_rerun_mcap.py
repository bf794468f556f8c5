"""Rerun's own tooling reads what we write: its MCAP loader converts a committed scan (the 4D cloud as a
foxglove.PointCloud, the object cloud with a positioned pose) and `rerun rrd verify` accepts that and the
.rrd `prospect view` builds."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import ROOT

RERUN = Path(sys.executable).parent / "rerun"


def _rerun(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), *args], capture_output=True, text=True, timeout=180)


def test_rerun_converts_a_committed_scan_and_verifies_it_and_our_view(tmp_path):
    from prospect_flow.apps.cli import main

    converted = tmp_path / "converted.rrd"
    out = _rerun("mcap", "convert", str(ROOT / "recordings" / "scan-boulder.mcap"), "-o", str(converted))
    assert out.returncode == 0, out.stderr[-2000:]
    import rerun.chunk as rc

    entities = {str(chunk.entity_path) for chunk in rc.RrdReader(converted).stream()}
    assert {"/prospect/cloud/spectral/points", "/prospect/cloud/object", "/prospect/plan"} <= entities
    view = tmp_path / "view.rrd"
    assert main(["view", str(ROOT / "recordings" / "scan-boulder.mcap"), "--save", str(view)]) == 0
    for rrd in (converted, view):
        check = _rerun("rrd", "verify", str(rrd))
        assert check.returncode == 0 and "verified without error" in check.stdout + check.stderr, check.stderr[-2000:]
