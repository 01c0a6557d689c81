"""`nkbench list [sources|models|metrics]`: what the registries hold."""

from __future__ import annotations

import importlib
from enum import Enum

import typer
from rich.table import Table

from nkbench.cli.common import console, handle_errors


class What(str, Enum):
    sources = "sources"
    models = "models"
    metrics = "metrics"


# Where each registry lives (module, attribute); imported lazily so `list` stays fast.
REGISTRIES = {
    What.sources: ("nkbench.convert", "SOURCES"),
    What.models: ("nkbench.models", "MODELS"),
    What.metrics: ("nkbench.metrics", "METRICS"),
}


def registry_of(what: What):
    mod_name, attr = REGISTRIES[what]
    mod = importlib.import_module(mod_name)
    return getattr(mod, attr)


def register(app: typer.Typer) -> None:
    @app.command("list")
    @handle_errors
    def list_(
        what: list[What] = typer.Argument(
            None, help="Which registries to list: sources, models, metrics (default: all)."
        ),
    ) -> None:
        """List registered log sources, models and metrics."""
        for w in what or list(What):
            reg = registry_of(w)
            t = Table(title=w.value)
            t.add_column("name")
            if w is What.models:
                t.add_column("in tables")  # the card's row name and rank
                t.add_column("rank", justify="right")
            t.add_column("description")
            for name in reg.names():
                if w is What.models:
                    card = reg.get(name).card
                    shown = (card.paper_name or card.display_name).replace("{inner}", "<model>")
                    if card.privileged:
                        shown += " (privileged)"
                    t.add_row(name, shown, str(card.rank), reg.describe(name))
                else:
                    t.add_row(name, reg.describe(name))
            console.print(t)
