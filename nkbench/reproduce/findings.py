"""The report of a reproduce run: the ordinary leaderboards per seed, and the paper's claims
checked across seeds (``findings.md`` / ``findings.json``, data_specs/reproduce.md).

Every claim is an *effect*: a difference of one metric between two variants of the plan in one
setting, measured once per seed. Its across-seed 95% confidence interval is Student's t
interval ``mean +- t(0.975, n-1) * sd / sqrt(n)``; the verdict reads the interval against the
direction the paper claims: *holds* when the whole interval lies on that side of zero, *does
not hold* when none of it does (zero included), *inconclusive* otherwise or with one seed, and
*not run* when the plan lacks a variant the claim needs. The paper's own effect, where its
tables give one, is a labelled reference value (measured in AirSim, not comparable).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from nkbench.report.escaping import md_text

FINDINGS_FORMAT = "nkbench-findings-v1"
CI_LEVEL = 0.95
# Two-sided 97.5% quantiles of Student's t for 1..30 degrees of freedom (then the normal's).
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip
METRICS = {  # column, scale to display units, higher is better, unit
    "sr": ("sr", 100.0, True, "SR points (%)"),
    "spl": ("spl", 100.0, True, "SPL points (%)"),
    "osr": ("osr", 100.0, True, "OSR points (%)"),
    "ne": ("ne", 1.0, False, "NE metres"),
}
PAPER_NOTE = "published, measured in AirSim on TravelUAV; reference only, not comparable"


def t975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom."""
    return _T975[df - 1] if df <= len(_T975) else 1.96


def across_seeds(values: list[float]) -> tuple[float, float | None, float | None]:
    """(mean, ci_low, ci_high) of per-seed values; no interval from fewer than two."""
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=np.float64)
    if len(v) == 0:
        return math.nan, None, None
    mean = float(v.mean())
    if len(v) < 2:
        return mean, None, None
    half = t975(len(v) - 1) * float(v.std(ddof=1)) / math.sqrt(len(v))
    return mean, mean - half, mean + half


def verdict(lo: float | None, hi: float | None, expected: str) -> str:
    """holds / does not hold / inconclusive for an interval and the claimed sign."""
    if lo is None or hi is None:
        return "inconclusive"
    if expected == "negative":
        lo, hi = -hi, -lo
    if lo > 0:
        return "holds"
    if hi <= 0:
        return "does not hold"
    return "inconclusive"


# ------------------------------------------------------------------ measured values
@dataclass
class RunIndex:
    """The plan's runs by (variant, seed, split, level, mode, localization)."""

    records: list[dict[str, Any]]
    _cache: dict[str, pd.DataFrame] = field(default_factory=dict)

    def find(self, variant: str, seed: int, **cell: Any) -> list[dict[str, Any]]:
        return [
            r
            for r in self.records
            if r["variant"] == variant
            and r["seed"] == seed
            and all(r.get(k) == v for k, v in cell.items())
        ]

    def episodes(self, path: str) -> pd.DataFrame:
        if path not in self._cache:
            from nkbench.report.run_checks import check_metric_values, validate_episodes_table

            ep_path = Path(path) / "episodes.parquet"
            table = pq.read_table(ep_path)
            validate_episodes_table(table, str(ep_path))  # the report's checks, one home
            check_metric_values(table, str(ep_path))
            self._cache[path] = table.to_pandas()
        return self._cache[path]

    def value(self, variant: str, seed: int, metric: str, subset: str, **cell: Any) -> float:
        """Mean ``metric`` of a variant's run(s) in one cell (subset-seed runs averaged)."""
        col, scale, _, _ = METRICS[metric]
        vals = []
        for r in self.find(variant, seed, **cell):
            df = self.episodes(r["run"])
            if subset != "Full":
                df = df[df["difficulty"] == subset.lower()]
            if len(df):
                vals.append(float(df[col].astype(float).mean()) * scale)
        return float(np.mean(vals)) if vals else math.nan

    def drift_slope(self, variant: str, seed: int, **cell: Any) -> float:
        """Least-squares slope (m per decision step) of the mean per-step ``ref_error``."""
        slopes = []
        for r in self.find(variant, seed, **cell):
            steps = pq.read_table(
                Path(r["run"]) / "steps.parquet", columns=["episode_index", "step", "ref_error"]
            ).to_pandas()
            g = steps.groupby("step")["ref_error"].agg(["mean", "count"]).reset_index()
            n_eps = steps["episode_index"].nunique()
            # Like the drift figure: cut the tail where fewer than 5% of episodes still fly.
            g = g[g["count"] >= max(1, math.ceil(0.05 * n_eps))]
            if len(g) >= 2:
                slopes.append(float(np.polyfit(g["step"], g["mean"], 1)[0]))
        return float(np.mean(slopes)) if slopes else math.nan


@dataclass
class Claim:
    """One checkable statement: ``effect(seed)`` should have the ``expected`` sign."""

    id: str
    group: str
    claim: str
    comparison: str
    expected: str
    setting: dict[str, Any]
    needs: tuple[str, ...]
    effect: Callable[[int], float]
    unit: str
    paper: float | None = None


def _paper_value(
    paper: pd.DataFrame, table: str, method: str, setting: str, split: str, level: str,
    subset: str, metric: str,
) -> float | None:  # fmt: skip
    sub = paper[
        (paper["table"] == table)
        & (paper["method"] == method)
        & (paper["setting"] == setting)
        & (paper["split"] == split)
        & (paper["level"] == level)
        & (paper["subset"] == subset)
        & (paper["metric"] == metric.upper())
    ]
    if sub.empty:
        return None
    return float(str(sub.iloc[0]["value"]).split("±")[0])


_GPS = {"mode": "closed-loop", "localization": "gps"}


@dataclass
class _Effects:
    """How the claims read effects: the runs, the findings metric signed so that an effect
    reads "A better than B" as positive, and the paper's tables for its reference values."""

    idx: RunIndex
    metric: str
    sign: float
    unit: str
    paper: pd.DataFrame

    def diff(self, a: str, b: str, subset: str = "Full", **cell: Any) -> Callable[[int], float]:
        """Variant ``a`` minus variant ``b`` in ``cell``, per seed."""
        idx, metric, sign = self.idx, self.metric, self.sign
        return lambda s: (
            sign
            * (idx.value(a, s, metric, subset, **cell) - idx.value(b, s, metric, subset, **cell))
        )

    def paper_value(
        self, table: str, method: str, setting: str, split: str, level: str, subset: str = "Full"
    ) -> float | None:
        return _paper_value(self.paper, table, method, setting, split, level, subset, self.metric)

    def pdiff(self, table: str, a: tuple[str, str], b: tuple[str, str], split: str, level: str,
              subset: str = "Full") -> float | None:  # fmt: skip
        """The paper's (method, setting) ``a`` minus ``b``, signed like :meth:`diff`."""
        va = self.paper_value(table, a[0], a[1], split, level, subset)
        vb = self.paper_value(table, b[0], b[1], split, level, subset)
        return None if va is None or vb is None else self.sign * (va - vb)


def build_claims(cfg: dict[str, Any], idx: RunIndex) -> list[Claim]:
    """The paper's claims as effects over the plan's variants (roles from ``[findings]``)."""
    from nkbench.report.leaderboard import load_paper_tables

    roles = cfg["roles"]
    metric = roles.get("metric", "sr")
    if metric not in METRICS:
        raise ValueError(f"findings metric {metric!r}; use {', '.join(METRICS)}")
    _, _, higher, unit = METRICS[metric]
    fx = _Effects(idx, metric, 1.0 if higher else -1.0, unit, load_paper_tables())
    return [
        *_main_claims(fx, roles),
        *_unseen_claims(fx, roles),
        *_ablation_claims(fx, roles, cfg.get("ablations") or {}),
        *_post_kf_claims(fx, roles),
        *_low_data_claims(fx, roles),
        *_drift_claims(fx, roles),
    ]


def _main_claims(fx: _Effects, roles: dict[str, Any]) -> list[Claim]:
    """Table 1: NeuroKalman against TravelUAV (and -FT) per level, and on Hard episodes."""
    idx, unit, diff, pdiff = fx.idx, fx.unit, fx.diff, fx.pdiff
    nk, tu, tuft = roles["neurokalman"], roles["traveluav"], roles["traveluav_ft"]
    main_levels = sorted(
        {r["level"] for r in idx.records if r["split"] == "test_seen" and r["variant"] == nk}
    )
    claims: list[Claim] = []
    for level in main_levels or ["L1"]:
        cell = {"split": "test_seen", "level": level, **_GPS}
        for other, pname, cid in ((tu, "TravelUAV", "traveluav"), (tuft, "TravelUAV-FT", "traveluav_ft")):  # fmt: skip
            claims.append(
                Claim(
                    f"nk_beats_{cid}_{level}",
                    "main",
                    f"NeuroKalman beats {pname} (Test-Seen, {level})",
                    f"{nk} - {other}",
                    "positive",
                    {**cell, "subset": "Full"},
                    (nk, other),
                    diff(nk, other, **cell),
                    unit,
                    pdiff("main_test_seen", ("NeuroKalman", ""), (pname, ""), "test_seen", level),
                )
            )
        hard, easy = diff(nk, tu, "Hard", **cell), diff(nk, tu, "Easy", **cell)
        ph = pdiff("main_test_seen", ("NeuroKalman", ""), ("TravelUAV", ""), "test_seen", level, "Hard")  # fmt: skip
        pe = pdiff("main_test_seen", ("NeuroKalman", ""), ("TravelUAV", ""), "test_seen", level, "Easy")  # fmt: skip
        claims.append(
            Claim(
                f"gap_grows_on_hard_{level}",
                "main",
                f"NeuroKalman's lead over TravelUAV grows on Hard episodes ({level})",
                f"({nk} - {tu})[Hard] - ({nk} - {tu})[Easy]",
                "positive",
                {**cell, "subset": "Hard vs Easy"},
                (nk, tu),
                lambda s, hard=hard, easy=easy: hard(s) - easy(s),
                unit,
                None if ph is None or pe is None else ph - pe,
            )
        )
    return claims


def _unseen_claims(fx: _Effects, roles: dict[str, Any]) -> list[Claim]:
    """Table 2: NeuroKalman against TravelUAV on the unseen splits."""
    unit, diff, pdiff = fx.unit, fx.diff, fx.pdiff
    nk, tu = roles["neurokalman"], roles["traveluav"]
    claims: list[Claim] = []
    for split, name in (("test_unseen_map", "Unseen-Map"), ("test_unseen_object", "Unseen-Object")):
        cell = {"split": split, "level": "L1", **_GPS}
        claims.append(
            Claim(
                f"generalises_{split.removeprefix('test_')}",
                "unseen",
                f"NeuroKalman beats TravelUAV on {name} (L1)",
                f"{nk} - {tu}",
                "positive",
                {**cell, "subset": "Full"},
                (nk, tu),
                diff(nk, tu, **cell),
                unit,
                pdiff("unseen", ("NeuroKalman", ""), ("TravelUAV", ""), split, "L1"),
            )
        )
    return claims


def _ablation_claims(fx: _Effects, roles: dict[str, Any], abl: dict[str, Any]) -> list[Claim]:
    """Tables 4 and 5: fixed gains against the learned one, memory lengths against M = 10."""
    idx, unit, diff, pdiff = fx.idx, fx.unit, fx.diff, fx.pdiff
    nk = roles["neurokalman"]
    base = abl.get("base", nk)
    acell = _ablation_cell(idx, base)
    claims: list[Claim] = []

    def abl_variant(dim: str, value: Any) -> str:
        from nkbench.reproduce.plan_checks import ablation_name

        return ablation_name(base, dim, value)

    for value, cid, text in ((0.1, "fixed_gain_0.1_collapses", "Fixed gain K = 0.1 collapses"),
                             (0.9, "fixed_gain_0.9_worse", "Fixed gain K = 0.9 is worse than the learned gain")):  # fmt: skip
        v = abl_variant("gain", value)
        claims.append(
            Claim(
                cid,
                "ablation",
                text,
                f"{v} - {base}",
                "negative",
                {**acell, "subset": "Full"},
                (v, base),
                diff(v, base, **acell),
                unit,
                pdiff(
                    "ablation_gain",
                    ("NeuroKalman", f"K={value:g}"),
                    ("NeuroKalman", "Learnable"),
                    "test_seen",
                    "L1",
                ),  # fmt: skip
            )
        )
    for other in (5, 15):
        v = abl_variant("memory", other)
        claims.append(
            Claim(
                f"memory_10_beats_{other}",
                "ablation",
                f"Memory M = 10 beats M = {other}",
                f"{base} - {v}",
                "positive",
                {**acell, "subset": "Full"},
                (v, base),
                diff(base, v, **acell),
                unit,
                pdiff(
                    "ablation_memory",
                    ("NeuroKalman", "M=10"),
                    ("NeuroKalman", f"M={other}"),
                    "test_seen",
                    "L1",
                ),  # fmt: skip
            )
        )
    return claims


def _post_kf_claims(fx: _Effects, roles: dict[str, Any]) -> list[Claim]:
    """Table 6: the post-hoc filter over TravelUAV, against it and against NeuroKalman."""
    unit, diff, pdiff = fx.unit, fx.diff, fx.pdiff
    nk, tu = roles["neurokalman"], roles["traveluav"]
    claims: list[Claim] = []
    pk = roles["postkf"]
    cell = {"split": "test_seen", "level": "L1", **_GPS}
    claims.append(
        Claim(
            "postkf_helps",
            "post_kf",
            "Post-hoc KF over TravelUAV helps",
            f"{pk} - {tu}",
            "positive",
            {**cell, "subset": "Full"},
            (pk, tu),
            diff(pk, tu, **cell),
            unit,
            pdiff("post_kf", ("TravelUAV + Post-KF", ""), ("TravelUAV", ""), "test_seen", "L1"),
        )
    )
    claims.append(
        Claim(
            "postkf_only_mild",
            "post_kf",
            "Post-hoc KF helps less than NeuroKalman's latent correction",
            f"{nk} - {pk}",
            "positive",
            {**cell, "subset": "Full"},
            (pk, nk),
            diff(nk, pk, **cell),
            unit,
            pdiff("post_kf", ("NeuroKalman", ""), ("TravelUAV + Post-KF", ""), "test_seen", "L1"),
        )
    )
    return claims


def _low_data_claims(fx: _Effects, roles: dict[str, Any]) -> list[Claim]:
    """Table 3: fine-tuning on a data fraction against training from scratch on it."""
    unit, diff, sign = fx.unit, fx.diff, fx.sign
    nk = roles["neurokalman"]
    cell = {"split": "test_seen", "level": "L1", **_GPS}
    sc = roles["scratch"]
    pn = fx.paper_value("main_test_seen", "NeuroKalman", "", "test_seen", "L1")
    ps = fx.paper_value("low_data", "NeuroKalman", "10% w/o full pretrain", "test_seen", "L1")
    return [
        Claim(
            "finetune_beats_scratch",
            "low_data",
            "Fine-tuning from TravelUAV on the data fraction beats training NeuroKalman from scratch on it",
            f"{nk} - {sc}",
            "positive",
            {**cell, "subset": "Full"},
            (nk, sc),
            diff(nk, sc, **cell),
            unit,
            None if pn is None or ps is None else sign * (pn - ps),
        )
    ]


def _drift_claims(fx: _Effects, roles: dict[str, Any]) -> list[Claim]:
    """The drift protocol: NeuroKalman's error grows more slowly than each baseline's."""
    idx = fx.idx
    nk = roles["neurokalman"]
    claims: list[Claim] = []
    dcell = _drift_cell(idx, nk)
    for other in roles.get("drift_baselines") or []:
        claims.append(
            Claim(
                f"drift_bounded_vs_{other}",
                "drift",
                f"NeuroKalman's drift grows more slowly than {other}'s (odometry)",
                f"slope({other}) - slope({nk})",
                "positive",
                {**dcell, "subset": "Full"},
                (nk, other),
                lambda s, other=other: (
                    idx.drift_slope(other, s, **dcell) - idx.drift_slope(nk, s, **dcell)
                ),
                "m of position error per decision step",
            )
        )
    return claims


def _ablation_cell(idx: RunIndex, base: str) -> dict[str, Any]:
    for r in idx.records:
        if "@" in r["variant"] and r["variant"].startswith(base + "@"):
            return {k: r[k] for k in ("split", "level", "mode", "localization")}
    return {"split": "test_seen", "level": "L1", "mode": "closed-loop", "localization": "gps"}


def _drift_cell(idx: RunIndex, nk: str) -> dict[str, Any]:
    for r in idx.records:
        if r["variant"] == nk and r["localization"] == "odometry" and r["mode"] == "closed-loop":
            return {k: r[k] for k in ("split", "level", "mode", "localization")}
    return {"split": "test_seen", "level": "L1", "mode": "closed-loop", "localization": "odometry"}


def _rnd(x: float | None) -> float | None:
    return None if x is None or math.isnan(x) else round(float(x), 4)


def evaluate_claims(cfg: dict[str, Any], idx: RunIndex) -> list[dict[str, Any]]:
    """Every claim's per-seed effects, mean, 95% CI and verdict (findings.json ``claims``)."""
    out = []
    variants = {r["variant"] for r in idx.records}
    for c in build_claims(cfg, idx):
        missing = [v for v in c.needs if v not in variants]
        rec: dict[str, Any] = {
            "id": c.id,
            "group": c.group,
            "claim": c.claim,
            "comparison": c.comparison,
            "expected": c.expected,
            "setting": c.setting,
            "unit": c.unit,
        }
        if missing:
            rec.update(
                per_seed={}, effect=None, ci_low=None, ci_high=None, n_seeds=0,
                verdict="not run", note=f"the plan has no variant {missing[0]!r}",
            )  # fmt: skip
        else:
            per_seed = {str(s): c.effect(int(s)) for s in cfg["seeds"]}
            mean, lo, hi = across_seeds(list(per_seed.values()))
            n = sum(not math.isnan(v) for v in per_seed.values())
            rec.update(
                per_seed={k: _rnd(v) for k, v in per_seed.items()},
                effect=_rnd(mean),
                ci_low=_rnd(lo),
                ci_high=_rnd(hi),
                n_seeds=n,
                verdict="not run" if n == 0 else verdict(lo, hi, c.expected),
                note=None if n >= 2 else ("no runs for this cell" if n == 0 else "one seed: no interval"),
            )  # fmt: skip
        rec["paper_reference"] = (
            None if c.paper is None else {"effect": round(c.paper, 4), "note": PAPER_NOTE}
        )
        out.append(rec)
    return out


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:+.{digits}f}"


def render_findings_md(doc: dict[str, Any]) -> str:
    """findings.md: one row per claim, the paper's effect in its own labelled column."""
    lines = [
        "# Findings",
        "",
        f"Plan `{md_text(doc['plan'])}`, seeds {', '.join(str(s) for s in doc['seeds'])}. Each effect is "
        f"measured once per seed ({doc['unit']} unless noted; positive = the first-named "
        "variant is better, for drift: the baseline's error grows faster). "
        f"CI: across-seed {int(CI_LEVEL * 100)}% Student t interval. Verdict: *holds* when "
        "the interval lies on the claimed side of zero, *does not hold* when none of it does, "
        "*inconclusive* otherwise (or with one seed).",
        "",
        "The *paper (reference)* column is the same effect in the paper's published tables "
        "(AirSim, TravelUAV); it is not comparable with this synthetic benchmark and decides "
        "nothing.",
        "",
        "| Claim | Comparison | Setting | Expected | Effect | 95% CI | Seeds | Verdict "
        "| Paper (reference) |",
        "|---|---|---|---|---:|---|---:|---|---:|",
    ]
    for c in doc["claims"]:
        s = c["setting"]
        where = md_text(f"{s['split']} {s['level']} {s['localization']} {s['subset']}")
        ci = "-" if c["ci_low"] is None else f"[{c['ci_low']:+.2f}, {c['ci_high']:+.2f}]"
        unit = "" if c["unit"] == doc["unit"] else f" ({c['unit']})"
        paper = "-" if c["paper_reference"] is None else f"{c['paper_reference']['effect']:+.2f}"
        digits = 3 if c["group"] == "drift" else 2
        lines.append(
            f"| {md_text(c['claim'])}{md_text(unit)} | `{md_text(c['comparison'])}` | {where} | "
            f"{'> 0' if c['expected'] == 'positive' else '< 0'} | {_fmt(c['effect'], digits)} | "
            f"{ci} | {c['n_seeds']} | **{c['verdict']}**"
            + (f" ({md_text(c['note'])})" if c.get("note") and c["verdict"] != "holds" else "")
            + f" | {paper} |"
        )
    counts = {v: sum(c["verdict"] == v for c in doc["claims"]) for v in doc["verdicts"]}
    lines += ["", "Verdicts: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + "."]
    if doc.get("reports"):
        links = ", ".join(f"[seed {s}]({p}/leaderboard.md)" for s, p in doc["reports"].items())
        lines += ["", f"The paper's tables per seed (`nkbench report` output): {links}."]
    return "\n".join(lines) + "\n"


def write_findings(cfg: dict[str, Any], out: Path) -> Path:
    """findings.json / findings.md, and ``seed-<s>`` links to each seed's leaderboards."""
    import os

    from nkbench.atomic import write_text as atomic_write

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    idx = RunIndex(cfg["runs"])
    metric = cfg["roles"].get("metric", "sr")
    doc = {
        "format": FINDINGS_FORMAT,
        "plan": cfg.get("plan_name", ""),
        "seeds": list(cfg["seeds"]),
        "metric": metric,
        "unit": METRICS[metric][3],
        "ci_level": CI_LEVEL,
        "ci_method": "Student t over per-seed effects: mean +- t(0.975, n-1) * sd / sqrt(n)",
        "verdicts": ["holds", "does not hold", "inconclusive", "not run"],
        "claims": evaluate_claims(cfg, idx),
        "reports": {},
    }
    for seed, report in (cfg.get("reports") or {}).items():
        link = out / f"seed-{seed}"
        # Relative, so the store can move (or be mounted elsewhere) with its links intact.
        os.symlink(os.path.relpath(Path(report).resolve(), out.resolve()), link)
        doc["reports"][str(seed)] = f"seed-{seed}"
    atomic_write(out / "findings.json", json.dumps(doc, indent=2) + "\n")
    atomic_write(out / "findings.md", render_findings_md(doc))
    return out
