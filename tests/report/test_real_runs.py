"""The report and the exporter on runs written by the real eval engine (`nkbench.eval`)."""

from __future__ import annotations

import json

import pytest

import nkbench.eval as eval_mod
from nkbench.report import build_report, export_run
from tests.report import traveluav_metrics


@pytest.fixture(scope="module")
def real_runs(tmp_path_factory):
    from tests.fixtures.scene_datasets import make_scene_dataset

    root = tmp_path_factory.mktemp("real")
    ds = make_scene_dataset(root / "ds", n_episodes=8)
    runs = []
    for model in ("expert", "random"):
        for level in ("L1", "L3"):
            out = root / f"{model}_{level}"
            eval_mod.evaluate(
                eval_mod.EvalConfig(model=model, data=ds, split="test_seen", out=out, level=level)
            )
            runs.append(out)
    return ds, runs


def test_report_renders_real_runs(real_runs, tmp_path):
    _, runs = real_runs
    res = build_report(runs, tmp_path / "rep", paper_rows=True)
    main = res.tables[0]
    assert main.id == "main_test_seen" and main.groups() == ["L1", "L3"]
    expert = next(r for r in main.rows if r.method == "Expert" and r.group == "L1")
    assert expert.cells[("Full", "SR")].value >= 75.0  # the privileged upper bound
    rep = json.loads(res.files["json"].read_text())
    assert rep["sim_versions"] == ["kinematic-v2"] and not res.warnings
    trajs = [p for p in res.figures if p.name.startswith("traj_") and p.suffix == ".csv"]
    assert trajs and "reference" in trajs[0].read_text()


def test_traveluav_scripts_reproduce_real_run_numbers(real_runs, tmp_path):
    _, runs = real_runs
    run = runs[0]
    ex = export_run(run, tmp_path / "tu")
    rep = build_report([run], tmp_path / "rep", figures=False, ci=False)
    row = rep.tables[0].rows[0]
    assert ex.difficulty_changes == 0
    for subset, path_type in (("Full", "full"), ("Easy", "easy"), ("Hard", "hard")):
        theirs = traveluav_metrics.analyze(str(ex.out), ex.analysis_dir.name, path_type)
        assert theirs["n"] == row.counts[subset]
        if not theirs["n"]:
            continue
        for metric in ("NE", "SR", "OSR"):
            assert theirs[metric] == pytest.approx(row.cells[(subset, metric)].value, rel=1e-9)
        # The dataset keeps only the 1 m resampled reference: its length is a little shorter
        # than ref_path_length, which bounds the SPL difference.
        spl = row.cells[(subset, "SPL")].value
        assert theirs["SPL"] == pytest.approx(spl, abs=100 * ex.max_reference_length_gap_m / 20.0)


def test_commanded_oracle_rule_names_folders_from_osr_commanded(real_runs, tmp_path):
    import pandas as pd

    _, runs = real_runs
    run = runs[2]  # random, L1
    ep = pd.read_parquet(run / "episodes.parquet")
    ex = export_run(run, tmp_path / "tu", oracle="commanded")
    assert ex.folders["oracle"] == int(((ep["osr_commanded"] == 1) & (ep["sr"] == 0)).sum())
