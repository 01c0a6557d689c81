"""`nkbench eval`: replay a model on a dataset split and write a run directory."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from nkbench.cli.common import console, handle_errors


def register(app: typer.Typer) -> None:
    @app.command("eval")
    @handle_errors
    def eval_cmd(
        model: str = typer.Option(..., "--model", help="Model name (see `nkbench list models`)."),
        data: Path = typer.Option(..., "--data", help="Dataset directory."),
        split: str = typer.Option(..., "--split", help="Split to evaluate (e.g. test_seen)."),
        out: Path = typer.Option(..., "--out", help="Run directory to write."),
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Checkpoint directory (default: the model untrained)."
        ),
        level: str = typer.Option("L1", "--level", help="Assistant level: L1, L2 or L3."),
        mode: str = typer.Option(
            "closed-loop",
            "--mode",
            help="closed-loop (the model drives the sim) or teacher-forced.",
        ),
        localization: str = typer.Option(
            "gps", "--localization", help="Position the model sees: gps or odometry."
        ),
        stop: str = typer.Option(
            "detector",
            "--stop",
            help="Who stops: detector (TravelUAV's protocol: the target seen within 18 m in the "
            "front or down view; default) or model (the model's stop head).",
        ),
        assistant: str = typer.Option(
            "paper",
            "--assistant",
            help="Assistant variant: paper (L2/L3 help only on triggered steps) or "
            "traveluav-code (TravelUAV's forced-help rule: >= 9 of 10 steps get a hint).",
        ),
        seed: int = typer.Option(0, "--seed", help="Run seed (sim noise, random models)."),
        episodes: int | None = typer.Option(
            None, "--episodes", help="Evaluate only the first N episodes of the split."
        ),
        shard: str | None = typer.Option(
            None, "--shard", help="I/N: evaluate the I-th of N deterministic parts."
        ),
        resume: bool = typer.Option(False, "--resume", help="Finish an interrupted run in --out."),
        overwrite: bool = typer.Option(False, "--overwrite", help="Replace a run in --out."),
        observations: str = typer.Option(
            "render",
            "--observations",
            help="render (scene renderer at sim poses) or log-replay (nearest recorded frame).",
        ),
        chunk_size: int = typer.Option(
            2048, "--chunk-size", help="Episodes stepped as one batch and committed together."
        ),
        use_step: bool = typer.Option(
            False, "--use-step", help="Teacher-forced through model.step, not forward_sequence."
        ),
        device: str = typer.Option("cpu", "--device", help="Torch device of the model."),
        threads: int = typer.Option(1, "--threads", help="Torch CPU threads (0: torch's default)."),
    ) -> None:
        """Evaluate a model teacher-forced or closed-loop; writes run.json, episodes.parquet
        and steps.parquet."""
        import pyarrow.parquet as pq

        from nkbench.eval import EvalConfig, evaluate

        cfg = EvalConfig(
            model=model,
            data=data,
            split=split,
            out=out,
            level=level,
            mode=mode,
            checkpoint=checkpoint,
            localization=localization,
            stop=stop,
            assistant=assistant,
            seed=seed,
            episodes=episodes,
            shard=shard,
            resume=resume,
            overwrite=overwrite,
            observations=observations,
            chunk_size=chunk_size,
            device=device,
        )
        start = time.perf_counter()
        with Progress(
            TextColumn("[bold]eval[/] {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("episodes"),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        ) as bar:
            task = bar.add_task(f"{model} {split} {level} {mode}", total=None, rate="")

            def progress(done: int, total: int, env_steps: int) -> None:
                dt = max(time.perf_counter() - start, 1e-9)
                bar.update(
                    task,
                    completed=done,
                    total=total,
                    rate=f"{env_steps:,} steps ({env_steps / dt:,.0f} steps/s)",
                )

            run_dir = evaluate(cfg, progress=progress)
        eps = pq.read_table(run_dir / "episodes.parquet").to_pandas()
        if mode == "closed-loop":
            summary = ", ".join(
                f"{k.upper()} {100 * eps[k].mean():.1f}" for k in ("sr", "osr", "spl")
            )
            summary += f", NE {eps['ne'].mean():.1f} m"
        else:
            summary = f"ADE {eps['ade'].mean():.2f} m, FDE {eps['fde'].mean():.2f} m"
        console.print(f"[green]wrote[/] {run_dir} ({len(eps)} episodes; {summary})")
