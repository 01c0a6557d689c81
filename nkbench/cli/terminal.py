"""Tables on the terminal that never lose a column.

``print_table`` renders a :class:`TextTable` three ways:

- stdout is not a terminal (a pipe, a file, a CI log): plain GitHub markdown, every cell in
  full, no line wrapping, so ``nkbench report ... | tee`` or ``> out.md`` keeps everything;
- a terminal wide enough: one rich table;
- a narrow terminal: the table is cut into column groups that each fit the width, every group
  repeating the key columns (group, method), so nothing is elided; when even one value column
  next to the keys does not fit, each row prints as a block of ``header: value`` lines.

Rich's own tables shrink columns and end cells with "…" when they run out of width; that is
what this module exists to avoid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from rich.cells import cell_len
from rich.console import Console
from rich.table import Table
from rich.text import Text

WRAP_WIDTHS = (40, 32, 24, 16)  # widths tried for free-text columns, widest first


@dataclass
class TextTable:
    """A table of plain-text cells.

    Attributes:
        title: Printed above the table.
        header: Column names.
        rows: Cell texts, one list per row.
        bold: Cells to emphasise (the best value of a group), same shape as ``rows``.
        dim: Rows to print dimmed (reference rows), one flag per row.
        key_columns: Leading columns repeated in every column group on a narrow terminal.
        right_from: Columns from this index on are right-aligned (numbers).
        sections: Row indices before which a separator line goes (a new group).
        caption: Printed below the table.
        wrap: Columns of free text (notes, errors) that may wrap onto several lines, at most
            40 characters wide (narrower on a narrow terminal), every character kept.
    """

    title: str
    header: list[str]
    rows: list[list[str]]
    bold: list[list[bool]] | None = None
    dim: list[bool] | None = None
    key_columns: int = 1
    right_from: int | None = None
    sections: list[int] = field(default_factory=list)
    caption: str | None = None
    wrap: tuple[int, ...] = ()

    def is_bold(self, i: int, j: int) -> bool:
        return bool(self.bold and self.bold[i][j])

    def is_dim(self, i: int) -> bool:
        return bool(self.dim and self.dim[i])


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_lines(t: TextTable) -> list[str]:
    """The table as GitHub markdown lines (bold as ``**x**``, reference rows in italics)."""
    out = [f"**{_md_escape(t.title)}**", ""] if t.title else []
    right = len(t.header) if t.right_from is None else t.right_from
    out.append("| " + " | ".join(_md_escape(h) for h in t.header) + " |")
    out.append("|" + "|".join("---:" if j >= right else "---" for j in range(len(t.header))) + "|")
    for i, row in enumerate(t.rows):
        cells = []
        for j, c in enumerate(row):
            c = _md_escape(c)
            if c and t.is_bold(i, j):
                c = f"**{c}**"
            elif c and t.is_dim(i):
                c = f"*{c}*"
            cells.append(c)
        out.append("| " + " | ".join(cells) + " |")
    if t.caption:
        out += ["", f"*{_md_escape(t.caption)}*"]
    return out


def _rich(t: TextTable, cols: Sequence[int], title: str, wrap_width: int = WRAP_WIDTHS[0]) -> Table:
    right = len(t.header) if t.right_from is None else t.right_from
    rt = Table(title=title, caption=t.caption, title_justify="left")
    for j in cols:
        justify = "right" if j >= right and j not in t.wrap else "left"
        if j in t.wrap:
            rt.add_column(t.header[j], justify=justify, overflow="fold", max_width=wrap_width)
        else:
            # A fixed column: its width is its longest cell (so the minimum is the maximum).
            w = max([cell_len(t.header[j])] + [cell_len(r[j]) for r in t.rows])
            rt.add_column(t.header[j], justify=justify, no_wrap=True, min_width=w)
    for i, row in enumerate(t.rows):
        if i in t.sections and i > 0:
            rt.add_section()
        cells = []
        for j in cols:
            style = "bold green" if t.is_bold(i, j) else ("dim italic" if t.is_dim(i) else "")
            cells.append(Text(row[j], style=style))
        rt.add_row(*cells)
    return rt


def _fit(console: Console, t: TextTable, cols: list[int]) -> int | None:
    """The widest free-text column width at which ``cols`` fit the console, or None."""
    widths = WRAP_WIDTHS if any(j in t.wrap for j in cols) else WRAP_WIDTHS[:1]
    for w in widths:
        # Measured unconstrained (a measurement at the console's width is capped at it);
        # fixed columns have minimum == maximum, free-text ones at most w.
        m = console.measure(_rich(t, cols, t.title, w), options=console.options.update_width(10**5))
        if m.maximum <= console.width:
            return w
    return None


def column_groups(t: TextTable, console: Console) -> list[tuple[list[int], int]] | None:
    """Column index groups, each with its free-text width, that each fit ``console.width``
    (keys first in every group). None when the keys and one more column do not fit."""
    keys = list(range(min(t.key_columns, len(t.header))))
    rest = list(range(len(keys), len(t.header)))
    if (w := _fit(console, t, keys + rest)) is not None:
        return [(keys + rest, w)]
    groups: list[tuple[list[int], int]] = []
    cur: list[int] = []
    cur_w = 0
    for j in rest:
        if (w := _fit(console, t, keys + cur + [j])) is not None:
            cur, cur_w = cur + [j], w
            continue
        if not cur:
            return None
        groups.append((keys + cur, cur_w))
        cur = [j]
        if (cur_w := _fit(console, t, keys + cur) or 0) == 0:
            return None
    if cur:
        groups.append((keys + cur, cur_w))
    return _balanced(t, console, keys, rest, len(groups)) or groups


def _balanced(
    t: TextTable, console: Console, keys: list[int], rest: list[int], n: int
) -> list[tuple[list[int], int]] | None:
    """``rest`` in ``n`` groups of near-equal size, when each still fits (else None)."""
    size, extra = divmod(len(rest), n)
    out, start = [], 0
    for g in range(n):
        end = start + size + (1 if g < extra else 0)
        cols = keys + rest[start:end]
        if (w := _fit(console, t, cols)) is None:
            return None
        out.append((cols, w))
        start = end
    return out


def _records(t: TextTable, console: Console) -> None:
    """The compact layout: one block of ``header: value`` lines per row."""
    if t.title:
        console.print(Text(t.title, style="bold"), soft_wrap=False)
    width = max(len(h) for h in t.header)
    for i, row in enumerate(t.rows):
        console.print()
        for j, (h, c) in enumerate(zip(t.header, row, strict=True)):
            style = "bold green" if t.is_bold(i, j) else ("dim" if t.is_dim(i) else "")
            line = Text(f"{h:>{width}}: ", style="dim")
            line.append(c, style=style)
            console.print(line)  # wraps at the width: every character stays
    if t.caption:
        console.print(Text(t.caption, style="dim"))


def print_table(t: TextTable, console: Console) -> None:
    """Print ``t`` on ``console`` without losing a column (see the module docstring)."""
    if not console.is_terminal:
        for line in markdown_lines(t):
            console.print(line, soft_wrap=True, markup=False, highlight=False, emoji=False)
        console.print()
        return
    groups = column_groups(t, console)
    if groups is None:
        _records(t, console)
        return
    n = len(t.header)
    for g, w in groups:
        title = t.title
        if len(groups) > 1:
            shown = [j for j in g if j >= t.key_columns]
            title += f"  (columns {shown[0] + 1}-{shown[-1] + 1} of {n})"
        console.print(_rich(t, g, title, w))
