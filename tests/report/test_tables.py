"""Table semantics: aggregation from the runs' columns, bolding, dashes, paper rows, low-data."""

from __future__ import annotations

import csv

import numpy as np
import pandas as pd
import pytest

from nkbench.report.aggregate import bootstrap_ci, stable_seed
from nkbench.report.leaderboard import PAPER_LABEL, display_rows


def _table(res, tid):
    return next(t for t in res.tables if t.id == tid)


def _row(table, group, method, setting="", paper=False):
    return next(
        r
        for r in table.rows
        if r.group == group and r.method == method and r.setting == setting and r.paper == paper
    )


def test_cells_are_means_of_the_run_columns(golden, golden_report):
    _, runs = golden
    main = _table(golden_report, "main_test_seen")
    row = _row(main, "L1", "TravelUAV")
    ep = pd.read_parquet(row.entries[0].first.path / "episodes.parquet")
    hard = ep[ep["difficulty"] == "hard"]
    assert row.cells[("Full", "NE")].value == pytest.approx(ep["ne"].mean())
    assert row.cells[("Full", "SR")].value == pytest.approx(100 * ep["sr"].mean())
    assert row.cells[("Hard", "OSR")].value == pytest.approx(100 * hard["osr"].mean())
    assert row.cells[("Easy", "SPL")].n == int((ep["difficulty"] == "easy").sum())
    assert row.counts == {"Full": len(ep), "Easy": len(ep) - len(hard), "Hard": len(hard)}


def test_ci_in_csv_is_the_seeded_bootstrap_of_the_episodes(golden_report):
    main = _table(golden_report, "main_test_seen")
    row = _row(main, "L1", "NeuroKalman")
    entry = row.entries[0]
    sr = entry.episodes["sr"].to_numpy(dtype=float)
    lo, hi = bootstrap_ci(sr, stable_seed(0, f"{entry.key}|Full|SR"))
    cell = row.cells[("Full", "SR")]
    assert (cell.ci_low, cell.ci_high) == pytest.approx((100 * lo, 100 * hi))
    assert cell.ci_low <= cell.value <= cell.ci_high
    rows = list(csv.DictReader(golden_report.files["csv"].read_text().splitlines()))
    hit = [
        r
        for r in rows
        if r["table"] == "main_test_seen"
        and r["level"] == "L1"
        and r["method"] == "NeuroKalman"
        and r["subset"] == "Full"
        and r["metric"] == "SR"
    ]
    assert len(hit) == 1 and float(hit[0]["ci_low"]) == pytest.approx(100 * lo, rel=1e-5)
    # OSR has no CI by design (the issue asks for SR, SPL and NE).
    osr = [r for r in rows if r["table"] == "main_test_seen" and r["metric"] == "OSR"]
    assert osr and all(r["ci_low"] == "" for r in osr)


def test_bold_marks_the_best_measured_value_per_level_only(golden_report):
    main = _table(golden_report, "main_test_seen")
    header, rows = display_rows(main)
    col = header.index("Full NE ↓")
    l1 = [(r, line) for r, line in zip(main.rows, rows, strict=True) if r.group == "L1"]
    measured = [(r, line) for r, line in l1 if not r.paper]
    best = min(r.cells[("Full", "NE")].value for r, _ in measured)
    bolded = [r.method for r, line in measured if line[col][1]]
    assert bolded == [
        r.method for r, _ in measured if round(r.cells[("Full", "NE")].value, 2) == round(best, 2)
    ]
    # Paper rows (which have a lower NE than some measured rows) are never bold.
    assert all(not cell[1] for r, line in l1 if r.paper for cell in line)


def test_missing_cells_are_dashes_never_zero(golden_report):
    main = _table(golden_report, "main_test_seen")
    cma = _row(main, "L1", "CMA")  # evaluated on easy episodes only
    assert cma.cells[("Hard", "NE")].missing
    header, rows = display_rows(main)
    line = rows[main.rows.index(cma)]
    for name in ("Hard NE ↓", "Hard SR ↑", "Hard OSR ↑", "Hard SPL ↑"):
        assert line[header.index(name)] == ("-", False)
    md = golden_report.files["md"].read_text()
    cma_line = next(s for s in md.splitlines() if s.startswith("|  | CMA |"))
    assert cma_line.rstrip(" |").endswith("- | - | - | -")
    tex = golden_report.files["tex"].read_text()
    cma_tex = next(s for s in tex.splitlines() if s.startswith(" & CMA & 3/3/0 &"))
    assert cma_tex.endswith("& -- & -- & -- & -- \\\\")
    rows_csv = list(csv.DictReader(golden_report.files["csv"].read_text().splitlines()))
    hard = [r for r in rows_csv if r["method"] == "CMA" and r["subset"] == "Hard"]
    assert hard and all(r["value"] == "" and r["n"] == "0" for r in hard)


def test_paper_rows_are_labelled_and_separate(golden_report):
    main = _table(golden_report, "main_test_seen")
    paper = [r for r in main.rows if r.paper]
    assert {r.group for r in paper} == {"L1", "L2", "L3"}
    nk = _row(main, "L1", "NeuroKalman", paper=True)
    assert nk.cells[("Full", "SR")].value == pytest.approx(25.86)
    md = golden_report.files["md"].read_text()
    assert f"NeuroKalman ({PAPER_LABEL})" in md
    assert f"*{PAPER_LABEL}: reference only, not ranked*" in md
    rows_csv = list(csv.DictReader(golden_report.files["csv"].read_text().splitlines()))
    assert any(
        r["method"] == f"TravelUAV ({PAPER_LABEL})" and r["value"] == "106.28" for r in rows_csv
    )


def test_low_data_rows_are_mean_and_std_over_subset_seeds(golden_report):
    low = _table(golden_report, "low_data")
    row = _row(low, "Test-Seen L1", "NeuroKalman", "10% w/o full pretrain")
    assert len(row.entries) == 3
    per_seed = [100 * e.episodes["sr"].mean() for e in row.entries]
    cell = row.cells[("Full", "SR")]
    assert cell.value == pytest.approx(np.mean(per_seed))
    assert cell.std == pytest.approx(np.std(per_seed, ddof=1))
    assert _row(low, "Test-Seen L1", "NeuroKalman", "100% data").entries
    paper = _row(low, "Test-Seen L1", "NeuroKalman", "10% w/o full pretrain", paper=True)
    assert paper.cells[("Full", "NE")].std == pytest.approx(2.71)


def test_ablation_tables_hold_one_varied_setting(golden_report):
    gain = _table(golden_report, "ablation_gain")
    assert [r.setting for r in gain.rows if not r.paper] == ["K=0.1", "K=0.5", "Learnable"]
    mem = _table(golden_report, "ablation_memory")
    assert [r.setting for r in mem.rows if not r.paper] == ["M=5", "M=10"]
    thr = _table(golden_report, "ablation_threshold")
    assert [r.setting for r in thr.rows if not r.paper] == ["sigma=0.3", "sigma=0.5"]
    post = _table(golden_report, "post_kf")
    assert [r.method for r in post.rows if not r.paper] == [
        "TravelUAV",
        "TravelUAV + Post-KF",
        "NeuroKalman",
    ]
    # Ablation variants never leak into the main table.
    main = _table(golden_report, "main_test_seen")
    assert (
        sum(r.method == "NeuroKalman" and not r.paper and r.group == "L1" for r in main.rows) == 1
    )


def test_teacher_forced_table_reads_ade_fde(golden_report):
    tf = _table(golden_report, "teacher_forced_test_seen")
    row = _row(tf, "L1", "NeuroKalman")
    assert row.cells[("Full", "ADE")].value == pytest.approx(row.entries[0].episodes["ade"].mean())
    assert row.cells[("Full", "ADE")].ci_low is not None


def test_report_json_records_inputs(golden_report):
    import json

    rep = json.loads(golden_report.files["json"].read_text())
    assert len(rep["runs"]) == 23
    assert len(rep["fingerprints"]) == 1 and rep["fingerprints"][0].startswith("sha256:")
    assert rep["sim_versions"] == ["kinematic-v1"] and rep["mixed"] is False
    assert rep["duplicates"] == [] and rep["options"]["seed"] == 0
    assert all(f.startswith("figures/") for f in rep["figures"])


def test_bare_registry_names_read_as_the_papers_method_names():
    from nkbench.report.runs import display_name

    assert display_name("random", {}) == "Random Action"
    assert display_name("neurokalman", {}) == "NeuroKalman"
    assert display_name("postkf", {"inner": "cma"}) == "CMA + Post-KF"
    assert display_name("mymodel", {}) == "mymodel"


def test_packaged_paper_tables_hold_tables_1_to_7():
    from nkbench.report.leaderboard import load_paper_tables

    p = load_paper_tables()
    assert len(p) == 496
    assert set(p["table"]) == {
        "main_test_seen",
        "unseen",
        "low_data",
        "ablation_gain",
        "ablation_memory",
        "post_kf",
        "ablation_threshold",
    }
    nk = p[
        (p["table"] == "main_test_seen")
        & (p["level"] == "L1")
        & (p["method"] == "NeuroKalman")
        & (p["subset"] == "Full")
        & (p["metric"] == "SR")
    ]
    assert nk["value"].tolist() == ["25.86"]


def test_fine_tuned_runs_with_bare_labels_read_as_ft_rows(golden, tmp_path):
    from nkbench.report import build_report
    from tests.report.factory import RunSpec, write_run

    ds, _ = golden
    full = write_run(tmp_path / "full", ds, RunSpec("traveluav", "traveluav", drift=0.8))
    ft = write_run(
        tmp_path / "ft",
        ds,
        RunSpec("traveluav", "traveluav", drift=0.7, settings={"fraction": 0.1, "init": "ck/full"}),
    )
    res = build_report([full, ft], tmp_path / "out", figures=False)
    assert [r.method for r in res.tables[0].rows] == ["TravelUAV", "TravelUAV-FT"]
    assert not res.duplicates


def test_ci_options(golden, tmp_path):
    from nkbench.report import build_report

    _, runs = golden
    res = build_report(runs[2:4], tmp_path / "a", figures=False, md_ci=True)
    line = next(s for s in res.files["md"].read_text().splitlines() if "| NeuroKalman |" in s)
    assert line.count("[") == 9  # NE, SR, SPL x Full, Easy, Hard
    res = build_report(runs[2:4], tmp_path / "b", figures=False, ci=False)
    rows = list(csv.DictReader(res.files["csv"].read_text().splitlines()))
    assert rows and all(r["ci_low"] == "" and r["ci_high"] == "" for r in rows)


def test_privileged_expert_is_shown_but_never_bold(golden, tmp_path):
    from nkbench.report import build_report
    from tests.report.factory import RunSpec, write_run

    dataset, runs = golden
    # A near-perfect expert run beside the golden L1 runs: it must not take the bold.
    expert = write_run(tmp_path / "expert", dataset, RunSpec("expert", "expert", drift=0.0))
    res = build_report([*runs, expert], tmp_path / "rep", formats=("md",), figures=False)
    main = _table(res, "main_test_seen")
    header, rows = display_rows(main)
    l1 = [(r, line) for r, line in zip(main.rows, rows, strict=True) if r.group == "L1"]
    exp = [(r, line) for r, line in l1 if r.privileged]
    assert len(exp) == 1 and not any(cell[1] for cell in exp[0][1])
    others = [(r, line) for r, line in l1 if not r.privileged and not r.paper]
    col = header.index("Full NE ↓")
    assert any(line[col][1] for _, line in others)
    assert exp[0][0].cells[("Full", "NE")].value < min(
        r.cells[("Full", "NE")].value for r, _ in others
    )
