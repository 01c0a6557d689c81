"""The ``nkbench`` command line: a thin typer layer over the library.

Each command lives in its own module ``nkbench/cli/<name>.py`` exposing ``register(app)``.
"""

from __future__ import annotations

import importlib

import typer

from nkbench import __version__
from nkbench.cli.common import set_debug

# Command modules in the order `--help` lists them; each defines register(app).
COMMAND_MODULES = (
    "synth",
    "convert",
    "inspect",
    "train",
    "eval",
    "report",
    "export",
    "demo",
    "reproduce",
    "info",
    "validate",
    "listing",
)

app = typer.Typer(
    name="nkbench",
    help=(
        "nkbench: continuous vision-language navigation for drones. Turn flight logs into "
        "parquet episode datasets, train NeuroKalman and baselines, replay them teacher-forced "
        "or closed-loop in a kinematic sim, and write leaderboards."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"nkbench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for domain errors."),
) -> None:
    set_debug(debug)


for _name in COMMAND_MODULES:
    importlib.import_module(f"nkbench.cli.{_name}").register(app)


def main() -> None:
    """Console-script entry point."""
    app()
