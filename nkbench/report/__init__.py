"""Leaderboards from eval runs (paper tables 1-7), drift and trajectory figures, exporters.

The report reads the per-episode metrics the eval engine wrote (``data_specs/run*.json``) and
never recomputes them; figures and exporters read the per-step traces.
"""

from nkbench.report.build import FORMATS, ReportResult, build_report
from nkbench.report.export_traveluav import EXPORT_FORMATS, ExportResult, export_run
from nkbench.report.leaderboard import Table, display_rows
from nkbench.report.runs import Run, load_run

__all__ = [
    "EXPORT_FORMATS",
    "FORMATS",
    "ExportResult",
    "ReportResult",
    "Run",
    "Table",
    "build_report",
    "display_rows",
    "export_run",
    "load_run",
]
