"""Leaderboard tables in the paper's layout (Tables 1-7) built from eval runs.

Runs are first merged into *entries* (one experiment; shards of one run merged, duplicates
set aside), entries are sorted into tables (main per split grouped by assistant level, unseen,
ablations, post-hoc KF, low-data, teacher-forced), and each row's cells are aggregated from the
episodes the eval engine wrote. Renderers turn tables into markdown, booktabs LaTeX and the
tidy CSV.
"""

from __future__ import annotations

import csv
import io
import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import pandas as pd

from nkbench.errors import ReportError
from nkbench.report.aggregate import (
    EXTRA_METRICS,
    MISSING,
    NAV_METRICS,
    SUBSETS,
    TF_METRICS,
    Cell,
    MetricDef,
    aggregate_values,
    mean_std_over_runs,
)
from nkbench.report.runs import (
    ABLATION_DEFAULTS,
    Run,
    as_float_array,
    episode_counts,
    postkf_inner,
    subset_frame,
)
from nkbench.sim.assistant_levels import LEVELS

PAPER_LABEL = "published, measured in AirSim on TravelUAV"
SPLIT_NAMES = {
    "test_seen": "Test-Seen",
    "test_unseen_object": "Unseen-Object",
    "test_unseen_map": "Unseen-Map",
}
CSV_COLUMNS = (
    "table",
    "split",
    "level",
    "method",
    "setting",
    "subset",
    "metric",
    "value",
    "ci_low",
    "ci_high",
    "n",
)


# --------------------------------------------------------------------------- entries
@dataclass
class Entry:
    """One experiment: one run, or the shards of one run merged."""

    runs: list[Run]
    episodes: pd.DataFrame

    @property
    def first(self) -> Run:
        return self.runs[0]

    @property
    def method(self) -> str:
        return self.first.method

    @property
    def split(self) -> str:
        return self.first.split

    @property
    def level(self) -> str:
        return self.first.level

    @property
    def mode(self) -> str:
        return self.first.mode

    @property
    def protocol(self) -> str:
        return self.first.protocol

    @property
    def key(self) -> str:
        return f"{self.method}|{self.setting_label()}|{self.split}|{self.level}|{self.protocol}"

    def ablation(self) -> dict[str, Any]:
        """Non-default ablation settings (gain / memory / threshold) of this entry."""
        out: dict[str, Any] = {}
        for name, default in ABLATION_DEFAULTS.items():
            v = self.first.setting(name)
            if v is None:
                continue
            if name == "gain":
                if str(v).lower() != "learnable":
                    out[name] = float(v)
            elif not math.isclose(float(v), float(default)):
                out[name] = v
        return out

    def fraction(self) -> float | None:
        f = self.first.setting("fraction")
        return None if f is None else float(f)

    def low_data(self) -> bool:
        """Trained on a data fraction without a full-data initialisation (paper Table 3)."""
        f = self.fraction()
        return f is not None and f < 1.0 and not self.first.setting("init")

    def setting_label(self) -> str:
        parts = [ablation_label(k, v) for k, v in self.ablation().items()]
        if self.low_data():
            parts.append(fraction_label(self.fraction(), pretrained=False))
        return "; ".join(parts)


def ablation_label(name: str, value: Any) -> str:
    """Paper-style label of one ablation value ('K=0.1', 'Learnable', 'M=5', 'sigma=0.3')."""
    if name == "gain":
        return (
            "Learnable"
            if value is None or str(value).lower() == "learnable"
            else f"K={float(value):g}"
        )
    if name == "memory":
        return f"M={int(value)}"
    if name == "threshold":
        return f"sigma={float(value):g}"
    return f"{name}={value}"


def fraction_label(fraction: float | None, pretrained: bool) -> str:
    if fraction is None or fraction >= 1.0:
        return "100% data"
    pct = f"{fraction * 100:g}%"
    return f"{pct} fine-tune" if pretrained else f"{pct} w/o full pretrain"


def merge_runs(runs: list[Run]) -> tuple[list[Entry], list[dict[str, Any]], list[str]]:
    """Group runs of the same experiment; merge disjoint shards, set duplicates aside.

    Returns:
        (entries in input order, duplicate records, warnings)
    """
    groups: OrderedDict[str, list[Run]] = OrderedDict()
    for r in runs:
        groups.setdefault(r.identity(), []).append(r)
    entries: list[Entry] = []
    duplicates: list[dict[str, Any]] = []
    warnings: list[str] = []
    for group in groups.values():
        kept: list[Run] = []
        seen: set[int] = set()
        for r in group:
            idx = set(int(i) for i in r.episodes["episode_index"])
            if kept and idx & seen:
                duplicates.append(
                    {
                        "kept": str(kept[0].path),
                        "dropped": str(r.path),
                        "reason": "same experiment with overlapping episodes (a repeated run)",
                    }
                )
                continue
            kept.append(r)
            seen |= idx
        shards = [r.meta.get("shard") for r in kept]
        if any(shards):
            total = {str(s).split("/")[1] for s in shards if s}
            have = {str(s).split("/")[0] for s in shards if s}
            if len(total) == 1:
                n = int(next(iter(total)))
                missing = sorted(set(str(i) for i in range(n)) - have, key=int)
                # Shards may be numbered 0..n-1 or 1..n; only warn when neither is complete.
                missing1 = sorted(set(str(i) for i in range(1, n + 1)) - have, key=int)
                if missing and missing1:
                    warnings.append(
                        f"{kept[0].method} {kept[0].split} {kept[0].level}: shards "
                        f"{', '.join(missing if len(missing) <= len(missing1) else missing1)} of {n} "
                        "are missing; the row covers only the shards given"
                    )
        df = pd.concat([r.episodes for r in kept], ignore_index=True)
        df = df.sort_values("episode_index").reset_index(drop=True)
        entries.append(Entry(runs=kept, episodes=df))
    return entries, duplicates, warnings


# --------------------------------------------------------------------------- tables
# Models that see privileged information (the reference path); like TravelUAV's human row they
# are an upper bound, so they take no part in bolding.
PRIVILEGED_MODELS = frozenset({"expert"})


@dataclass
class Row:
    """A table row: measured (``entries``) or a published paper row (``paper``)."""

    group: str
    method: str
    setting: str
    split: str
    level: str
    cells: dict[tuple[str, str], Cell]
    counts: dict[str, int] = field(default_factory=dict)
    paper: bool = False
    entries: list[Entry] = field(default_factory=list)

    @property
    def privileged(self) -> bool:
        """A privileged upper bound (the expert reads the reference path): shown, never ranked."""
        return any(r.model_name in PRIVILEGED_MODELS for e in self.entries for r in e.runs)


@dataclass
class Table:
    """One leaderboard table: rows in groups, columns subsets x metrics."""

    id: str
    title: str
    caption: str
    subsets: tuple[str, ...]
    metrics: tuple[MetricDef, ...]
    rows: list[Row]
    protocol: str = ""
    show_setting: bool = False
    extra_metrics: tuple[MetricDef, ...] = ()

    def groups(self) -> list[str]:
        out: list[str] = []
        for r in self.rows:
            if r.group not in out:
                out.append(r.group)
        return out

    def best(self) -> dict[tuple[str, str, str], float]:
        """Best displayed (rounded) value per (group, subset, metric) among measured rows."""
        out: dict[tuple[str, str, str], float] = {}
        for g in self.groups():
            rows = [r for r in self.rows if r.group == g and not r.paper and not r.privileged]
            if len(rows) < 2:
                continue  # a single row is not a ranking
            for s in self.subsets:
                for m in self.metrics:
                    vals = [
                        round(r.cells[(s, m.name)].value, 2)
                        for r in rows
                        if not r.cells.get((s, m.name), MISSING).missing
                    ]
                    # Bold only what ranks: nothing when every measured row ties.
                    if len(vals) >= 2 and len(set(vals)) > 1:
                        out[(g, s, m.name)] = min(vals) if m.lower_better else max(vals)
        return out

    def entries(self) -> list[Entry]:
        return [e for r in self.rows for e in r.entries]


def _cells(
    df: pd.DataFrame, metrics: tuple[MetricDef, ...], ci: bool, seed: int, key: str
) -> dict[tuple[str, str], Cell]:
    out: dict[tuple[str, str], Cell] = {}
    for s in SUBSETS:
        sub = subset_frame(df, s)
        for m in metrics:
            if m.column not in sub.columns:
                continue  # an optional column this run does not have: no cell at all
            if len(sub) == 0:
                out[(s, m.name)] = MISSING
                continue
            vals = as_float_array(sub[m.column])
            out[(s, m.name)] = aggregate_values(vals, m, ci, seed, f"{key}|{s}|{m.name}")
    return out


def _measured_row(
    entry: Entry, group: str, setting: str, metrics: tuple[MetricDef, ...], ci: bool, seed: int
) -> Row:
    return Row(
        group=group,
        method=entry.method,
        setting=setting,
        split=entry.split,
        level=entry.level,
        cells=_cells(entry.episodes, metrics, ci, seed, entry.key),
        counts=episode_counts(entry.episodes),
        entries=[entry],
    )


def _seed_row(
    entries: list[Entry], group: str, setting: str, metrics: tuple[MetricDef, ...], seed: int
) -> Row:
    """Mean +- std over runs that differ only in their subset seed (low-data protocol)."""
    if len(entries) == 1:
        return _measured_row(entries[0], group, setting, metrics, True, seed)
    per_run = [_cells(e.episodes, metrics, False, seed, e.key) for e in entries]
    cells = {k: mean_std_over_runs([c[k] for c in per_run]) for k in per_run[0]}
    counts = episode_counts(entries[0].episodes)
    return Row(
        group,
        entries[0].method,
        setting,
        entries[0].split,
        entries[0].level,
        cells,
        counts,
        entries=list(entries),
    )


def _group_label(kind: str, split: str, level: str) -> str:
    if kind == "level":
        return level
    if kind == "split":
        name = SPLIT_NAMES.get(split, split)
        return name if level == "L1" else f"{level} {name}"
    return f"{SPLIT_NAMES.get(split, split)} {level}"


def _level_order(level: str) -> int:
    return LEVELS.index(level) if level in LEVELS else len(LEVELS)


# The paper's row order: naive baselines first, the proposed method last; the privileged
# expert (an upper bound) after it. Unknown models sit before NeuroKalman. Sorting is stable,
# so runs of one kind keep the order they were given in.
_METHOD_RANK = {
    "random": 0,
    "fixed": 1,
    "cma": 2,
    "traveluav": 3,
    "postkf": 4,
    "neurokalman": 6,
    "expert": 7,
}


def _method_order(entry: Entry) -> int:
    return _METHOD_RANK.get(entry.first.model_name, 5)


def _split_order(split: str) -> tuple[int, str]:
    order = ("test_seen", "test_unseen_object", "test_unseen_map")
    return (order.index(split) if split in order else len(order), split)


def _dedupe_cells(
    items: list[tuple[str, Entry]], duplicates: list[dict[str, Any]], table_id: str
) -> list[tuple[str, Entry]]:
    """Keep the first entry per (split, level, method, setting) cell; report the rest."""
    seen: dict[tuple[str, str, str, str], Entry] = {}
    out = []
    for setting, e in items:
        k = (e.split, e.level, e.method, setting)
        if k in seen:
            duplicates.append(
                {
                    "kept": str(seen[k].first.path),
                    "dropped": str(e.first.path),
                    "reason": f"two runs for one row of {table_id} ({e.method}"
                    f"{', ' + setting if setting else ''}, {e.split}, {e.level})",
                }
            )
            continue
        seen[k] = e
        out.append((setting, e))
    return out


def build_tables(
    entries: list[Entry], ci: bool, seed: int, duplicates: list[dict[str, Any]]
) -> list[Table]:
    """Sort entries into the paper's tables and aggregate their rows."""
    tables: list[Table] = []
    protocols = sorted({(e.mode, e.protocol) for e in entries})
    for mode, protocol in protocols:
        pe = [e for e in entries if e.protocol == protocol]
        # Table ids carry the protocol only when one mode was run under several protocols.
        suffix = f"[{protocol}]" if sum(m == mode for m, _ in protocols) > 1 else ""
        if pe[0].mode == "teacher-forced":
            tables.extend(_teacher_forced_tables(pe, protocol, suffix, ci, seed, duplicates))
        else:
            tables.extend(_closed_loop_tables(pe, protocol, suffix, ci, seed, duplicates))
    return tables


def _closed_loop_tables(
    pe: list[Entry],
    protocol: str,
    suffix: str,
    ci: bool,
    seed: int,
    duplicates: list[dict[str, Any]],
) -> list[Table]:
    out: list[Table] = []
    main = [e for e in pe if not e.ablation() and not e.low_data()]
    # -- main tables (Table 1 layout), one per non-unseen split
    seen_splits = sorted(
        {e.split for e in main if not e.split.startswith("test_unseen")}, key=_split_order
    )
    for split in seen_splits:
        tid = f"main_{split}{suffix}"
        items = _dedupe_cells([("", e) for e in main if e.split == split], duplicates, tid)
        items.sort(key=lambda it: (_level_order(it[1].level), _method_order(it[1])))
        rows = [_measured_row(e, e.level, "", NAV_METRICS, ci, seed) for _, e in items]
        name = SPLIT_NAMES.get(split, split)
        out.append(
            Table(
                tid,
                f"Main results: {name}",
                f"Closed-loop results on {name}, grouped by assistant "
                "level. Bold: best among measured methods within each level (the privileged Expert is an upper bound, not ranked).",
                SUBSETS,
                NAV_METRICS,
                rows,
                protocol,
                extra_metrics=EXTRA_METRICS,
            )
        )
    # -- unseen table (Table 2 layout)
    unseen = [e for e in main if e.split.startswith("test_unseen")]
    if unseen:
        tid = f"unseen{suffix}"
        items = _dedupe_cells([("", e) for e in unseen], duplicates, tid)
        items.sort(
            key=lambda it: (
                _level_order(it[1].level),
                _split_order(it[1].split),
                _method_order(it[1]),
            )
        )
        rows = [
            _measured_row(e, _group_label("split", e.split, e.level), "", NAV_METRICS, ci, seed)
            for _, e in items
        ]
        out.append(
            Table(
                tid,
                "Unseen splits",
                "Closed-loop results on the unseen-object and unseen-map "
                "splits. Bold: best among measured methods within each block (the privileged Expert is not ranked).",
                SUBSETS,
                NAV_METRICS,
                rows,
                protocol,
                extra_metrics=EXTRA_METRICS,
            )
        )
    # -- ablations of one setting (Tables 4, 5, 7)
    titles = {
        "gain": ("ablation_gain", "Fixed vs learnable Kalman gain"),
        "memory": ("ablation_memory", "Memory history length M"),
        "threshold": ("ablation_threshold", "Memory insertion threshold"),
    }
    for dim, (base_id, title) in titles.items():
        varied = {
            (e.split, e.level, e.method)
            for e in pe
            if set(e.ablation()) == {dim} and not e.low_data()
        }
        if not varied:
            continue
        tid = base_id + suffix
        items = []
        for e in pe:
            if (
                (e.split, e.level, e.method) in varied
                and set(e.ablation()) <= {dim}
                and not e.low_data()
            ):
                items.append(
                    (ablation_label(dim, e.ablation().get(dim, ABLATION_DEFAULTS[dim])), e)
                )
        items = _dedupe_cells(items, duplicates, tid)

        def order(it: tuple[str, Entry], dim: str = dim) -> tuple:
            e = it[1]
            v = e.ablation().get(dim, ABLATION_DEFAULTS[dim])
            num = math.inf if str(v).lower() == "learnable" else float(v)
            return (_split_order(e.split), _level_order(e.level), e.method, num)

        items.sort(key=order)
        rows = [
            _measured_row(e, _group_label("both", e.split, e.level), s, NAV_METRICS, ci, seed)
            for s, e in items
        ]
        out.append(
            Table(
                tid,
                title,
                f"{title}: one model, one setting varied.",
                SUBSETS,
                NAV_METRICS,
                rows,
                protocol,
                show_setting=True,
            )
        )
    # -- post-hoc Kalman filter (Table 6)
    post = [e for e in main if e.first.model_name == "postkf"]
    if post:
        tid = f"post_kf{suffix}"
        items = []
        for split, level in sorted(
            {(e.split, e.level) for e in post},
            key=lambda sl: (_split_order(sl[0]), _level_order(sl[1])),
        ):
            bases = {
                postkf_inner(e.first.meta["model"].get("config") or {})
                for e in post
                if (e.split, e.level) == (split, level)
            }
            here = [e for e in main if (e.split, e.level) == (split, level)]
            rank = {name: i for i, name in enumerate(sorted(bases))}
            chosen = [e for e in here if e.first.model_name in bases]
            chosen.sort(key=lambda e: rank[e.first.model_name])
            chosen += [e for e in here if e.first.model_name == "postkf"]
            chosen += [e for e in here if e.first.model_name == "neurokalman"]
            items.extend(("", e) for e in chosen)
        items = _dedupe_cells(items, duplicates, tid)
        rows = [
            _measured_row(e, _group_label("both", e.split, e.level), "", NAV_METRICS, ci, seed)
            for _, e in items
        ]
        out.append(
            Table(
                tid,
                "Post-hoc Kalman filtering",
                "Output-space smoothing of a baseline's waypoints against latent-space correction.",
                SUBSETS,
                NAV_METRICS,
                rows,
                protocol,
            )
        )
    # -- low-data protocol (Table 3): mean +- std over subset seeds
    low = [e for e in pe if e.low_data() and not e.ablation()]
    if low:
        tid = f"low_data{suffix}"
        rows = []
        keys = sorted(
            {(e.split, e.level, e.method) for e in low},
            key=lambda k: (_split_order(k[0]), _level_order(k[1]), k[2]),
        )
        for split, level, method in keys:
            group = _group_label("both", split, level)
            same = [
                e
                for e in pe
                if (e.split, e.level, e.method) == (split, level, method) and not e.ablation()
            ]
            full = [e for e in same if not e.low_data() and (e.fraction() or 1.0) >= 1.0]
            tuned = [e for e in same if not e.low_data() and (e.fraction() or 1.0) < 1.0]
            for e in full[:1]:
                rows.append(_measured_row(e, group, "100% data", NAV_METRICS, ci, seed))
            for e in tuned[:1]:
                rows.append(
                    _measured_row(
                        e, group, fraction_label(e.fraction(), True), NAV_METRICS, ci, seed
                    )
                )
            by_frac: OrderedDict[float, list[Entry]] = OrderedDict()
            for e in sorted((e for e in same if e.low_data()), key=lambda e: e.fraction() or 0):
                by_frac.setdefault(float(e.fraction() or 0), []).append(e)
            for frac, es in by_frac.items():
                rows.append(_seed_row(es, group, fraction_label(frac, False), NAV_METRICS, seed))
        out.append(
            Table(
                tid,
                "Low-data protocol",
                "Training on a fraction of the trajectories "
                "without full-data pretraining; mean ± std over subset seeds.",
                SUBSETS,
                NAV_METRICS,
                rows,
                protocol,
                show_setting=True,
            )
        )
    return out


def _teacher_forced_tables(
    pe: list[Entry],
    protocol: str,
    suffix: str,
    ci: bool,
    seed: int,
    duplicates: list[dict[str, Any]],
) -> list[Table]:
    out = []
    for split in sorted({e.split for e in pe}, key=_split_order):
        tid = f"teacher_forced_{split}{suffix}"
        items = _dedupe_cells(
            [(e.setting_label(), e) for e in pe if e.split == split], duplicates, tid
        )
        items.sort(key=lambda it: (_level_order(it[1].level), _method_order(it[1])))
        rows = [_measured_row(e, e.level, s, TF_METRICS, ci, seed) for s, e in items]
        name = SPLIT_NAMES.get(split, split)
        out.append(
            Table(
                tid,
                f"Teacher-forced waypoint errors: {name}",
                "Waypoint errors with expert observations fed step by step (m, lower is better).",
                SUBSETS,
                TF_METRICS,
                rows,
                protocol,
                show_setting=any(s for s, _ in items),
            )
        )
    return out


# --------------------------------------------------------------------------- paper rows
def load_paper_tables() -> pd.DataFrame:
    """The paper's published numbers (tidy; ``value`` may read 'mean±std')."""
    with resources.files("nkbench.report").joinpath("paper_tables.csv").open("r") as f:
        return pd.read_csv(f, dtype=str, keep_default_na=False)


def _parse_paper_value(text: str) -> Cell:
    if "±" in text:
        mean, std = text.split("±")
        return Cell(float(mean), std=float(std))
    return Cell(float(text))


def add_paper_rows(tables: list[Table]) -> None:
    """Append the published rows of each table's (split, level) groups, marked as paper rows."""
    paper = load_paper_tables()
    for t in tables:
        base_id = t.id.split("[")[0]
        sub = paper[paper["table"] == base_id]
        if sub.empty:
            continue
        new_rows: list[Row] = []
        for g in t.groups():
            grows = [r for r in t.rows if r.group == g and not r.paper]
            split, level = grows[0].split, grows[0].level
            p = sub[(sub["split"] == split) & (sub["level"] == level)]
            order: OrderedDict[tuple[str, str], dict[tuple[str, str], Cell]] = OrderedDict()
            for rec in p.itertuples(index=False):
                cells = order.setdefault((rec.method, rec.setting), {})
                cells[(rec.subset, rec.metric)] = _parse_paper_value(rec.value)
            for (method, setting), cells in order.items():
                full = {
                    (s, m.name): cells.get((s, m.name), MISSING)
                    for s in t.subsets
                    for m in t.metrics
                }
                new_rows.append(Row(g, method, setting, split, level, full, paper=True))
        # Paper rows go right after their group's measured rows.
        merged: list[Row] = []
        for g in t.groups():
            merged.extend(r for r in t.rows if r.group == g)
            merged.extend(r for r in new_rows if r.group == g)
        t.rows = merged


# --------------------------------------------------------------------------- renderers
def _fmt(cell: Cell, md_ci: bool = False) -> str:
    if cell.missing:
        return "-"
    s = f"{cell.value:.2f}"
    if cell.std is not None:
        s += f" ± {cell.std:.2f}"
    if md_ci and cell.ci_low is not None:
        s += f" [{cell.ci_low:.2f}, {cell.ci_high:.2f}]"
    return s


def _counts(row: Row) -> str:
    if row.paper or not row.counts:
        return ""
    return "/".join(str(row.counts.get(s, 0)) for s in SUBSETS)


def is_bold(
    row: Row, subset: str, metric: str, cell: Cell, best: dict[tuple[str, str, str], float]
) -> bool:
    """Whether a cell carries the best value of its group (paper and privileged rows never)."""
    return (
        not row.paper
        and not row.privileged
        and not cell.missing
        and best.get((row.group, subset, metric)) == round(cell.value, 2)
    )


def display_rows(
    table: Table, md_ci: bool = False, subsets: Sequence[str] | None = None
) -> tuple[list[str], list[list[tuple[str, bool]]]]:
    """Header and rows of a table as (text, bold) cells; shared by markdown and the terminal.

    A paper row's method reads ``<method> (published, measured in AirSim on TravelUAV)``.
    ``subsets`` narrows the columns (the terminal shows Full only).
    """
    shown = tuple(table.subsets if subsets is None else [s for s in table.subsets if s in subsets])
    header = ["Group", "Method"]
    if table.show_setting:
        header.append("Setting")
    header.append("Episodes (F/E/H)")
    for s in shown:
        header += [f"{s} {m.name} {m.arrow}" for m in table.metrics]
    best = table.best()
    rows = []
    for r in table.rows:
        line: list[tuple[str, bool]] = [(r.group, False)]
        line.append((f"{r.method} ({PAPER_LABEL})" if r.paper else r.method, False))
        if table.show_setting:
            line.append((r.setting or "-", False))
        line.append((_counts(r), False))
        for s in shown:
            for m in table.metrics:
                c = r.cells.get((s, m.name), MISSING)
                line.append((_fmt(c, md_ci), is_bold(r, s, m.name, c, best)))
        rows.append(line)
    return header, rows


def render_markdown(tables: list[Table], notes: list[str], md_ci: bool = False) -> str:
    """All tables as GitHub markdown (bold = best measured value per group)."""
    out = ["# nkbench leaderboard", ""]
    out += [f"> {n}" for n in notes]
    if notes:
        out.append("")
    for t in tables:
        out += [f"## {t.title}", "", f"`{t.id}` · {t.protocol} · {t.caption}", ""]
        header, rows = display_rows(t, md_ci)
        out.append("| " + " | ".join(header) + " |")
        out.append("|" + "|".join(["---"] * 2 + ["---"] * (len(header) - 2)) + "|")
        prev_group = None
        prev_paper = False
        for r, line in zip(t.rows, rows, strict=True):
            if r.paper and (not prev_paper or r.group != prev_group):
                sep = [f"*{PAPER_LABEL}: reference only, not ranked*"] + [""] * (len(header) - 1)
                out.append("| " + " | ".join(sep) + " |")
            cells = [f"**{text}**" if bold else text for text, bold in line]
            if r.group == prev_group:
                cells[0] = ""
            out.append("| " + " | ".join(cells) + " |")
            prev_group, prev_paper = r.group, r.paper
        out.append("")
    return "\n".join(out).rstrip() + "\n"


_TEX_ESCAPES = {
    "&": r"\&",
    "%": r"\%",
    "_": r"\_",
    "#": r"\#",
    "$": r"\$",
    "±": r"$\pm$",
    "↓": r"$\downarrow$",
    "↑": r"$\uparrow$",
    "~": r"\textasciitilde{}",
}


def _tex(text: str) -> str:
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def render_latex(tables: list[Table]) -> str:
    """All tables as booktabs LaTeX (needs \\usepackage{booktabs})."""
    out = ["% nkbench leaderboard (booktabs)", ""]
    for t in tables:
        lead = 4 if t.show_setting else 3  # group, method, [setting,] episodes
        ncol = lead + len(t.subsets) * len(t.metrics)
        spec = "l" * lead + "".join("|" + "c" * len(t.metrics) for _ in t.subsets)
        out += [
            r"\begin{table*}[t]",
            r"\centering",
            rf"\caption{{{_tex(t.title)} ({_tex(t.protocol)}). {_tex(t.caption)}}}",
            rf"\label{{tab:{_tex(t.id).replace(chr(92), '')}}}",
            rf"\begin{{tabular}}{{{spec}}}",
            r"\toprule",
        ]
        head = [r"\textbf{Group}", r"\textbf{Method}"] + (
            [r"\textbf{Setting}"] if t.show_setting else []
        )
        head.append(r"\textbf{$n$ (F/E/H)}")
        head += [rf"\multicolumn{{{len(t.metrics)}}}{{c}}{{\textbf{{{s}}}}}" for s in t.subsets]
        out.append(" & ".join(head) + r" \\")
        rules = []
        for i in range(len(t.subsets)):
            a = lead + 1 + i * len(t.metrics)
            rules.append(rf"\cmidrule(lr){{{a}-{a + len(t.metrics) - 1}}}")
        out.append(" ".join(rules))
        sub = [""] * lead + [_tex(f"{m.name} {m.arrow}") for _ in t.subsets for m in t.metrics]
        out.append(" & ".join(sub) + r" \\")
        out.append(r"\midrule")
        best = t.best()
        prev_group = None
        prev_paper = False
        for r in t.rows:
            if prev_group is not None and r.group != prev_group:
                out.append(r"\midrule")
            if r.paper and (not prev_paper or r.group != prev_group):
                out.append(
                    rf"\multicolumn{{{ncol}}}{{l}}{{\textit{{{_tex(PAPER_LABEL)}: "
                    r"reference only, not ranked}} \\"
                )
            cells = [_tex(r.group) if r.group != prev_group else "", _tex(r.method)]
            if t.show_setting:
                cells.append(_tex(r.setting) if r.setting else "--")
            cells.append(_counts(r))
            for s in t.subsets:
                for m in t.metrics:
                    c = r.cells.get((s, m.name), MISSING)
                    txt = "--" if c.missing else _tex(_fmt(c))
                    if is_bold(r, s, m.name, c, best):
                        txt = rf"\textbf{{{txt}}}"
                    if r.paper and not c.missing:
                        txt = rf"\textit{{{txt}}}"
                    cells.append(txt)
            out.append(" & ".join(cells) + r" \\")
            prev_group, prev_paper = r.group, r.paper
        out += [r"\bottomrule", r"\end{tabular}", r"\end{table*}", ""]
    return "\n".join(out)


def tidy_rows(tables: list[Table]) -> list[dict[str, Any]]:
    """The tidy long CSV rows: one per table x row x subset x metric (missing cells: no value).

    Paper rows carry the method ``<method> (published, measured in AirSim on TravelUAV)``;
    low-data rows add ``<metric>_std`` rows for the std over subset seeds.
    """
    out = []

    def num(x: float | None) -> str:
        return "" if x is None else f"{x:.6g}"

    for t in tables:
        metrics = t.metrics + t.extra_metrics
        for r in t.rows:
            method = f"{r.method} ({PAPER_LABEL})" if r.paper else r.method
            extra: dict[tuple[str, str], Cell] = {}
            if t.extra_metrics and not r.paper and len(r.entries) == 1:
                extra = _cells(r.entries[0].episodes, t.extra_metrics, False, 0, "")
            for s in t.subsets:
                for m in metrics:
                    c = r.cells.get((s, m.name)) or extra.get((s, m.name))
                    if c is None or (r.paper and c.missing):
                        continue  # absent optional column, or a number the paper does not give
                    base = {
                        "table": t.id,
                        "split": r.split,
                        "level": r.level,
                        "method": method,
                        "setting": r.setting,
                        "subset": s,
                    }
                    out.append(
                        {
                            **base,
                            "metric": m.name,
                            "value": num(c.value),
                            "ci_low": num(c.ci_low),
                            "ci_high": num(c.ci_high),
                            "n": "" if r.paper else str(c.n),
                        }
                    )
                    if c.std is not None:
                        out.append(
                            {
                                **base,
                                "metric": f"{m.name}_std",
                                "value": num(c.std),
                                "ci_low": "",
                                "ci_high": "",
                                "n": "" if r.paper else str(c.n),
                            }
                        )
    return out


def render_csv(tables: list[Table]) -> str:
    """The tidy long CSV (columns: table, split, level, method, setting, subset, metric,
    value, ci_low, ci_high, n)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(tidy_rows(tables))
    return buf.getvalue()


def check_compatible(table: Table, allow_mixed: bool) -> dict[str, list[str]]:
    """Refuse a table mixing dataset fingerprints, sim versions or metric versions.

    Returns the distinct values per kind (for report.json).
    """
    entries = table.entries()
    kinds = {
        "dataset fingerprints": lambda r: r.fingerprint,
        "sim versions": lambda r: r.sim_version,
        "metric versions": lambda r: r.metrics_version,
    }
    seen: dict[str, list[str]] = {}
    for kind, get in kinds.items():
        vals: OrderedDict[str, list[str]] = OrderedDict()
        for e in entries:
            for r in e.runs:
                vals.setdefault(get(r), []).append(str(r.path))
        seen[kind] = list(vals)
        if len(vals) > 1 and not allow_mixed:
            detail = "; ".join(f"{v[:19]}: {', '.join(p)}" for v, p in vals.items())
            raise ReportError(
                f"table {table.id} mixes runs with different {kind} ({detail}); "
                "rerun on one setup or pass --allow-mixed"
            )
    return seen


def table_json(table: Table) -> dict[str, Any]:
    """Summary of a table for report.json."""
    return {
        "id": table.id,
        "title": table.title,
        "protocol": table.protocol,
        "rows": [
            {
                "group": r.group,
                "method": r.method,
                "setting": r.setting,
                "paper": r.paper,
                "runs": [str(run.path) for e in r.entries for run in e.runs],
            }
            for r in table.rows
        ],
    }
