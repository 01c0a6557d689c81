"""Load eval runs and check them against the results spec (``data_specs/run*.json``).

A run directory holds ``run.json``, ``episodes.parquet`` and ``steps.parquet``. The report
reads the per-episode metrics as the eval engine wrote them and never recomputes them; traces
(``steps.parquet``) are read lazily, only for figures and exports. The checks of the files
against the spec are :mod:`nkbench.report.run_checks`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from nkbench.dataset.paths import folder_file
from nkbench.errors import ReportError, SpecError
from nkbench.model_card import ResolvedCard
from nkbench.report.run_checks import (
    check_metric_values,
    check_step_values,
    is_number,
    validate_episodes_table,
    validate_run_json,
)
from nkbench.spec import load_table_spec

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
            if key == "fraction" and not (is_number(v) and 0.0 < v <= 1.0):
                return f"settings.{alias} = {v!r:.60}, expected a number in (0, 1] or null"
            if key == "subset_seed" and (not isinstance(v, int) or isinstance(v, bool)):
                return f"settings.{alias} = {v!r:.60}, expected an int or null"
            if key == "init" and not isinstance(v, str):
                return f"settings.{alias} = {v!r:.60}, expected a path (string) or null"
    for knob in run.card.ablations:
        v = run.setting(knob.name)
        if v is not None and not (isinstance(v, str) or is_number(v)):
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
