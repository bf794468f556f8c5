"""`prospect sweep`: every recording × every combination of parameter values, reprocessed as Dask tasks."""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import pytest

from prospect_flow.apps.cli import main
from prospect_flow.apps.sweep import parse_sets, run_sweep, sweep_runs
from prospect_flow.errors import ConfigError

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_sets_parse_into_a_product_of_runs(tmp_path):
    sets = parse_sets(["annotator.epsilon_m=0.002,0.004", "annotator.na=0.22,0.5,0.6"])
    assert sets == [("annotator.epsilon_m", ["0.002", "0.004"]), ("annotator.na", ["0.22", "0.5", "0.6"])]
    runs = sweep_runs([Path("a.mcap"), Path("b.mcap")], sets, tmp_path)
    assert len(runs) == 12 and len({r.out for r in runs}) == 12
    assert runs[0].overrides() == {"annotator": {"epsilon_m": "0.002", "na": "0.22"}}
    assert runs[0].out.parent == tmp_path / "a"
    for bad, msg in (("epsilon_m=1", "expected NODE.KEY=VALUE"), ("annotator.na=0.2,,0.3", "empty value"),
                     ("annotator.na", "expected NODE.KEY=VALUE")):
        with pytest.raises(ConfigError, match=msg):
            parse_sets([bad])
    with pytest.raises(ConfigError, match="given twice"):
        parse_sets(["annotator.na=0.2", "annotator.na=0.3"])
    with pytest.raises(ConfigError, match="share a file name"):
        sweep_runs([Path("x/a.mcap"), Path("y/a.mcap")], sets, tmp_path)


def test_a_two_file_three_value_sweep_on_a_local_dask_cluster_equals_six_hand_run_replays(tmp_path):
    recordings = [RECORDINGS / "scan-checker.mcap", RECORDINGS / "scan-slab.mcap"]
    values = ["0.002", "0.004", "0.008"]
    sets = parse_sets([f"annotator.epsilon_m={','.join(values)}"])
    out = tmp_path / "sweep"
    results = run_sweep(recordings, sets, out, nodes=("annotator",), workers=2, log=lambda s: None)
    assert [(Path(r["recording"]).name, dict(r["values"])["annotator.epsilon_m"]) for r in results] == [
        (rec.name, v) for rec in recordings for v in values]
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["annotator.epsilon_m"] for r in rows] == values * 2
    for rec in recordings:  # a deeper cone reaches more points (on the flat slab, past 4 mm no more)
        observed = [float(r["observed"]) for r in rows if Path(r["recording"]).name == rec.name]
        assert 0 < observed[0] <= observed[1] <= observed[2] < 1 and observed[0] < observed[2]
    assert all(0 < float(r["footprint_sam"]) < 1.6 for r in rows)
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "sweep-timings.csv").exists()
    # each output is what `prospect replay REC --nodes annotator --set annotator.epsilon_m=V` writes by hand
    (tmp_path / "by-hand").mkdir()
    for result in results:
        epsilon = dict(result["values"])["annotator.epsilon_m"]
        by_hand = tmp_path / "by-hand" / f"{Path(result['recording']).stem}-{epsilon}.mcap"
        assert main(["replay", result["recording"], "--nodes", "annotator", "--out", str(by_hand),
                     "--set", f"annotator.epsilon_m={epsilon}"]) == 0
        assert _digest(Path(result["out"])) == _digest(by_hand), result["out"]
    # and the sweep again gives the same bytes, table included
    again = run_sweep(recordings, sets, tmp_path / "again", nodes=("annotator",), workers=1, log=lambda s: None)
    assert [_digest(Path(r["out"])) for r in again] == [_digest(Path(r["out"])) for r in results]
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()
    assert (tmp_path / "again" / "sweep.png").read_bytes() == (out / "sweep.png").read_bytes()
    with pytest.raises(ConfigError, match="sweep.csv exists; pass --force"):
        run_sweep(recordings, sets, out, nodes=("annotator",), log=lambda s: None)


def test_a_missing_recording_or_scheduler_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="no such recording"):
        run_sweep([tmp_path / "nope.mcap"], [], tmp_path / "o", log=lambda s: None)
    with pytest.raises(ConfigError, match="no Dask scheduler at tcp://127.0.0.1:9"):
        run_sweep([RECORDINGS / "demo.mcap"], [], tmp_path / "o", scheduler="tcp://127.0.0.1:9", log=lambda s: None)
