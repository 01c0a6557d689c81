"""Figures: PNG files that decode and are not blank, with their CSVs."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from matplotlib import image


def test_pngs_decode_and_are_not_blank(golden_report):
    pngs = [p for p in golden_report.figures if p.suffix == ".png"]
    assert any(p.name.startswith("drift_") for p in pngs)
    assert any(p.name.startswith("traj_") for p in pngs)
    for p in pngs:
        img = image.imread(p)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert float(np.ptp(img[..., :3])) > 0.2, f"{p.name} looks blank"
        assert p.with_suffix(".csv").is_file()


def test_drift_csv_is_the_mean_ref_error_per_step(golden_report):
    main = golden_report.tables[0]
    row = next(r for r in main.rows if r.group == "L1" and r.method == "TravelUAV" and not r.paper)
    st = row.entries[0].first.steps()
    eps = row.entries[0].episodes
    hard = set(eps.loc[eps["difficulty"] == "hard", "episode_index"])
    path = golden_report.out / "figures" / "drift_test_seen_L1.csv"
    rows = [r for r in csv.DictReader(path.read_text().splitlines()) if r["method"] == "TravelUAV"]
    for subset, sel in (("Full", st), ("Hard", st[st["episode_index"].isin(hard)])):
        want = sel[sel["step"] == 3]["ref_error"]
        got = next(r for r in rows if r["subset"] == subset and r["step"] == "3")
        assert float(got["mean"]) == pytest.approx(want.mean(), rel=1e-5)
        assert int(got["n"]) == len(want)
        assert float(got["ci_low"]) <= float(got["mean"]) <= float(got["ci_high"])


def test_trajectory_csv_has_reference_and_methods(golden_report):
    trajs = [p for p in golden_report.figures if p.name.startswith("traj_") and p.suffix == ".csv"]
    series = {r["series"] for r in csv.DictReader(trajs[0].read_text().splitlines())}
    assert "reference" in series and len(series) >= 3


def test_figures_degrade_without_the_dataset(golden, tmp_path):
    import json

    from nkbench.report import build_report
    from tests.report.factory import RunSpec, write_run

    ds, _ = golden
    runs = [
        write_run(tmp_path / n, ds, RunSpec(n, "traveluav", drift=d))
        for n, d in (("A", 0.3), ("B", 1.0))
    ]
    for r in runs:
        meta = json.loads((r / "run.json").read_text())
        meta["dataset"]["path"] = str(tmp_path / "moved_away")
        (r / "run.json").write_text(json.dumps(meta))
    res = build_report(runs, tmp_path / "out")
    assert any("not found" in w for w in res.warnings)
    trajs = [p for p in res.figures if p.name.startswith("traj_") and p.suffix == ".png"]
    assert trajs and image.imread(trajs[0]).size > 0
    series = {
        row.split(",")[0] for row in trajs[0].with_suffix(".csv").read_text().splitlines()[1:]
    }
    assert series == {"A", "B"}


def test_executed_path_is_the_flown_trace_and_is_not_kept(golden_report):
    """The trajectory path is the first decision position, then every sim-rate point in step
    order (decision positions without ``flown``); figures keep no trace frames in memory."""
    from nkbench.report.figures import executed_path

    main = golden_report.tables[0]
    entry = next(e for r in main.rows if not r.paper for e in r.entries)
    run = entry.first
    st = run.steps(("episode_index", "step", "position", "flown"))
    i = int(st["episode_index"].iloc[-1])
    rows = st[st["episode_index"] == i].sort_values("step")
    assert len(rows) > 1
    want = [np.asarray(rows["position"].iloc[0])]
    if rows["flown"].notna().all():
        want += [np.asarray(p) for f in rows["flown"] for p in f]
    else:
        want = [np.asarray(p) for p in rows["position"]]
    np.testing.assert_array_equal(executed_path(entry, i), np.vstack(want))
    assert len(executed_path(entry, 10**9)) == 0  # an episode the run does not have
    run._steps.clear()
    executed_path(entry, i)
    assert not run._steps  # read per call, not cached as pandas objects
