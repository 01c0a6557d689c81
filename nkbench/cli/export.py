"""`nkbench export RUN --format traveluav --out DIR`: a run in another tool's result layout."""

from __future__ import annotations

from pathlib import Path

import typer

from nkbench.cli.common import console, err_console, flag, handle_errors


def register(app: typer.Typer) -> None:
    @app.command("export")
    @handle_errors
    def export(
        run: Path = typer.Argument(
            ..., help="Run directory written by `nkbench eval` (closed-loop)."
        ),
        out: Path = typer.Option(..., "--out", "-o", help="Output directory (must not exist)."),
        fmt: str = typer.Option(
            "traveluav",
            "--format",
            help="Layout to write: traveluav (TravelUAV's result folders and references).",
        ),
        dataset: Path | None = typer.Option(
            None, "--data", help="The run's dataset, when run.json's dataset.path does not resolve."
        ),
        overwrite: bool = flag("--overwrite", help="Replace an existing DIR."),
        oracle: str = typer.Option(
            "visited",
            "--oracle",
            help="Oracle success naming oracle_ folders: visited (the run's OSR) or commanded "
            "(TravelUAV's rule over commanded waypoints, the run's osr_commanded).",
        ),
    ) -> None:
        """Export a run so TravelUAV's analysis scripts compute its NE / SR / OSR / SPL."""
        from nkbench.report import export_run

        res = export_run(run, out, fmt, dataset=dataset, overwrite=overwrite, oracle=oracle)
        f = res.folders
        console.print(
            f"{res.episodes} episodes -> {res.analysis_dir}  "
            f"(success {f['success']}, oracle {f['oracle']}, other {f['other']})",
            soft_wrap=True,
        )
        console.print(
            f"score with TravelUAV's metric script: --root_dir {res.out} "
            f"--analysis_list {res.analysis_dir.name} --path_type_list full easy hard",
            soft_wrap=True,
        )
        for n in res.notes:
            err_console.print(f"[yellow]note:[/] {n}")
