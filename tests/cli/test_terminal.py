"""Terminal tables never lose a column: 80 columns, narrower, and in a pipe (markdown)."""

from __future__ import annotations

import io
import json

import pytest
from rich.console import Console
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.cli.report import leaderboard_table
from nkbench.cli.terminal import TextTable, column_groups, markdown_lines, print_table
from tests.report.factory import write_golden_runs

runner = CliRunner()


def _term(width: int) -> Console:
    return Console(width=width, force_terminal=True, record=True, file=io.StringIO())


def _wide() -> TextTable:
    header = ["Group", "Method", "Episodes (F/E/H)"] + [
        f"{s} {m}" for s in ("Full", "Easy", "Hard") for m in ("NE ↓", "SR ↑", "OSR ↑", "SPL ↑")
    ]
    rows = [
        ["L1", "NeuroKalman (published, AirSim)", "150/90/60"]
        + [f"{100 * i + j + 0.25:.2f}" for j in range(12)]
        for i in range(3)
    ]
    return TextTable("Main results", header, rows, key_columns=2, right_from=2)


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    return write_golden_runs(tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("width", [80, 72])
def test_narrow_terminal_keeps_every_cell(width):
    t = _wide()
    con = _term(width)
    print_table(t, con)
    text = con.export_text()
    assert "…" not in text
    assert max(len(line) for line in text.splitlines()) <= width
    groups = column_groups(t, con)
    assert groups is not None and len(groups) > 1  # cut into column groups, keys in each
    assert all(g[:2] == [0, 1] for g, _ in groups)
    assert sorted({j for g, _ in groups for j in g}) == list(range(len(t.header)))
    for cell in [*t.header, *(c for r in t.rows for c in r)]:
        assert cell in text, cell


def test_very_narrow_terminal_prints_records():
    t = _wide()
    con = _term(30)
    print_table(t, con)
    text = con.export_text()
    assert "…" not in text and column_groups(t, con) is None
    for cell in [*t.header, *(c for r in t.rows for c in r)]:
        assert cell.split()[0] in text


def test_pipe_prints_markdown_with_every_column():
    t = _wide()
    buf = io.StringIO()
    con = Console(file=buf, width=80, force_terminal=False)  # a pipe: not a terminal
    print_table(t, con)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.startswith("|")]
    assert lines == markdown_lines(t)[2:]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == t.header
    for line, row in zip(lines[2:], t.rows, strict=True):
        assert [c.strip() for c in line.strip("|").split("|")] == row
    assert max(len(ln) for ln in lines) > 80  # nothing was wrapped or cut at the width


def test_free_text_columns_wrap_without_loss():
    notes = "examples/logs/mcap/ros2_tf.mcap: no pose topic found; a TFMessage topic needs a child"
    t = TextTable("convert", ["source", "status", "notes"], [["logs/a.mcap", "failed", notes]])
    t.wrap = (2,)
    con = _term(50)
    print_table(t, con)
    text = con.export_text()
    assert "…" not in text and max(len(x) for x in text.splitlines()) <= 50
    body = "".join(ln.split("│")[3] for ln in text.splitlines() if ln.count("│") == 4)
    assert body.replace(" ", "") == notes.replace(" ", "")


def test_leaderboards_fit_80_columns(golden):
    from nkbench.report import build_report

    _, runs = golden
    res = build_report(runs, golden[0].parent / "rep", paper_rows=True, ci=False, figures=False)
    for table in res.tables:
        t = leaderboard_table(table)
        con = _term(80)
        print_table(t, con)
        text = con.export_text()
        assert "…" not in text and max(len(x) for x in text.splitlines()) <= 80
        for cell in [*t.header, *(c for r in t.rows for c in r)]:
            assert cell in text, (table.id, cell)


def test_report_in_a_pipe_and_json(golden, tmp_path):
    _, runs = golden
    args = ["report", *map(str, runs[:4]), "--out", str(tmp_path / "r"), "--no-ci", "--no-figures"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "…" not in res.output
    assert (
        "| Group | Method | Episodes (F/E/H) | Full NE ↓ | Full SR ↑ | Full OSR ↑ | Full SPL ↑ |"
        in (res.output)
    )
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["files"]["html"].endswith("report.html") and out["tables"]
    row = out["tables"][0]["rows"][0]
    assert {"group", "method", "cells", "counts"} <= set(row) and "Full SR" in row["cells"]


def test_eval_and_convert_json(tmp_path):
    from pathlib import Path

    from tests.fixtures.scene_datasets import make_scene_dataset

    ds = make_scene_dataset(tmp_path / "ds", n_episodes=4)
    run = tmp_path / "run"
    base = ["eval", "--model", "expert", "--data", str(ds), "--split", "test_seen"]
    res = runner.invoke(app, [*base, "--out", str(run), "--json"])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["mode"] == "closed-loop" and s["complete"] and s["episodes"] == 2
    assert set(s["metrics"]) == {"Full", "Easy", "Hard"}
    assert s["metrics"]["Full"]["episodes"] == 2 and 0.0 <= s["metrics"]["Full"]["sr"] <= 100.0
    # Without --json, in a pipe: the summary as a markdown table, every metric column.
    res = runner.invoke(app, [*base, "--out", str(run), "--overwrite"])
    assert res.exit_code == 0, res.output
    assert "| subset | episodes | NE (m) | SR (%) | OSR (%) | SPL (%) | nDTW (%) |" in res.output
    logs = Path(__file__).parents[2] / "examples" / "logs" / "tum"
    res = runner.invoke(app, ["convert", str(logs), "--out", str(tmp_path / "c"), "--json"])
    assert res.exit_code == 0, res.output
    c = json.loads(res.stdout)
    assert c["episodes"] == 1 and c["failed"] == 0 and c["files"][0]["format"] == "tum"
    assert c["steps"] == c["files"][0]["steps"] > 0
