"""docs/rerun-4d.png: the scan's Rerun view (the committed checker scan), screenshotted by Rerun's own viewer.

Run it from the repository with the project's venv: `.venv/bin/python scripts/rerun_screenshot.py [OUT.png]`.
It builds the .rrd with `prospect view --save` (the code every scan's scan.rrd comes from), starts the
viewer headless (`rerun --headless`: an offscreen window the SDK drives, no display needed), opens the .rrd,
puts the time cursor on the last acquisition and saves a screenshot (rerun.Viewer.save_screenshot). Headless
rendering needs a Vulkan driver: Mesa's software one (apt: mesa-vulkan-drivers) is installed when none is there.
Not part of the test suite.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDING = ROOT / "recordings" / "scan-checker.mcap"
WINDOW = "1600x900"


def ensure_vulkan() -> None:
    """Mesa's lavapipe (a CPU Vulkan driver) unless some Vulkan driver is installed."""
    if glob.glob("/usr/share/vulkan/icd.d/*.json") or glob.glob("/etc/vulkan/icd.d/*.json"):
        return
    apt = shutil.which("apt-get")
    if apt is None:
        sys.exit("rerun_screenshot: no Vulkan driver and no apt-get to install Mesa's (mesa-vulkan-drivers)")
    sudo = [] if os.geteuid() == 0 else ["sudo"]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run([*sudo, apt, "update"], check=True, env=env)
    subprocess.run([*sudo, apt, "install", "-y", "--no-install-recommends", "mesa-vulkan-drivers"], check=True, env=env)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def last_viewpoint(viewer) -> int:
    """The viewpoint timeline's end, once the viewer has loaded the recording."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        for rec in viewer.get_state().recordings:
            for timeline in rec.timelines:
                if timeline.name == "viewpoint" and timeline.end is not None:
                    return int(timeline.end)
        time.sleep(0.2)
    sys.exit("rerun_screenshot: the viewer did not load the recording within 60 s")


def main(out: Path) -> None:
    import rerun as rr

    from prospect_flow.viz.rerun_live import viewer_executable

    ensure_vulkan()
    exe = viewer_executable()
    if exe is None:
        sys.exit("rerun_screenshot: no rerun viewer beside this Python (pip install rerun-sdk)")
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / RECORDING.with_suffix(".rrd").name
        subprocess.run([sys.executable, "-m", "prospect_flow", "view", str(RECORDING), "--save", str(rrd)], check=True)
        viewer = rr.Viewer.spawn(headless=True, port=free_port(), executable_path=str(exe),
                                 extra_args=["--window-size", WINDOW])
        try:
            viewer.open(str(rrd))
            end = last_viewpoint(viewer)
            viewer.set_time("viewpoint", sequence=end, play_state="paused")
            time.sleep(8.0)  # the viewer's requests are not ordered with its painting: let it draw every chunk
            out.parent.mkdir(parents=True, exist_ok=True)
            viewer.save_screenshot(str(out.resolve()))
        finally:
            viewer.quit()
    print(f"wrote {out} (viewpoint {end} of {RECORDING.name})")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "rerun-4d.png")
