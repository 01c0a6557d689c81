"""Guards: mixed setups refused, duplicates reported, shards merged, bad runs named clearly."""

from __future__ import annotations

import json
import shutil

import pytest

from nkbench.errors import ReportError, SpecError
from nkbench.report import build_report, load_run
from tests.report.factory import RunSpec, write_run


@pytest.fixture(scope="module")
def base(golden, tmp_path_factory):
    ds, _ = golden
    root = tmp_path_factory.mktemp("guards")
    a = write_run(root / "a", ds, RunSpec("TravelUAV", "traveluav", drift=0.8))
    b = write_run(root / "b", ds, RunSpec("NeuroKalman", "neurokalman", drift=0.2))
    return ds, root, a, b


@pytest.mark.parametrize(
    ("override", "kind"),
    [
        ({"fingerprint": "sha256:" + "f" * 64}, "dataset fingerprints"),
        ({"sim": "kinematic-v2"}, "sim versions"),
        ({"metrics_version": "nkbench-metrics-v0"}, "metric versions"),
    ],
)
def test_mixed_setups_are_refused_unless_allowed(base, tmp_path, override, kind):
    ds, _, a, _ = base
    odd = write_run(tmp_path / "odd", ds, RunSpec("NeuroKalman", "neurokalman", **override))
    with pytest.raises(ReportError, match=f"different {kind}.*--allow-mixed"):
        build_report([a, odd], tmp_path / "out", figures=False)
    res = build_report([a, odd], tmp_path / "out", allow_mixed=True, figures=False)
    rep = json.loads(res.files["json"].read_text())
    assert rep["mixed"] is True
    assert "Mixed setups allowed" in res.files["md"].read_text()


def test_duplicate_runs_are_reported_and_counted_once(base, tmp_path):
    _, _, a, b = base
    copy = tmp_path / "a_again"
    shutil.copytree(a, copy)
    res = build_report([a, b, copy], tmp_path / "out", figures=False)
    assert len(res.duplicates) == 1 and res.duplicates[0]["dropped"] == str(copy)
    assert "Duplicate:" in res.files["md"].read_text()
    main = res.tables[0]
    assert [r.method for r in main.rows] == ["TravelUAV", "NeuroKalman"]
    # Another seed of the same model is a second run for one row: reported, first kept.
    ds = base[0]
    other = write_run(tmp_path / "seed1", ds, RunSpec("TravelUAV", "traveluav", seed=1))
    res = build_report([a, other], tmp_path / "out2", figures=False)
    assert len(res.duplicates) == 1 and "two runs for one row" in res.duplicates[0]["reason"]


def test_shards_merge_into_one_row(base, tmp_path):
    ds, _, a, _ = base
    s0 = write_run(tmp_path / "s0", ds, RunSpec("TravelUAV", "traveluav", drift=0.8, shard="0/2"))
    s1 = write_run(tmp_path / "s1", ds, RunSpec("TravelUAV", "traveluav", drift=0.8, shard="1/2"))
    res = build_report([s0, s1], tmp_path / "out", figures=False)
    row = res.tables[0].rows[0]
    assert row.counts["Full"] == 6 and len(row.entries[0].runs) == 2 and not res.warnings
    res = build_report([s0], tmp_path / "out1", figures=False)
    assert any("shards 1 of 2 are missing" in w for w in res.warnings)


def test_incomplete_and_missing_runs_give_one_clear_line(base, tmp_path):
    ds, _, a, _ = base
    inc = write_run(tmp_path / "inc", ds, RunSpec("TravelUAV", "traveluav", complete=False))
    with pytest.raises(ReportError, match="incomplete run.*--resume"):
        load_run(inc)
    with pytest.raises(ReportError, match="no such run directory"):
        load_run(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="run.json is missing"):
        load_run(tmp_path / "empty")
    short = tmp_path / "short"
    shutil.copytree(a, short)
    meta = json.loads((short / "run.json").read_text())
    meta["episodes"] += 2
    (short / "run.json").write_text(json.dumps(meta))
    with pytest.raises(ReportError, match="episodes.parquet has 6 rows, run.json says 8"):
        load_run(short)


def test_spec_violations_are_named(base, tmp_path):
    import pyarrow.parquet as pq

    _, _, a, _ = base
    bad = tmp_path / "bad"
    shutil.copytree(a, bad)
    t = pq.read_table(bad / "episodes.parquet").drop_columns(["spl"])
    pq.write_table(t, bad / "episodes.parquet")
    with pytest.raises(SpecError, match=r"missing required columns \['spl'\]"):
        load_run(bad)
    meta = json.loads((a / "run.json").read_text())
    for key, val, msg in (
        ("level", "L9", "level = 'L9'"),
        ("results_spec_version", "9.0", "cannot be read"),
        ("episodes", "6", "episodes = '6', expected int"),
        ("complete", 1, "complete = 1, expected bool"),
    ):
        shutil.copytree(a, tmp_path / key)
        (tmp_path / key / "run.json").write_text(json.dumps({**meta, key: val}))
        with pytest.raises(SpecError, match=msg):
            load_run(tmp_path / key)


def test_bad_options(base, tmp_path):
    _, _, a, _ = base
    with pytest.raises(ReportError, match="unknown format"):
        build_report([a], tmp_path / "o", formats=("md", "pdf"))
    with pytest.raises(ReportError, match="no runs"):
        build_report([], tmp_path / "o")


def test_relative_dataset_path_resolves_from_the_run(base, tmp_path):
    from nkbench.report.runs import resolve_dataset

    ds, _, a, _ = base
    run_dir = tmp_path / "runs" / "a"
    shutil.copytree(a, run_dir)
    shutil.copytree(ds, tmp_path / "data")
    meta = json.loads((run_dir / "run.json").read_text())
    meta["dataset"]["path"] = "data"  # relative to where eval ran (tmp_path)
    (run_dir / "run.json").write_text(json.dumps(meta))
    found = resolve_dataset(load_run(run_dir))
    assert found is not None and found.root.resolve() == (tmp_path / "data").resolve()
