"""Damage inside a parquet file that reads without error.

A parquet reader checks the file's structure, not the bytes of its values: a string cell
flipped to invalid UTF-8 reads fine and only fails later, as a ``UnicodeDecodeError`` deep in
whatever turns it into Python (``to_pylist``), or, through pandas, as silently wrong text.
Every reader of a file a user hands nkbench (datasets, scenes, runs) runs Arrow's full
validation on what it read (UTF-8 of every string, list offsets in range) and refuses the
file in one line naming the column.
"""

from __future__ import annotations

import pyarrow as pa


def table_problem(table: pa.Table | pa.RecordBatch) -> str | None:
    """The first damaged column of ``table``, as a problem text, or None.

    The check is linear in the table's bytes and cheap next to decoding it (it reads no
    values of fixed-width columns; it scans strings once).
    """
    try:
        names = table.column_names  # decoded from the file's footer here, not on read
    except UnicodeDecodeError:
        return "a column name is not UTF-8 text (damaged footer)"
    for name, col in zip(names, table.columns, strict=True):
        try:
            col.validate(full=True)
        except pa.ArrowException as e:
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            # Arrow prefixes "In chunk 0: Invalid: ...": keep only what is wrong.
            detail = first.rsplit("Invalid: ", 1)[-1][:200]
            return f"column {name!r} is damaged ({detail})"
    return None
