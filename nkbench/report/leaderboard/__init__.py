"""Leaderboards in the paper's layout, one concern per module.

- :mod:`.entries`: runs merged into experiments (shards joined, duplicates set aside)
- :mod:`.table`: the table model (rows of aggregated cells, groups, the best values)
- :mod:`.paper_tables`: one builder per paper table (Tables 1-7)
- :mod:`.published`: the paper's published rows beside the measured ones
- :mod:`.render`: markdown, booktabs LaTeX, tidy CSV and JSON
- :mod:`.compat`: the guard against mixing runs whose settings differ
"""

from nkbench.report.leaderboard.compat import check_compatible, check_duplicates
from nkbench.report.leaderboard.entries import Entry, merge_runs
from nkbench.report.leaderboard.paper_tables import SPLIT_NAMES, build_tables
from nkbench.report.leaderboard.published import PAPER_LABEL, add_paper_rows, load_paper_tables
from nkbench.report.leaderboard.render import (
    display_rows,
    is_bold,
    render_csv,
    render_latex,
    render_markdown,
    table_json,
    tidy_rows,
)
from nkbench.report.leaderboard.table import Row, Table

__all__ = [
    "PAPER_LABEL",
    "SPLIT_NAMES",
    "Entry",
    "Row",
    "Table",
    "add_paper_rows",
    "build_tables",
    "check_compatible",
    "check_duplicates",
    "display_rows",
    "is_bold",
    "load_paper_tables",
    "merge_runs",
    "render_csv",
    "render_latex",
    "render_markdown",
    "table_json",
    "tidy_rows",
]
