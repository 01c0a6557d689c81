"""Load eval runs and check them against the results spec (``data_specs/run*.json``).

A run directory holds ``run.json``, ``episodes.parquet`` and ``steps.parquet``. The report
reads the per-episode metrics as the eval engine wrote them and never recomputes them; traces
(``steps.parquet``) are read lazily, only for figures and exports.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.arrow_damage import table_problem
from nkbench.dataset.paths import folder_file
from nkbench.errors import ReportError, SpecError
from nkbench.model_card import ResolvedCard
from nkbench.spec import RESULTS_SPEC_VERSION, check_spec_version, load_table_spec

# Training-protocol settings the report reads from run.json ``settings``, under the names
# other tools give them too. The model's own knobs (gain, memory, ...) come from its card.
_PROTOCOL_ALIASES: dict[str, tuple[str, ...]] = {
    "fraction": ("fraction", "data_fraction"),
    "subset_seed": ("subset_seed",),
    "init": ("init", "init_checkpoint", "pretrained_from"),
}


def run_card(meta: dict[str, Any]) -> ResolvedCard:
    """The model card a run recorded (``model.card``); older runs: the registry's card."""
    model = meta["model"]
    raw = model.get("card")
    if isinstance(raw, dict):
        return ResolvedCard.from_json(raw)
    # Only such a run loads the models (torch), for their registry's cards.
    from nkbench.models import registry_card

    inner = (model.get("config") or {}).get("inner")
    return registry_card(str(model["name"]), None if inner is None else str(inner))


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


def _number(v: Any) -> bool:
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
        if problem is None and not _number(point.get("step")):
            problem = f"selection.curve[{i}].step is not a number"
        if problem is not None:
            return problem
    chosen = sel.get("chosen")
    if chosen is not None and not _number(chosen.get("step")):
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


@dataclass
class Run:
    """One run directory: its run.json and its episodes table (pandas)."""

    path: Path
    meta: dict[str, Any]
    episodes: pd.DataFrame
    _steps: dict[tuple[str, ...], pd.DataFrame] = field(default_factory=dict, repr=False)

    # -- identity
    @property
    def model_name(self) -> str:
        return str(self.meta["model"]["name"])

    @property
    def card(self) -> ResolvedCard:
        """The model's card (see :mod:`nkbench.model_card`)."""
        if "_card" not in self.__dict__:
            self.__dict__["_card"] = run_card(self.meta)
        return self.__dict__["_card"]

    @property
    def method(self) -> str:
        """Row label: the model's label; a bare registry name reads as its card's row name."""
        model = self.meta["model"]
        label = model.get("label")
        if label and label != model["name"]:
            return str(label)
        name = self.card.row_name
        # The paper's "-FT" rows: fine-tuned on a data fraction from a full-data checkpoint.
        frac = self.setting("fraction")
        if frac is not None and float(frac) < 1.0 and self.setting("init"):
            name += "-FT"
        return name

    @property
    def split(self) -> str:
        return str(self.meta["split"])

    @property
    def level(self) -> str:
        return str(self.meta["level"])

    @property
    def mode(self) -> str:
        return str(self.meta["mode"])

    @property
    def protocol(self) -> str:
        """mode/localization/stop policy/assistant variant: runs of different protocols never
        share a table (runs written before the variant existed used ``paper``)."""
        m = self.meta
        return (
            f"{m['mode']}, {m['localization']}, stop={m['stop_policy']}, "
            f"assistant={m.get('assistant', 'paper')}"
        )

    @property
    def fingerprint(self) -> str:
        return str(self.meta["dataset"]["fingerprint"])

    @property
    def sim_version(self) -> str:
        return str(self.meta["sim"]["name"])

    @property
    def metrics_version(self) -> str:
        return str(self.meta["metrics_version"])

    def setting(self, key: str) -> Any:
        """A setting from ``settings``; a card knob falls back to ``model.config``; None when
        absent."""
        settings = self.meta.get("settings") or {}
        for alias in _PROTOCOL_ALIASES.get(key, (key,)):
            if settings.get(alias) is not None:
                return settings[alias]
        knob = next((a for a in self.card.ablations if a.name == key), None)
        if knob is not None:
            return knob.read(self.meta["model"].get("config") or {})
        return None

    def identity(self) -> str:
        """Everything that makes two runs the same experiment (shard and episode limit aside)."""
        m = self.meta
        # Shards and limits split one experiment; threads change its speed, not its results.
        settings = {
            k: v
            for k, v in (m.get("settings") or {}).items()
            if k not in ("shard", "episodes", "threads")
        }
        key = {
            "model": {k: m["model"].get(k) for k in ("name", "label", "config", "checkpoint_hash")},
            "dataset": m["dataset"]["fingerprint"],
            "split": m["split"],
            "level": m["level"],
            "mode": m["mode"],
            "localization": m["localization"],
            "stop_policy": m["stop_policy"],
            "seed": m["seed"],
            "sim": m["sim"].get("name"),
            "metrics": m["metrics_version"],
            "settings": settings,
        }
        return json.dumps(key, sort_keys=True, default=str)

    # -- traces
    def steps(self, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """steps.parquet as pandas, only ``columns`` when given (each set read once).

        Optional columns the run lacks are left out of the frame.
        """
        p, want = self._steps_columns(columns)
        if want not in self._steps:
            try:
                table = pq.read_table(p, columns=list(want))
            except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
                raise ReportError(f"{p}: unreadable ({e})") from None
            self._check_steps(table, p)
            self._steps[want] = table.to_pandas()
        return self._steps[want]

    def episode_steps(self, episode_index: int, columns: Sequence[str]) -> pa.Table:
        """One episode's rows of steps.parquet as an Arrow table, read each time (not kept).

        For the few episodes a figure draws: list columns (``flown``) as pandas are an
        object per point, so a cached frame of every run's traces would hold hundreds of MiB.
        Optional columns the run lacks are left out.
        """
        p, want = self._steps_columns(columns)
        try:
            table = pq.read_table(
                p, columns=list(want), filters=[("episode_index", "==", int(episode_index))]
            )
        except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
            raise ReportError(f"{p}: unreadable ({e})") from None
        self._check_steps(table, p)
        return table

    def _check_steps(self, table: pa.Table, p: Path) -> None:
        check_step_values(table, str(p))
        if "episode_index" in table.column_names and len(table):
            known = pa.array(self.episodes["episode_index"].to_numpy())
            stray = pc.filter(
                table.column("episode_index"),
                pc.invert(pc.is_in(table.column("episode_index"), value_set=known)),
            )
            if len(stray):
                raise SpecError(
                    f"{p}: column episode_index holds {stray[0].as_py()}, an episode "
                    "episodes.parquet does not have"
                )

    def _steps_columns(self, columns: Sequence[str] | None) -> tuple[Path, tuple[str, ...]]:
        """steps.parquet's path, checked against the spec, and which of ``columns`` it has."""
        p = folder_file(self.path, "steps.parquet", "run", ReportError)
        if not p.is_file():
            raise ReportError(f"{self.path}: steps.parquet is missing")
        try:
            names = pq.read_schema(p).names
        except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
            raise ReportError(f"{p}: unreadable ({e})") from None
        spec = load_table_spec("run_steps")
        missing = [c.name for c in spec.columns if c.required and c.name not in names]
        if missing:
            raise SpecError(f"{p}: missing required columns {missing}")
        return p, tuple(names if columns is None else [c for c in columns if c in names])

    def has_steps(self) -> bool:
        return (self.path / "steps.parquet").is_file()


def load_run(path: str | Path) -> Run:
    """Load and validate one run directory.

    Raises:
        ReportError: the directory is missing, not a run, or the run is incomplete.
        SpecError: run.json or episodes.parquet does not follow the results spec.
    """
    root = Path(path)
    if not root.is_dir():
        raise ReportError(f"{root}: no such run directory")
    meta_path = folder_file(root, "run.json", "run", ReportError)
    if not meta_path.is_file():
        raise ReportError(
            f"{root}: not a run directory (run.json is missing; is the run still going?)"
        )
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise SpecError(f"{meta_path}: unreadable JSON ({e})") from None
    validate_run_json(meta, str(meta_path))
    if not meta["complete"]:
        raise ReportError(
            f"{root}: incomplete run (complete=false in run.json); finish it with "
            "`nkbench eval ... --resume` before reporting"
        )
    ep_path = folder_file(root, "episodes.parquet", "run", ReportError)
    if not ep_path.is_file():
        raise ReportError(f"{root}: episodes.parquet is missing")
    try:
        table = pq.read_table(ep_path)
    except (OSError, pa.ArrowException, UnicodeDecodeError) as e:
        raise ReportError(f"{ep_path}: unreadable ({e})") from None
    validate_episodes_table(table, str(ep_path))
    check_metric_values(table, str(ep_path))
    if table.num_rows != int(meta["episodes"]):
        raise ReportError(
            f"{root}: incomplete run: episodes.parquet has {table.num_rows} rows, "
            f"run.json says {meta['episodes']}"
        )
    df = table.to_pandas()
    for col in ("split", "level", "mode"):
        vals = set(df[col].unique())
        if vals and vals != {meta[col]}:
            raise SpecError(
                f"{ep_path}: column {col} holds {sorted(vals)}, run.json says {meta[col]!r}"
            )
    if df["episode_index"].duplicated().any():
        raise SpecError(f"{ep_path}: episode_index is not unique")
    run = Run(path=root, meta=meta, episodes=df.sort_values("episode_index").reset_index(drop=True))
    try:
        run.card  # noqa: B018 - read now: tables sort and format by it
    except ValueError as e:
        raise SpecError(f"{meta_path}: model.card.{e}") from None
    problem = _settings_problem(run)
    if problem is not None:
        raise SpecError(f"{meta_path}: {problem}")
    return run


def _settings_problem(run: Run) -> str | None:
    """The first setting the report reads (the protocol's, the card's knobs) whose value
    has the wrong type: it labels rows and splits entries, so a list or object there would
    fail deep in a table builder."""
    settings = run.meta["settings"]
    for key, aliases in _PROTOCOL_ALIASES.items():
        for alias in aliases:
            v = settings.get(alias)
            if v is None:
                continue
            if key == "fraction" and not (_number(v) and 0.0 < v <= 1.0):
                return f"settings.{alias} = {v!r:.60}, expected a number in (0, 1] or null"
            if key == "subset_seed" and (not isinstance(v, int) or isinstance(v, bool)):
                return f"settings.{alias} = {v!r:.60}, expected an int or null"
            if key == "init" and not isinstance(v, str):
                return f"settings.{alias} = {v!r:.60}, expected a path (string) or null"
    for knob in run.card.ablations:
        v = run.setting(knob.name)
        if v is not None and not (isinstance(v, str) or _number(v)):
            return f"the {knob.name!r} setting = {v!r:.60}, expected a number or text"
    return None


def episode_counts(df: pd.DataFrame) -> dict[str, int]:
    """Episodes per subset (Full, Easy, Hard)."""
    return {
        "Full": int(len(df)),
        "Easy": int((df["difficulty"] == "easy").sum()),
        "Hard": int((df["difficulty"] == "hard").sum()),
    }


def subset_frame(df: pd.DataFrame, subset: str) -> pd.DataFrame:
    """Rows of one subset: Full = all, Easy / Hard by the dataset's difficulty."""
    if subset == "Full":
        return df
    return df[df["difficulty"] == subset.lower()]


def as_float_array(series: pd.Series) -> np.ndarray:
    """Float numpy array (None -> NaN)."""
    return pd.to_numeric(series, errors="coerce").to_numpy(dtype=np.float64)


def resolve_dataset(run: Run, override: str | Path | None = None, strict: bool = False) -> Any:
    """The run's dataset (``override`` or run.json's dataset.path, as given or relative to
    the run directory) when it exists and its fingerprint matches the run's.

    Returns None when it cannot be found (or raises ReportError when ``strict``).
    """
    from nkbench.dataset.validate import open_checked
    from nkbench.errors import NkbenchError

    raw = override if override is not None else run.meta["dataset"].get("path")
    cands: list[Path] = []
    if raw:
        cands.append(Path(raw))
        if not Path(raw).is_absolute():
            # A relative path was relative to where eval ran: try the run dir and its parents.
            cands += [base / raw for base in [run.path, *list(run.path.resolve().parents)[:3]]]
    for cand in cands:
        if (cand / "meta" / "info.json").is_file():
            try:
                ds = open_checked(cand)  # validated: figures and exports read only its files
            except NkbenchError as e:
                if strict:
                    raise ReportError(f"{cand}: dataset unreadable ({e})") from None
                return None
            if ds.fingerprint != run.fingerprint:
                if strict:
                    raise ReportError(
                        f"{cand}: dataset fingerprint {ds.fingerprint[:19]} differs from the "
                        f"run's {run.fingerprint[:19]} ({run.path})"
                    )
                return None
            return ds
    if strict:
        raise ReportError(
            f"{run.path}: dataset {str(raw)!r} not found; pass the dataset path explicitly"
        )
    return None
