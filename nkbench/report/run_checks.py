"""Checks of an eval run's files against the results spec (``data_specs/run*.json``):
run.json's fields and types, the episodes table's schema, and the values no run can hold in
episodes.parquet and steps.parquet (used by :func:`nkbench.report.runs.load_run` and by
reproduce's findings)."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from nkbench.dataset.arrow_damage import table_problem
from nkbench.errors import SpecError
from nkbench.spec import RESULTS_SPEC_VERSION, check_spec_version, load_table_spec


def _is_int_type(t: pa.DataType) -> bool:
    return pa.types.is_integer(t)


def _type_ok(spec_type: str, actual: pa.DataType) -> bool:
    """Lenient type check: numeric families match, strings match strings, lists match lists."""
    if spec_type.startswith("float"):
        return (
            pa.types.is_floating(actual) or pa.types.is_integer(actual) or pa.types.is_null(actual)
        )
    if spec_type.startswith("int"):
        return _is_int_type(actual)
    if spec_type == "bool":
        return pa.types.is_boolean(actual) or pa.types.is_null(actual)
    if spec_type == "string":
        return (
            pa.types.is_string(actual)
            or pa.types.is_large_string(actual)
            or pa.types.is_null(actual)
        )
    if spec_type.startswith(("fixed_size_list", "list")):
        return (
            pa.types.is_list(actual)
            or pa.types.is_fixed_size_list(actual)
            or pa.types.is_large_list(actual)
        )
    return True


def validate_run_json(meta: Any, where: str) -> None:
    """Raise SpecError unless ``meta`` follows ``data_specs/run.json``."""
    if not isinstance(meta, dict):
        raise SpecError(f"{where}: not a JSON object")
    raw = _run_spec()
    missing = [f["name"] for f in raw["fields"] if f.get("required") and f["name"] not in meta]
    if missing:
        raise SpecError(f"{where}: missing required fields {missing}")
    check_spec_version(
        meta["results_spec_version"], where, ours=RESULTS_SPEC_VERSION, key="results_spec_version"
    )
    for f in raw["fields"]:
        allowed = f.get("allowed")
        if allowed and meta.get(f["name"]) not in allowed:
            raise SpecError(
                f"{where}: {f['name']} = {meta.get(f['name'])!r}, expected one of {allowed}"
            )
    types = {"string": str, "object": dict, "int": int, "bool": bool, "null": type(None)}
    for f in raw["fields"]:
        if f["name"] not in meta or not f.get("type"):
            continue
        want = tuple(types[t] for t in str(f["type"]).split("|") if t in types)
        val = meta[f["name"]]
        if want and (not isinstance(val, want) or (isinstance(val, bool) and bool not in want)):
            raise SpecError(f"{where}: {f['name']} = {val!r:.60}, expected {f['type']}")
    for obj, key, want in (
        ("model", "name", (str,)),
        ("dataset", "fingerprint", (str,)),
        ("sim", "name", (str, type(None))),
    ):
        if not isinstance(meta[obj], dict) or key not in meta[obj]:
            raise SpecError(f"{where}: {obj} must be an object with [{key!r}]")
        if not isinstance(meta[obj][key], want):
            raise SpecError(f"{where}: {obj}.{key} = {meta[obj][key]!r:.60} is not a string")
    problem = _model_problem(meta["model"])
    if problem is not None:
        raise SpecError(f"{where}: model.{problem}")
    if not isinstance(meta["settings"], dict):
        raise SpecError(f"{where}: settings must be an object")
    for name, typ in (("episodes", int), ("seed", int), ("complete", bool)):
        # bool is an int in Python: an int field must not hold true/false.
        val = meta[name]
        if not isinstance(val, typ) or (typ is int and isinstance(val, bool)):
            raise SpecError(f"{where}: {name} = {val!r}, expected {typ.__name__}")
    shard = meta.get("shard")
    if shard is not None and not _is_shard(shard):
        raise SpecError(f"{where}: shard = {shard!r:.60}, expected null or 'I/N' with 0 <= I < N")


_MAX_CURVE = 100_000  # selection points of one checkpoint


def is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _record_problem(rec: Any, name: str, text: tuple[str, ...] = ()) -> str | None:
    """Why ``rec`` is not null or an object of numbers or nulls (texts for ``text`` keys)."""
    if rec is None:
        return None
    if not isinstance(rec, dict):
        return f"{name} is not an object"
    for k, v in rec.items():
        # NaN is a value a validation can give (the tables show it as "-").
        ok = (
            isinstance(v, str)
            if k in text
            else v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
        )
        if not ok:
            return f"{name}.{k} = {v!r:.60} is not {'a text' if k in text else 'a number'}"
    return None


def _model_problem(model: dict[str, Any]) -> str | None:
    """Why run.json's ``model`` record cannot be read by the report (None: it can): the
    fields the tables and the selection section read, each of its type."""
    for key in ("label", "checkpoint", "checkpoint_hash"):
        if model.get(key) is not None and not isinstance(model[key], str):
            return f"{key} = {model[key]!r:.60} is not a text"
    if model.get("config") is not None and not isinstance(model["config"], dict):
        return "config is not an object"
    sel = model.get("selection")
    if sel is None:
        return None
    if not isinstance(sel, dict):
        return "selection is not an object"
    if not isinstance(sel.get("enabled", False), bool):
        return "selection.enabled is not true or false"
    if not sel.get("enabled"):
        return None
    rule = sel.get("rule")
    if rule is not None and not (
        isinstance(rule, dict)
        and all(v is None or isinstance(v, (str, int, float)) for v in rule.values())
    ):
        return "selection.rule is not an object of values"
    for key, text in (("budget", ()), ("chosen", ()), ("stopped", ("reason",))):
        problem = _record_problem(sel.get(key), f"selection.{key}", text)
        if problem is not None:
            return problem
    curve = sel.get("curve") or []
    if not isinstance(curve, list) or len(curve) > _MAX_CURVE:
        return f"selection.curve is not a list of at most {_MAX_CURVE} points"
    for i, point in enumerate(curve):
        problem = _record_problem(point, f"selection.curve[{i}]")
        if problem is None and not is_number(point.get("step")):
            problem = f"selection.curve[{i}].step is not a number"
        if problem is not None:
            return problem
    chosen = sel.get("chosen")
    if chosen is not None and not is_number(chosen.get("step")):
        return "selection.chosen.step is not a number"
    return None


def _is_shard(value: Any) -> bool:
    if not isinstance(value, str) or value.count("/") != 1:
        return False
    try:
        i, n = (int(x) for x in value.split("/"))  # as EvalConfig.shard_parts reads it
    except ValueError:
        return False
    return 0 <= i < n


def _run_spec() -> dict[str, Any]:
    from nkbench.spec.schema import spec_dir

    return json.loads((spec_dir() / "run.json").read_text())


def _refuse_damage(table: pa.Table, where: str) -> None:
    problem = table_problem(table)
    if problem is not None:
        raise SpecError(f"{where}: {problem}")


def validate_episodes_table(table: pa.Table, where: str) -> None:
    """Raise SpecError unless an episodes.parquet table follows ``run_episodes``."""
    _refuse_damage(table, where)
    spec = load_table_spec("run_episodes")
    names = set(table.column_names)
    missing = [c.name for c in spec.columns if c.required and c.name not in names]
    if missing:
        raise SpecError(f"{where}: missing required columns {missing}")
    for c in spec.columns:
        if c.name not in names:
            continue
        col = table.column(c.name)
        if not _type_ok(c.type, col.type):
            raise SpecError(f"{where}: column {c.name} has type {col.type}, spec says {c.type}")
        if not c.nullable and col.null_count:
            raise SpecError(f"{where}: column {c.name} has {col.null_count} nulls (not nullable)")
        if c.allowed:
            bad = set(v for v in col.to_pylist() if v is not None) - set(c.allowed)
            if bad:
                raise SpecError(
                    f"{where}: column {c.name} has values {sorted(bad)} not in {list(c.allowed)}"
                )


# No value a run holds comes near this (a million million metres, steps or units of a
# diagnostic): a larger one is a damaged file, and below it the report's sums, squares and
# bootstrap means over any number of episodes stay finite (1.7e308 twice overflows).
MAX_RUN_VALUE = 1e12
# The values a metric's unit allows (catalog units); anything else is impossible. Columns
# without one of these units (diagnostics) are bounded in magnitude only.
_UNIT_RANGES = {
    "fraction": (0.0, 1.0),
    "m": (0.0, MAX_RUN_VALUE),
    "steps": (0.0, MAX_RUN_VALUE),
}
_ANY_RANGE = (-MAX_RUN_VALUE, MAX_RUN_VALUE)


def check_metric_values(table: pa.Table, where: str) -> None:
    """Refuse values no run can hold: NaN or infinity stored as a value (missing cells are
    nulls), a fraction outside [0, 1], a negative distance or count, any value beyond
    ``MAX_RUN_VALUE`` in magnitude. One SpecError line."""
    from nkbench.metrics.catalog import METRICS

    units = {n: METRICS.get(n).unit for n in METRICS.names()}
    spec = load_table_spec("run_episodes")
    for c in spec.columns:
        unit = units.get(c.name, c.unit)
        if c.name not in table.column_names:
            continue
        col = table.column(c.name)
        numeric = pa.types.is_floating(col.type) or pa.types.is_integer(col.type)
        if not numeric or col.null_count == len(col):
            continue
        lo, hi = _UNIT_RANGES.get(unit, _ANY_RANGE)
        vals = col.to_numpy(zero_copy_only=False).astype(float)
        valid = ~np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
        if pa.types.is_floating(col.type):
            nan = np.asarray(pc.is_nan(col).fill_null(False).to_numpy(zero_copy_only=False))
            if nan.any():
                raise SpecError(f"{where}: column {c.name} holds NaN (missing values are nulls)")
        v = vals[valid]
        bad = ~np.isfinite(v) | (v < lo) | (v > hi)
        if bad.any():
            raise SpecError(
                f"{where}: column {c.name} holds {float(v[bad][0])!r}, impossible "
                f"({'unit ' + unit + ', ' if unit in _UNIT_RANGES else ''}"
                f"allowed [{lo:g}, {hi:g}])"
            )


# steps.parquet columns whose values the report's figures and exports compute with (the
# paths, headings and errors): besides finite, bounded like the episode metrics.
_BOUNDED_STEP_COLUMNS = ("position", "est_position", "flown", "ref_error", "waypoint_error")
_ANGLE_STEP_COLUMNS = ("yaw", "flown_yaw")


def _float_values(col: pa.ChunkedArray) -> np.ndarray | None:
    """The non-null float values of a float, fixed-size-list or list column (flattened),
    None for any other type."""
    arr = col.combine_chunks()
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()  # drops the values under null list entries
    if not pa.types.is_floating(arr.type):
        return None
    return arr.drop_null().to_numpy(zero_copy_only=False).astype(np.float64)


def check_step_values(table: pa.Table, where: str) -> None:
    """Refuse a steps.parquet no run writes: NaN or infinity stored as a value (eval writes
    nulls), a path point, heading or error beyond ``MAX_RUN_VALUE``, a negative step. One
    SpecError line (the run checks the episode indices against its episodes table)."""
    _refuse_damage(table, where)
    for name in table.column_names:
        v = _float_values(table.column(name))
        if v is None or not len(v):
            continue
        with np.errstate(invalid="ignore"):
            bounded = name in _BOUNDED_STEP_COLUMNS or name in _ANGLE_STEP_COLUMNS
            bad = ~np.isfinite(v) | (bounded & (np.abs(v) > MAX_RUN_VALUE))
        if bad.any():
            raise SpecError(
                f"{where}: column {name} holds {float(v[bad][0])!r}, impossible "
                f"(finite values{f' within +-{MAX_RUN_VALUE:g}' if bounded else ''}; "
                "missing values are nulls)"
            )
    if "step" in table.column_names and len(table):
        low = pc.min(table.column("step")).as_py()
        if low is not None and low < 0:
            raise SpecError(f"{where}: column step holds {low}, impossible (>= 0)")
