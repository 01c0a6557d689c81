"""CLI wiring of `nkbench report` and `nkbench export`."""

from __future__ import annotations

from typer.testing import CliRunner

from nkbench.cli.app import app

runner = CliRunner()


def test_help_texts():
    for cmd in ("report", "export"):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0 and "--out" in res.output and "--format" in res.output


def test_report_and_export_commands(golden, tmp_path):
    _, runs = golden
    res = runner.invoke(
        app,
        [
            "report",
            str(runs[2]),
            str(runs[3]),
            "--out",
            str(tmp_path / "r"),
            "--format",
            "md,csv",
            "--paper-rows",
            "--no-ci",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "NeuroKalman" in res.output and "leaderboard.md" in res.output
    assert (tmp_path / "r" / "leaderboard.csv").is_file()
    assert not (tmp_path / "r" / "leaderboard.tex").exists()
    res = runner.invoke(
        app, ["export", str(runs[2]), "--format", "traveluav", "--out", str(tmp_path / "tu")]
    )
    assert res.exit_code == 0, res.output
    assert "--analysis_list test_seen" in res.output


def test_errors_are_one_line_and_exit_1(tmp_path):
    res = runner.invoke(app, ["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r")])
    assert res.exit_code == 1 and "no such run directory" in res.output
    assert "Traceback" not in res.output
