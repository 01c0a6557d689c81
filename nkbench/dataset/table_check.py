"""Checks every dataset table gets: its schema and Arrow types against the spec, the spec
version in its key-value metadata, allowed values, NaN/inf and coordinate bounds (used by the
episodes and steps checks of :mod:`nkbench.dataset.validate`)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.dataset.validation_report import ValidationReport
from nkbench.errors import SpecError
from nkbench.spec import MAX_COORD_M, check_spec_version, load_table_spec, parse_arrow_type
from nkbench.spec.schema import METADATA_KEY

BOUNDED_UNITS = ("m", "m/s")  # columns bounded by MAX_COORD_M


def check_schema(
    file: str,
    schema: pa.Schema,
    table: str,
    sizes: dict[str, int],
    present: list[str],
    rep: ValidationReport,
) -> None:
    spec = load_table_spec(table)
    names = schema.names
    md = schema.metadata or {}
    if METADATA_KEY not in md:
        rep.add(file, "no nkbench.spec_version in the parquet key-value metadata")
    else:
        v = md[METADATA_KEY].decode()
        try:
            check_spec_version(v, file)
        except SpecError as e:
            rep.add(file, str(e).split(": ", 1)[-1])
    for col in spec.columns:
        if col.name not in names:
            if col.required:
                rep.add(file, f"required column {col.name!r} is missing")
            elif col.name in present:
                rep.add(file, f"column {col.name!r} is listed in info.json but missing")
            continue
        try:
            want = parse_arrow_type(col.type, sizes)
        except SpecError:
            continue
        got = schema.field(col.name).type
        if not got.equals(want):
            rep.add(file, f"column {col.name!r} has type {got}, the spec says {want}")
    known = {c.name for c in spec.columns}
    for n in names:
        if n not in known and n != "split":
            rep.add(file, f"column {n!r} is not in the spec")


def read_table(root: Path, rel: str, rep: ValidationReport) -> pa.Table | None:
    try:
        t = pq.read_table(root / rel, partitioning=None)
    except FileNotFoundError:
        rep.add(rel, "file is missing")
    except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
        rep.add(rel, f"unreadable parquet ({str(e).splitlines()[0]})")
    else:
        problem = table_problem(t)
        if problem is None:
            return t
        rep.add(rel, problem)
    return None


def _bad_finite_rows(col: pa.ChunkedArray | pa.Array) -> np.ndarray | None:
    """Row numbers of ``col`` holding NaN/inf (None: not a float or float-list column)."""
    typ = col.type
    if pa.types.is_fixed_size_list(typ):
        arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        valid = np.asarray(arr.is_valid())
        vals = arr.flatten().to_numpy(zero_copy_only=False).reshape(-1, typ.list_size)
        bad_rows = np.flatnonzero(~np.isfinite(vals).all(axis=1))
        # Map flattened rows of valid entries back to row numbers.
        return np.flatnonzero(valid)[bad_rows] if not valid.all() else bad_rows
    if pa.types.is_floating(typ):
        v = col.to_numpy(zero_copy_only=False)
        bad_rows = np.flatnonzero(~np.isfinite(v))
        if col.null_count:
            bad_rows = np.setdiff1d(bad_rows, np.flatnonzero(~np.asarray(col.is_valid())))
        return bad_rows
    return None


def _beyond_rows(col: pa.ChunkedArray | pa.Array, limit: float) -> np.ndarray:
    """Row numbers of ``col`` (float or fixed-size float lists) with a finite value beyond
    ``limit`` in magnitude."""
    typ = col.type
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_fixed_size_list(typ):
        valid = np.asarray(arr.is_valid())
        vals = arr.flatten().to_numpy(zero_copy_only=False).reshape(-1, typ.list_size)
        rows = np.flatnonzero((np.abs(np.nan_to_num(vals)) > limit).any(axis=1))
        return np.flatnonzero(valid)[rows] if not valid.all() else rows
    v = arr.to_numpy(zero_copy_only=False).astype(float)
    return np.flatnonzero(np.abs(np.nan_to_num(v)) > limit)


def limits(spec_name: str) -> dict[str, float]:
    """The magnitude bound of each column in metres (or m/s) of a table spec."""
    return {
        c.name: MAX_COORD_M for c in load_table_spec(spec_name).columns if c.unit in BOUNDED_UNITS
    }


class FiniteCheck:
    """NaN/inf counts and first rows of float columns, and of values beyond their bound
    (``limits``: columns in metres), fed a table in row batches."""

    def __init__(self, columns: list[str], limits: dict[str, float] | None = None) -> None:
        self.columns = columns
        self.limits = {c: v for c, v in (limits or {}).items() if c in columns}
        self.count = {c: 0 for c in columns}
        self.first: dict[str, int] = {}
        self.beyond = {c: 0 for c in columns}
        self.first_beyond: dict[str, int] = {}

    def add(self, table: pa.Table | pa.RecordBatch, offset: int = 0) -> None:
        for name in self.columns:
            if name not in table.column_names:
                continue
            bad_rows = _bad_finite_rows(table.column(name))
            if bad_rows is None:
                continue
            if len(bad_rows):
                self.count[name] += len(bad_rows)
                self.first.setdefault(name, offset + int(bad_rows[0]))
            if name in self.limits:
                far = _beyond_rows(table.column(name), self.limits[name])
                if len(far):
                    self.beyond[name] += len(far)
                    self.first_beyond.setdefault(name, offset + int(far[0]))

    def report(self, file: str, rep: ValidationReport, what: str = "rows") -> None:
        for name in self.columns:
            if self.count[name]:
                rep.add(
                    file,
                    f"column {name!r} has NaN/inf in {self.count[name]} {what} "
                    f"(first at row {self.first[name]})",
                )
            if self.beyond[name]:
                rep.add(
                    file,
                    f"column {name!r} has values beyond {self.limits[name]:g} m in "
                    f"{self.beyond[name]} {what} (first at row {self.first_beyond[name]})",
                )


def finite_problems(
    file: str,
    table: pa.Table,
    columns: list[str],
    rep: ValidationReport,
    what: str = "rows",
    limits: dict[str, float] | None = None,
) -> None:
    check = FiniteCheck(columns, limits)
    check.add(table)
    check.report(file, rep, what)


class ValueCheck:
    """The spec's null, allowed-value and pattern rules of a table, fed in row batches."""

    def __init__(self, spec_name: str) -> None:
        self.spec = load_table_spec(spec_name)
        self.nulls = {c.name: 0 for c in self.spec.columns}
        self.values: dict[str, set] = {
            c.name: set()
            for c in self.spec.columns
            if c.allowed is not None or c.pattern is not None
        }

    def add(self, table: pa.Table | pa.RecordBatch) -> None:
        for col in self.spec.columns:
            if col.name not in table.column_names:
                continue
            c = table.column(col.name)
            self.nulls[col.name] += c.null_count
            if col.name in self.values:
                arr = c.combine_chunks() if isinstance(c, pa.ChunkedArray) else c
                self.values[col.name].update(v for v in pc.unique(arr).to_pylist() if v is not None)

    def report(self, file: str, columns: list[str], rep: ValidationReport) -> None:
        for col in self.spec.columns:
            if col.name not in columns:
                continue
            n = self.nulls[col.name]
            if n and not col.nullable and col.required:
                rep.add(file, f"column {col.name!r} has {n} nulls but is not nullable")
            if col.allowed is not None:
                bad = sorted(self.values[col.name] - set(col.allowed))
                if bad:
                    rep.add(
                        file, f"column {col.name!r} has values {bad} outside {list(col.allowed)}"
                    )
            if col.pattern is not None:
                vals = sorted(self.values[col.name], key=str)
                bad = [v for v in vals if not re.fullmatch(col.pattern, str(v))]
                if bad:
                    rep.add(
                        file, f"column {col.name!r} has values {bad[:3]} not matching {col.pattern}"
                    )


def check_values(file: str, table: pa.Table, spec_name: str, rep: ValidationReport) -> None:
    check = ValueCheck(spec_name)
    check.add(table)
    check.report(file, table.column_names, rep)
