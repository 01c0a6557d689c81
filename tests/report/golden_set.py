"""The golden outputs: which report files are pinned, and how they are produced."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from nkbench.report import build_report
from tests.report.factory import write_golden_runs

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
PINNED = ("leaderboard.md", "leaderboard.csv", "leaderboard.tex")


def produce(report_dir: Path) -> dict[str, str]:
    """Pinned file name -> text, from a report built over the golden runs."""
    out = {name: (report_dir / name).read_text() for name in PINNED}
    for p in sorted((report_dir / "figures").glob("drift_*.csv")):
        out[f"figures/{p.name}"] = p.read_text()
    pngs = sorted(p.name for p in (report_dir / "figures").glob("*.png"))
    out["figures/index.txt"] = "\n".join(pngs) + "\n"
    return out


def build_golden(work: Path) -> Path:
    """Write the golden runs under ``work`` and build their report; returns the report dir."""
    _, runs = write_golden_runs(work)
    res = build_report(runs, work / "report", paper_rows=True, seed=0)
    return res.out


def regenerate() -> list[str]:
    """Rewrite tests/report/golden/ from the current code; returns the files written."""
    with tempfile.TemporaryDirectory() as tmp:
        files = produce(build_golden(Path(tmp)))
    if GOLDEN_DIR.exists():
        shutil.rmtree(GOLDEN_DIR)
    for name, text in files.items():
        p = GOLDEN_DIR / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return sorted(files)
