"""`nkbench convert SRC... --out DIR`: flight logs into a parquet episode dataset."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nkbench.cli.common import console, err_console, handle_errors, one_line
from nkbench.convert.sources import FORMATS

FORMAT_CHOICES = ("auto", *FORMATS)


def summary_table(result) -> Table:  # noqa: ANN001 - nkbench.convert.ConvertResult
    """One row per source: format, status, episodes, poses, steps, notes."""
    t = Table(title="convert", show_lines=False)
    for col, just in (
        ("source", "left"),
        ("format", "left"),
        ("status", "left"),
        ("episodes", "right"),
        ("poses", "right"),
        ("steps", "right"),
        ("notes", "left"),
    ):
        t.add_column(col, justify=just, overflow="fold")
    style = {"ok": "green", "failed": "bold red", "skipped": "dim"}
    for f in result.files:
        notes = f.error if f.status != "ok" else "; ".join(f.warnings)
        if f.status == "ok" and f.details.get("decoder"):
            notes = f"{f.details.get('topic')} [{f.details['decoder']}]" + (
                f"; {notes}" if notes else ""
            )
        t.add_row(
            escape(one_line(f.source)),
            f.format or "-",
            f"[{style[f.status]}]{f.status}[/]",
            str(f.episodes),
            str(f.poses),
            str(f.steps),
            escape(one_line(notes)),
        )
    return t


def register(app: typer.Typer) -> None:
    @app.command("convert")
    @handle_errors
    def convert(
        sources: list[str] = typer.Argument(
            ...,
            help="Log files, folders or glob patterns (MCAP, ULog, TUM, EuRoC, KITTI, "
            "TravelUAV episode folders).",
        ),
        out: Path = typer.Option(..., "--out", "-o", help="Dataset directory to create."),
        fmt: str = typer.Option(
            "auto",
            "--format",
            "-f",
            help="Source format; auto detects it from content (magic bytes, headers).",
        ),
        topic: str = typer.Option(
            None,
            "--topic",
            help="Pose topic in MCAP logs; TOPIC:CHILD picks a TFMessage "
            "child frame (e.g. /tf:base_link).",
        ),
        topic_map: Path = typer.Option(
            None,
            "--topic-map",
            help="JSON file naming pose/feature/instruction/image/marker "
            "topics (see examples/topic_map.json).",
        ),
        split: str = typer.Option("train", "--split", help="Split name for the episodes."),
        resample: str = typer.Option(
            "none",
            "--resample",
            help="Step rule: none (every pose), time:SECONDS or distance:METRES.",
        ),
        split_gap: float = typer.Option(
            None, "--split-gap", help="Start a new episode after a time gap of this many seconds."
        ),
        marker_topic: str = typer.Option(
            None, "--marker-topic", help="Start a new episode at each message of this topic."
        ),
        times: str = typer.Option(None, "--times", help="KITTI timestamps file."),
        keep_going: bool = typer.Option(
            False, "--keep-going", help="Convert the good files when some fail; list failures."
        ),
        salvage: bool = typer.Option(
            False,
            "--salvage",
            help="Recover the readable prefix of damaged MCAPs and drop "
            "NaN/inf poses (with warnings).",
        ),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
        images: str = typer.Option(
            "refs",
            "--images",
            help="Compressed image topics: refs (references into the source log), files (copy "
            "the bytes into the dataset's images/ folder) or none.",
        ),
        follow_symlinks: bool = typer.Option(
            False,
            "--follow-symlinks",
            help="Read files that symlinks inside a source folder lead out of it to (by "
            "default such links are skipped and listed).",
        ),
        no_fast: bool = typer.Option(
            False, "--no-fast", help="Decode every message with the generic decoders."
        ),
    ) -> None:
        """Convert flight logs into an nkbench episode dataset (parquet, spec v1)."""
        from nkbench.convert import convert_logs

        if fmt not in FORMAT_CHOICES:
            raise typer.BadParameter(
                f"choose one of {', '.join(FORMAT_CHOICES)}", param_hint="--format"
            )
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[label]}"),
            console=err_console,
            transient=True,
        ) as bar:
            task = bar.add_task("converting", total=None, label="")

            def progress(done: int, total: int, label: str) -> None:
                bar.update(task, completed=done, total=total, label=escape(one_line(label)))

            result = convert_logs(
                sources,
                out,
                format=fmt,
                topic=topic,
                topic_map=topic_map,
                split=split,
                resample=resample,
                keep_going=keep_going,
                salvage=salvage,
                overwrite=overwrite,
                progress=progress,
                split_gap_s=split_gap,
                marker_topic=marker_topic,
                times_file=times,
                fast=not no_fast,
                images=images,
                follow_symlinks=follow_symlinks,
            )
        console.print(summary_table(result))
        console.print(
            f"wrote [bold]{escape(one_line(str(result.out)))}[/]: {result.episodes} episodes, {result.steps} steps "
            f"(lookahead spacing {result.spacing_m:.4g} m)"
        )
        if result.failed:
            err_console.print(f"[bold red]{len(result.failed)} source(s) failed[/]")
            raise typer.Exit(1)
