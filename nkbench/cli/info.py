"""`nkbench info DIR`: a summary of a dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from nkbench.cli.common import console, handle_errors, print_json
from nkbench.cli.terminal import TextTable, print_table
from nkbench.dataset.summary import dataset_summary


def register(app: typer.Typer) -> None:
    @app.command("info")
    @handle_errors
    def info(
        path: Path = typer.Argument(..., help="Dataset directory (holding meta/info.json)."),
        json_out: bool = typer.Option(
            False, "--json", help="Print a machine-readable JSON object."
        ),
    ) -> None:
        """Summarise a dataset: spec version, fingerprint, splits with episode/step counts and
        easy/hard mix, views, step rule and source."""
        s = dataset_summary(path)
        if json_out:
            print_json(s)
            return
        console.print(f"[bold]{s['path']}[/]  spec {s['spec_version']}  {s['fingerprint']}")
        console.print(f"source: {s['source']}")
        console.print(f"step rule: {s['step_rule']}   lookahead: {s['lookahead']}")
        views = s.get("views")
        if views:
            console.print(f"views: {', '.join(views['names'])} x {views['feature_dim']} features")
        console.print(f"scenes: {s['scenes']}")
        print_table(
            TextTable(
                title="splits",
                header=["split", "episodes", "steps", "easy", "hard", "mean ref length (m)"],
                rows=[
                    [
                        name,
                        str(sp["episodes"]),
                        str(sp["steps"]),
                        str(sp["easy"]),
                        str(sp["hard"]),
                        f"{sp['mean_ref_path_length_m']:.1f}",
                    ]
                    for name, sp in s["splits"].items()
                ],
                right_from=1,
            ),
            console,
        )
