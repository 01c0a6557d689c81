"""Shared CLI plumbing: consoles, the domain-error boundary, and JSON output."""

from __future__ import annotations

import errno
import functools
import json
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from nkbench.errors import NkbenchError

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

_state = {"debug": False}


def set_debug(value: bool) -> None:
    _state["debug"] = value


# Failures of the machine or filesystem, not of nkbench: one line naming the file, exit 1.
ENVIRONMENT_ERRNOS = {
    errno.ENOSPC,
    errno.EIO,
    errno.EDQUOT,
    errno.EROFS,
    errno.EACCES,
    errno.EPERM,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.EEXIST,
    errno.ENOENT,
    errno.EMFILE,
    errno.ENAMETOOLONG,
    errno.ELOOP,
    errno.EFBIG,
}


def one_line(text: str) -> str:
    """A message as one printable line (undecodable file-name bytes shown escaped)."""
    text = " ".join(str(text).split())
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def os_error_message(e: OSError) -> str:
    """'<file>: <reason>' for an OSError (ENOSPC, EIO, permissions, ...)."""
    reason = e.strerror or type(e).__name__
    if e.errno == errno.ENOSPC:
        reason = "no space left on device (nothing was left behind)"
    elif e.errno == errno.EIO:
        reason = "input/output error (nothing was left behind)"
    name = e.filename if e.filename is not None else ""
    return f"{name}: {reason}" if name else reason


def handle_errors(fn: F) -> F:
    """Map NkbenchError (and filesystem failures) to one red line on stderr and exit code 1.

    ``--debug`` re-raises instead.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except NkbenchError as e:
            if _state["debug"]:
                raise
            err_console.print(
                f"[bold red]error:[/] {escape(one_line(e))}", highlight=False, soft_wrap=True
            )
            raise typer.Exit(1) from None
        except OSError as e:
            if _state["debug"] or e.errno not in ENVIRONMENT_ERRNOS:
                raise
            err_console.print(
                f"[bold red]error:[/] {escape(one_line(os_error_message(e)))}",
                highlight=False,
                soft_wrap=True,
            )
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def print_json(obj: Any) -> None:
    """Write a JSON object to stdout (plain, machine-readable)."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()
