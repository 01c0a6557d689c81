"""Fixtures of the report tests: the golden dataset and runs, written once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.report.factory import write_golden_runs


@pytest.fixture(scope="session")
def golden(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    """(dataset, runs) of the golden run set."""
    return write_golden_runs(tmp_path_factory.mktemp("golden"))


@pytest.fixture(scope="session")
def golden_report(golden, tmp_path_factory):
    """build_report over the golden runs with paper rows (shared by several tests)."""
    from nkbench.report import build_report

    _, runs = golden
    out = tmp_path_factory.mktemp("report")
    return build_report(runs, out, paper_rows=True, seed=0)
