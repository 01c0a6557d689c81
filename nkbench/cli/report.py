"""`nkbench report RUN... --out DIR`: leaderboards, figures and report.json from eval runs."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table as RichTable

from nkbench.cli.common import console, err_console, handle_errors
from nkbench.errors import ReportError


def rich_table(table) -> RichTable:  # noqa: ANN001 - nkbench.report.Table
    from nkbench.report import display_rows

    header, rows = display_rows(table, subsets=("Full",))
    rt = RichTable(
        title=f"{table.title}  [dim]({table.protocol})[/]",
        caption="[dim]paper: published, measured in AirSim on TravelUAV (not ranked)[/]"
        if any(r.paper for r in table.rows)
        else None,
    )
    width = max([len(line[1][0]) for line in rows] + [6])
    for i, h in enumerate(header):
        # The method column keeps its width; numeric headers wrap on narrow terminals.
        rt.add_column(
            h, justify="left" if i < 2 else "right", min_width=min(width, 28) if i == 1 else None
        )
    prev = None
    for r, line in zip(table.rows, rows, strict=True):
        cells = [f"[bold green]{t}[/]" if b else t for t, b in line]
        if r.paper:
            cells[1] = f"{r.method} (paper)"
            cells = [f"[dim italic]{c}[/]" for c in cells]
        if r.group == prev:
            cells[0] = ""
        elif prev is not None:
            rt.add_section()
        prev = r.group
        rt.add_row(*cells)
    return rt


def register(app: typer.Typer) -> None:
    @app.command("report")
    @handle_errors
    def report(
        runs: list[Path] = typer.Argument(..., help="Run directories written by `nkbench eval`."),
        out: Path = typer.Option(..., "--out", "-o", help="Output directory for the report."),
        fmt: str = typer.Option(
            "md,csv,tex,html",
            "--format",
            help="Comma-separated formats: md, csv, tex, html (report.html: one self-contained "
            "page with sortable tables, findings.json when the folder has one, inline figures "
            "and provenance).",
        ),
        paper_rows: bool = typer.Option(
            False,
            "--paper-rows",
            help="Add the paper's published numbers (measured in AirSim on TravelUAV) as "
            "separate reference rows; they are never bolded or ranked.",
        ),
        allow_mixed: bool = typer.Option(
            False,
            "--allow-mixed",
            help="Allow one table to mix dataset fingerprints, sim versions or metric versions.",
        ),
        no_ci: bool = typer.Option(
            False, "--no-ci", help="Skip the bootstrap confidence intervals (faster)."
        ),
        md_ci: bool = typer.Option(
            False, "--md-ci", help="Show the 95% confidence intervals in the markdown too."
        ),
        seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap resampling."),
        no_figures: bool = typer.Option(False, "--no-figures", help="Skip the figures."),
    ) -> None:
        """Build leaderboards (paper tables 1-7 layout) from eval runs: markdown, tidy CSV,
        booktabs LaTeX, drift and trajectory figures, and report.json."""
        from nkbench.report import build_report

        formats = tuple(f.strip() for f in fmt.split(",") if f.strip())
        if not formats:
            raise ReportError("--format needs at least one of md, csv, tex, html")
        res = build_report(
            runs,
            out,
            formats=formats,
            paper_rows=paper_rows,
            allow_mixed=allow_mixed,
            ci=not no_ci,
            seed=seed,
            figures=not no_figures,
            md_ci=md_ci,
        )
        for t in res.tables:
            console.print(rich_table(t))
        for d in res.duplicates:
            err_console.print(f"[yellow]duplicate:[/] {d['dropped']} left out ({d['reason']})")
        for w in res.warnings:
            err_console.print(f"[yellow]warning:[/] {w}")
        for kind, p in res.files.items():
            console.print(f"{kind:>4}: {p}", soft_wrap=True)
        if res.figures:
            pngs = [p for p in res.figures if p.suffix == ".png"]
            console.print(
                f"figures: {len(pngs)} PNG (+ CSV) in {res.out / 'figures'}", soft_wrap=True
            )
