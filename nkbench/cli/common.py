"""Shared CLI plumbing: consoles, the domain-error boundary, and JSON output."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from nkbench.errors import NkbenchError

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

_state = {"debug": False}


def progress_console() -> Console:
    """Where progress bars go: the terminal, or stderr when stdout is a pipe or a file, so
    that what a script reads from stdout is the result alone."""
    return console if console.is_terminal else err_console


def set_debug(value: bool) -> None:
    _state["debug"] = value


def handle_errors(fn: F) -> F:
    """Map NkbenchError to one red line on stderr and exit code 1 (``--debug`` re-raises)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except NkbenchError as e:
            if _state["debug"]:
                raise
            err_console.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def print_json(obj: Any) -> None:
    """Write a JSON object to stdout (plain, machine-readable)."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()
