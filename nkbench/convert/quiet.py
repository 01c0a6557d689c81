"""Silence third-party readers: their prints, warnings and log records become nkbench's own.

pyulog prints its own lines on damaged logs and mcap raises Python warnings; a user should
see only nkbench's summary, so readers run inside :func:`captured` and what it caught is
summarised in the reader's warning or error text.
"""

from __future__ import annotations

import contextlib
import io
import logging
import sys
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field


@dataclass
class Captured:
    """What a third-party library said while it ran (prints, warnings, log records)."""

    lines: list[str] = field(default_factory=list)

    def summary(self, library: str, limit: int = 2) -> str:
        """'pyulog said: first line; second line (+3 more)' or '' when it said nothing."""
        if not self.lines:
            return ""
        uniq = list(dict.fromkeys(s.strip() for s in self.lines if s.strip()))
        if not uniq:
            return ""
        head = "; ".join(s[:120] for s in uniq[:limit])
        more = f" (+{len(uniq) - limit} more)" if len(uniq) > limit else ""
        return f"{library} said: {head}{more}"


class _ListHandler(logging.Handler):
    def __init__(self, sink: list[str]) -> None:
        super().__init__(logging.DEBUG)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(Exception):
            self.sink.append(record.getMessage())


class _ThreadRouter(io.TextIOBase):
    """A stream that keeps one thread's writes and passes every other thread's through.

    A progress bar refreshing from its own thread must still reach the terminal while a
    reader's prints are caught.
    """

    def __init__(self, original, sink: io.StringIO) -> None:
        self.original = original
        self.sink = sink
        self.owner = threading.get_ident()

    def write(self, s: str) -> int:
        if threading.get_ident() == self.owner:
            return self.sink.write(s)
        return self.original.write(s)

    def flush(self) -> None:
        if threading.get_ident() != self.owner:
            self.original.flush()

    def isatty(self) -> bool:
        return bool(getattr(self.original, "isatty", lambda: False)())

    @property
    def encoding(self):  # type: ignore[override]
        return getattr(self.original, "encoding", "utf-8")


@contextlib.contextmanager
def captured(*loggers: str) -> Iterator[Captured]:
    """Run a block with stdout, stderr, warnings and the named loggers captured.

    Only the calling thread's output is caught; warnings are recorded under the default
    filters (what a user would otherwise see).
    """
    cap = Captured()
    out, err = io.StringIO(), io.StringIO()
    handler = _ListHandler(cap.lines)
    saved = []
    for name in loggers:
        lg = logging.getLogger(name)
        saved.append((lg, lg.propagate, list(lg.handlers)))
        lg.handlers = [handler]
        lg.propagate = False
    try:
        with (
            warnings.catch_warnings(record=True) as caught,
            contextlib.redirect_stdout(_ThreadRouter(sys.stdout, out)),
            contextlib.redirect_stderr(_ThreadRouter(sys.stderr, err)),
        ):
            try:
                yield cap
            finally:
                cap.lines.extend(str(w.message) for w in caught)
    finally:
        for lg, prop, handlers in saved:
            lg.handlers = handlers
            lg.propagate = prop
        cap.lines[:0] = out.getvalue().splitlines() + err.getvalue().splitlines()
