"""The demo end to end on the tiny preset: every stage runs and the report files are there."""

import csv
import json

import pytest
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.dataset.validate import validate


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    r = CliRunner().invoke(app, ["demo", "--preset", "tiny", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out, r.output


def test_demo_writes_datasets_checkpoints_runs_and_report(demo_out):
    out, output = demo_out
    assert validate(out / "dataset").ok
    assert validate(out / "converted").ok
    for m in ("neurokalman", "traveluav", "cma"):
        assert (out / "checkpoints" / m / "config.json").is_file()
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert "neurokalman-test_seen-L3-cl" in runs and "cma-test_seen-L1-tf" in runs
    for r in (out / "runs").iterdir():
        assert json.loads((r / "run.json").read_text())["complete"] is True
    rep = out / "report"
    md = (rep / "leaderboard.md").read_text()
    assert "NeuroKalman" in md and "TravelUAV" in md and "CMA" in md
    assert "L1" in md and "L3" in md and "Unseen" in md
    with open(rep / "leaderboard.csv") as f:
        rows = list(csv.DictReader(f))
    methods = {r["method"] for r in rows}
    assert {"NeuroKalman", "TravelUAV", "CMA"} <= methods
    assert (rep / "leaderboard.tex").read_text().count("\\toprule") >= 2
    pngs = list((rep / "figures").glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert "leaderboard:" in output
