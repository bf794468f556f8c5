"""The live Rerun view: a scan streamed to a viewer's gRPC server as it happens holds what its scan.rrd
holds; `view --live` shows the bus; no display is one line and the .rrd; every scan is its own recording.

The "viewer" here is Rerun's own gRPC server, `rerun --port P --save FILE` (the binary beside this Python:
no display needed), which writes what it receives to FILE, read back with rerun.chunk.RrdReader."""

import os
import shutil
import signal
import subprocess
import sys
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc
from conftest import ROOT, free_port, spawn, wait_for_line, wait_until

from prospect_flow import topics
from prospect_flow.apps.cli import main
from prospect_flow.apps.scan import run_scan, scan_document
from prospect_flow.messages import pb, set_repeated, to_ndarray
from prospect_flow.messages.geometry import point_cloud
from prospect_flow.rig.stored import metadata_for
from prospect_flow.runtime.recording import McapWriter
from prospect_flow.viz.rerun_live import viewer_executable
from prospect_flow.viz.rerun_view import build_view


def _rows(rrd: Path) -> Counter:
    """Rows per entity (user entities only); a file still being written is read up to its last whole message."""
    rows: Counter = Counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a received stream has no footer until its server exits
        for chunk in rc.RrdReader(rrd).stream():
            if not str(chunk.entity_path).startswith("/__"):
                rows[str(chunk.entity_path)] += chunk.num_rows
    return rows


def _identity(rrd: Path) -> tuple[str, str]:
    """(recording id, recording name) of an .rrd."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(rrd)
        names = [row["RecordingInfo:name"] for chunk in reader.stream() if str(chunk.entity_path) == "/__properties"
                 for row in chunk.to_record_batch().to_pylist() if row.get("RecordingInfo:name")]
        return reader.recordings()[0].recording_id, names[-1][0]


def _until(condition, *, what: str, detail=None):
    """The gRPC server writes what it got on its own thread (slowly on a loaded machine)."""
    return wait_until(condition, timeout_s=60.0, what=what, detail=detail)


@pytest.fixture
def grpc_server(tmp_path):
    """Rerun's own gRPC server saving what it receives: (its URL, the file)."""
    exe = viewer_executable()
    assert exe is not None and exe.parent == Path(sys.executable).parent  # beside the interpreter, not from PATH
    port, received = free_port(), tmp_path / "received.rrd"
    # its own process group: bin/rerun is a Python launcher whose child is the server
    proc = subprocess.Popen([str(exe), "--port", str(port), "--save", str(received)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RERUN_APP_ONLY": "true"}, start_new_session=True)
    try:
        wait_for_line(proc, "Listening for gRPC connections")
        yield f"rerun+http://127.0.0.1:{port}/proxy", received
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=10)


def test_a_scan_streamed_live_holds_what_its_rrd_holds(tmp_path, grpc_server):
    url, received = grpc_server
    lines: list[str] = []
    res = run_scan(tmp_path / "scan", scene="checker", voxel_m=0.06, camera_scale=0.25, in_process=True,
                   viewer_url=url, log=lines.append)
    assert res.finished and res.view == tmp_path / "scan" / "scan.rrd"
    assert not any("Rerun" in line for line in lines), lines
    rrd_rows = _rows(res.view)
    # the recorder's last Health is written into its file as it closes, after the stream: only the .rrd has it
    rrd_rows = Counter({k: v for k, v in rrd_rows.items() if not k.startswith("/health/recorder/")})
    def _live() -> Counter:
        return Counter({k: v for k, v in _rows(received).items() if not k.startswith("/health/recorder/")})

    live_rows = _until(lambda: (rows := _live()) == rrd_rows and rows, what="the live stream to arrive",
                       detail=lambda: f"received {dict(_rows(received))}, the .rrd holds {dict(rrd_rows)}")
    assert live_rows == rrd_rows  # the same entities, row for row
    # the 4D cloud grows by one row per acquisition, on both
    assert rrd_rows["/world/cloud4d"] == rrd_rows["/world/footprint"] == res.acquisitions > 5
    live_id, live_name = _identity(received)
    file_id, file_name = _identity(res.view)
    scan_id = scan_document(scene="checker", voxel_m=0.06, camera_scale=0.25).scan.id
    assert live_name == file_name == scan_id and live_id != file_id  # one scan, two recordings


def test_the_rrd_of_the_committed_scan_has_one_cloud4d_row_per_acquisition(tmp_path):
    stats = build_view(ROOT / "recordings" / "scan-boulder.mcap", tmp_path / "b.rrd")
    rows = _rows(tmp_path / "b.rrd")
    assert rows["/world/cloud4d"] == rows["/world/footprint"] == rows["/world/probe"] == 26
    assert stats.logged["/world/cloud4d"] == 26 and stats.skipped == 0


def _recording(path: Path, scan_id: str, start_ns: int) -> Path:
    """A small recording of scan `scan_id` whose recorder started at `start_ns` (wall clock)."""
    path.parent.mkdir(parents=True)
    with McapWriter(path, metadata=metadata_for(f'[scan]\nid = "{scan_id}"\nseed = 0\n')) as w:
        pts = np.random.default_rng(0).normal(size=(50, 3)) * 0.05
        w.write_message(topics.OBJECT_CLOUD.key, point_cloud(pts, stamp_ns=1, frame_id="base"), start_ns)
        spec = pb.CalibratedSpectrum()
        spec.header.stamp_ns, spec.header.viewpoint_index, spec.header.acquisition_id = 2, 0, 1
        set_repeated(spec.reflectance, np.full(8, 0.5))
        set_repeated(spec.wavelengths_nm, np.linspace(500, 1100, 8))
        assoc = pb.Association()
        assoc.header.CopyFrom(spec.header)
        to_ndarray(np.arange(5), out=assoc.point_indices)
        w.write_message(topics.ASSOCIATION.key, assoc, start_ns + 1)
        w.write_message(topics.SPECTRUM_CALIBRATED.key, spec, start_ns + 2)
    return path


def test_every_scan_is_a_recording_of_its_own_named_after_the_scan(tmp_path):
    """Two scans of the same id (both files named scan.mcap) started at different times: two recording ids;
    the same scan viewed twice: one."""
    first = _recording(tmp_path / "a" / "scan.mcap", "boulder-normal-0", 1_700_000_000_000_000_000)
    second = _recording(tmp_path / "b" / "scan.mcap", "boulder-normal-0", 1_700_000_060_000_000_000)
    ids = {}
    for name, mcap in (("a", first), ("b", second), ("a again", first)):
        build_view(mcap, tmp_path / f"{name}.rrd")
        ids[name], recording_name = _identity(tmp_path / f"{name}.rrd")
        assert recording_name == "boulder-normal-0"
    assert ids["a"] != ids["b"] and ids["a"] == ids["a again"]


def _viewer_shown() -> Path:
    """The viewer as the one-line message names it: beside the interpreter, relative to the working directory."""
    rerun = Path(sys.executable).parent / "rerun"
    return rerun.relative_to(Path.cwd()) if rerun.is_relative_to(Path.cwd()) else rerun


def _headless_env() -> dict:
    """No display, and a PATH without the venv: the viewer must be found beside the interpreter."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "VIRTUAL_ENV")}
    env["PATH"] = "/usr/bin:/bin"
    return env


def test_view_with_no_display_writes_the_rrd_and_says_so_in_one_line(tmp_path):
    mcap = tmp_path / "demo.mcap"
    shutil.copyfile(ROOT / "recordings" / "demo.mcap", mcap)
    proc = subprocess.run([sys.executable, "-m", "prospect_flow", "view", str(mcap)], capture_output=True, text=True,
                          timeout=60, env=_headless_env(), stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [f"prospect: no Rerun viewer can open here (no display); wrote "
                                        f"{tmp_path / 'demo.rrd'} — open it with {_viewer_shown()} "
                                        f"{tmp_path / 'demo.rrd'}"]
    assert _rows(tmp_path / "demo.rrd")["/spectra/calibrated"] == 12


def test_a_viewer_that_cannot_open_its_window_is_one_line_and_the_rrd(tmp_path):
    """The viewer beside the interpreter is spawned although PATH lacks the venv; a display it cannot reach
    makes it exit, which is one line (not a traceback) and the .rrd."""
    mcap = tmp_path / "demo.mcap"
    shutil.copyfile(ROOT / "recordings" / "demo.mcap", mcap)
    env = {**_headless_env(), "DISPLAY": f":{free_port()}"}  # no X server there
    proc = subprocess.run([sys.executable, "-m", "prospect_flow", "view", str(mcap)], capture_output=True, text=True,
                          timeout=60, env=env, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("prospect: no Rerun viewer can open here (the viewer exited: ") and "X server" in line
    assert line.endswith(f"; wrote {tmp_path / 'demo.rrd'} — open it with {_viewer_shown()} {tmp_path / 'demo.rrd'}")


def test_scan_view_with_no_display_is_one_line_and_the_rrd(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "scan"
    code = main(["scan", "--in-process", "--scene", "slab", "--voxel", "0.08", "--camera-scale", "0.25", "--view",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0 and (out / "scan.rrd").stat().st_size > 0
    said = [line for line in err.splitlines() if "Rerun" in line]
    assert said == [f"prospect: no Rerun viewer can open here (no display); wrote {out / 'scan.rrd'} — open it with "
                    f"{_viewer_shown()} {out / 'scan.rrd'}"], err


def test_a_viewer_url_nothing_answers_at_is_one_line(tmp_path):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    proc = subprocess.run([sys.executable, "-m", "prospect_flow", "view", "--live", "--viewer", url],
                          capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"prospect: error: no Rerun viewer can open here (nothing answers at {url}); "
                                        "start one where there is a display and give --viewer "
                                        "rerun+http://HOST:9876/proxy"]


def test_view_live_shows_the_running_bus_until_stopped(grpc_server, zenoh_port):
    """`prospect view --live` joins the Zenoh network (a real peer here) and streams what crosses it."""
    from prospect_flow.runtime.bus.zenoh_bus import ZenohBus

    url, received = grpc_server
    proc = spawn("view", "--live", "--viewer", url)
    try:
        wait_for_line(proc, "rerun: showing the bus live")
        with ZenohBus() as bus:
            def shown() -> bool:  # until the view's subscriptions have matched ours
                progress = pb.ScanProgress(state=pb.SCAN_ACQUIRING, planned=1)
                progress.header.scan_id = "slab-normal-7"
                bus.publish(topics.SCAN_PROGRESS.key, progress)
                return _rows(received)["/events"] > 0

            _until(shown, what="the live view to subscribe")
            path = ROOT / "recordings" / "scan-slab.mcap"
            from prospect_flow.runtime.recording.reader import RecordingReader

            with RecordingReader(path) as reader:  # a scan's object cloud and first acquisition, re-published
                wanted = [topics.OBJECT_CLOUD.key, topics.ASSOCIATION.key, topics.SPECTRUM_CALIBRATED.key]
                first = {}
                for rec in reader.messages(wanted):
                    first.setdefault(rec.topic, rec.envelope)
            for key in wanted[::-1]:  # the acquisition before the cloud: the view waits for it
                bus.publish_envelope(first[key])
            _until(lambda: _rows(received)["/world/cloud4d"] == 1, what="the 4D cloud")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "entities to " + url in out
        assert _identity(received)[1] == "slab-normal-7"  # named after the first scan id on the bus
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
