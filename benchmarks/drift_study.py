"""The drift study: retrain every model with several seeds, evaluate, and judge the paper.

    python benchmarks/drift_study.py --data data/small --out study/ --seeds 0 1 2

For each seed it trains CMA, TravelUAV (the memoryless step-wise baseline), NeuroKalman and
the two sharpest NeuroKalman controls (``memory_size=0`` and a fixed gain K = 0.1), then
evaluates every model closed-loop on Test-Seen at L1/L2/L3 under GPS and under odometry
(detector stop, the ``paper`` assistant), plus Random, Fixed and the privileged Expert at L1.
It writes ``study.json`` (every number) and ``STUDY.md`` (the main table with across-seed means
and 95% t-intervals, the drift table and the verdict on each of the paper's findings, judged
by the rules in :data:`RULES`, fixed before the first run).

Work runs in ``--jobs`` worker processes (one torch thread each); finished checkpoints and
runs are reused, so a killed study resumes where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

TRAINED = {
    # tag: (model, model config overrides, label)
    "cma": ("cma", {}, "CMA"),
    "traveluav": ("traveluav", {}, "TravelUAV"),
    "neurokalman": ("neurokalman", {}, "NeuroKalman"),
    "nk-mem0": ("neurokalman", {"memory_size": 0}, "NeuroKalman, memory_size=0"),
    "nk-k0.1": ("neurokalman", {"gain": "fixed", "gain_value": 0.1}, "NeuroKalman, fixed K=0.1"),
}
UNTRAINED = {"random": "Random Action", "fixed": "Fixed Action", "expert": "Expert (privileged)"}
LEVELS = ("L1", "L2", "L3")
LOCS = ("gps", "odometry")
SUBSETS = ("full", "easy", "hard")
METRICS = ("sr", "osr", "spl", "ne")
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306}
DRIFT_WINDOWS = {"mid": (25, 75), "late": (100, 150)}

RULES = {
    "beats": (
        "NeuroKalman beats the step-wise baseline: per seed, SR(NeuroKalman) - SR(TravelUAV) on "
        "Full, averaged over L1-L3; holds if the 95% CI across seeds lies above 0, does not hold "
        "if it lies below 0, inconclusive otherwise (per localisation)."
    ),
    "hard_gap": (
        "The gap grows on Hard: per seed, the same SR difference on Hard minus on Easy; holds if "
        "the 95% CI lies above 0, does not hold if below 0, inconclusive otherwise."
    ),
    "k01": (
        "K = 0.1 collapses: per seed, SR(NeuroKalman) - SR(fixed K = 0.1) on Full, averaged over "
        "L1-L3; holds if the CI lies above 0 and the K = 0.1 mean SR is below half of "
        "NeuroKalman's; does not hold if the CI lies at or below 0, or lies above 0 with K = 0.1 "
        "keeping at least half (it degrades without collapsing); inconclusive otherwise."
    ),
    "bounded": (
        "Drift stays bounded for NeuroKalman: drift = distance to the expert's position at the "
        "same decision (the paper's Fig. 4), Hard episodes, L1, mean over the episodes still "
        "flying; growth = mean drift over decisions 100-149 / over decisions 25-74. Holds if, "
        "per seed, growth(TravelUAV) - growth(NeuroKalman) has a 95% CI above 0 (NeuroKalman's "
        "drift grows less), does not hold if below 0, inconclusive otherwise (per localisation)."
    ),
}


def _ci(values: list[float]) -> tuple[float, float, float]:
    """Mean and the 95% t-interval half width across seeds (NaN-free values)."""
    v = np.asarray([x for x in values if x == x], dtype=np.float64)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    m = float(v.mean())
    if len(v) < 2:
        return m, float("nan"), len(v)
    half = T95.get(len(v) - 1, 1.96) * float(v.std(ddof=1)) / math.sqrt(len(v))
    return m, half, len(v)


def _verdict(values: list[float]) -> tuple[str, float, float]:
    m, h, _ = _ci(values)
    if h != h:
        return "inconclusive", m, h
    if m - h > 0:
        return "holds", m, h
    if m + h < 0:
        return "does not hold", m, h
    return "inconclusive", m, h


# -- work items (run in worker processes) -------------------------------------------------


def _train_job(job: dict[str, Any]) -> dict[str, Any]:
    from nkbench.train import TrainConfig, train

    out = Path(job["out"])
    if (out / "config.json").is_file():
        return {"tag": job["tag"], "seed": job["seed"], "seconds": 0.0, "reused": True}
    t0 = time.perf_counter()
    cfg = TrainConfig(
        model=job["model"],
        data=job["data"],
        out=out,
        steps=job["steps"],
        seed=job["seed"],
        window=job["window"],
        dagger_rounds=job["dagger_rounds"],
        dagger_episodes=job["dagger_episodes"],
        model_config=job["model_config"],
    )
    train(cfg)
    return {"tag": job["tag"], "seed": job["seed"], "seconds": time.perf_counter() - t0}


def _eval_job(job: dict[str, Any]) -> dict[str, Any]:
    from nkbench.eval import EvalConfig, evaluate

    out = Path(job["out"])
    if (out / "run.json").is_file() and (out / "episodes.parquet").is_file():
        return {**job, "seconds": 0.0, "reused": True}
    t0 = time.perf_counter()
    evaluate(
        EvalConfig(
            model=job["model"],
            data=Path(job["data"]),
            split="test_seen",
            out=out,
            level=job["level"],
            localization=job["loc"],
            checkpoint=None if job["checkpoint"] is None else Path(job["checkpoint"]),
            seed=job["seed"],
            episodes=job["episodes"],
            overwrite=True,
        )
    )
    return {**job, "seconds": time.perf_counter() - t0}


def _run_all(fn, jobs: list[dict[str, Any]], workers: int, label: str) -> list[dict[str, Any]]:
    done: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    if workers <= 1:
        for j in jobs:
            done.append(fn(j))
            print(f"  {label} {len(done)}/{len(jobs)} ({time.perf_counter() - t0:.0f} s)")
        return done
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        for r in ex.map(fn, jobs):
            done.append(r)
            print(
                f"  {label} {len(done)}/{len(jobs)} ({time.perf_counter() - t0:.0f} s)", flush=True
            )
    return done


# -- aggregation ---------------------------------------------------------------------------


def _run_metrics(run: Path) -> dict[str, Any]:
    eps = pd.read_parquet(run / "episodes.parquet")
    out: dict[str, Any] = {}
    for sub in SUBSETS:
        e = eps if sub == "full" else eps[eps["difficulty"] == sub]
        for m in METRICS:
            scale = 1.0 if m == "ne" else 100.0
            out[f"{m}_{sub}"] = float(e[m].mean() * scale) if len(e) else float("nan")
    out["stop_reasons"] = eps["stop_reason"].value_counts().to_dict()
    steps = pd.read_parquet(run / "steps.parquet", columns=["episode_index", "step", "ref_error"])
    hard = set(eps.loc[eps["difficulty"] == "hard", "episode_index"].tolist())
    s = steps[steps["episode_index"].isin(hard)]
    for name, (lo, hi) in DRIFT_WINDOWS.items():
        w = s[(s["step"] >= lo) & (s["step"] < hi)]["ref_error"]
        out[f"drift_{name}"] = float(w.mean()) if len(w) else float("nan")
        out[f"drift_{name}_n"] = int(w.shape[0])
    out["drift_growth"] = out["drift_late"] / out["drift_mid"] if out["drift_mid"] else float("nan")
    return out


def _fmt(m: float, h: float, digits: int = 1) -> str:
    if m != m:
        return "-"
    if h != h:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {h:.{digits}f}"


def aggregate(results: pd.DataFrame, seeds: list[int]) -> dict[str, Any]:
    """Across-seed means, CIs and verdicts from the per-run metrics table."""

    def vals(tag: str, loc: str, level: str, key: str) -> list[float]:
        r = results[(results.tag == tag) & (results.loc_ == loc) & (results.level == level)]
        return [float(r[r.seed == s][key].iloc[0]) for s in seeds if (r.seed == s).any()]

    def per_seed(tag_a: str, tag_b: str, loc: str, key: str, levels=LEVELS) -> list[float]:
        out = []
        for s in seeds:
            diffs = []
            for lv in levels:
                a = results[(results.tag == tag_a) & (results.loc_ == loc) & (results.level == lv)]
                b = results[(results.tag == tag_b) & (results.loc_ == loc) & (results.level == lv)]
                a, b = a[a.seed == s], b[b.seed == s]
                if len(a) and len(b):
                    diffs.append(float(a[key].iloc[0]) - float(b[key].iloc[0]))
            if diffs:
                out.append(float(np.mean(diffs)))
        return out

    verdicts: dict[str, Any] = {}
    for loc in LOCS:
        beats = per_seed("neurokalman", "traveluav", loc, "sr_full")
        gh = per_seed("neurokalman", "traveluav", loc, "sr_hard")
        ge = per_seed("neurokalman", "traveluav", loc, "sr_easy")
        growth = [h - e for h, e in zip(gh, ge, strict=False)]
        k01 = per_seed("neurokalman", "nk-k0.1", loc, "sr_full")
        nk_sr = [np.mean([x for lv in LEVELS for x in vals("neurokalman", loc, lv, "sr_full")])]
        k_sr = [np.mean([x for lv in LEVELS for x in vals("nk-k0.1", loc, lv, "sr_full")])]
        v_k, m_k, h_k = _verdict(k01)
        if v_k == "holds" and not (k_sr[0] < 0.5 * nk_sr[0]):
            v_k = "does not hold (degrades, no collapse)"
        drift = per_seed("traveluav", "neurokalman", loc, "drift_growth", levels=("L1",))
        verdicts[loc] = {
            "beats": (*_verdict(beats), beats),
            "hard_gap": (*_verdict(growth), growth),
            "k01": (v_k, m_k, h_k, k01, float(nk_sr[0]), float(k_sr[0])),
            "bounded": (*_verdict(drift), drift),
        }
    return verdicts


def write_markdown(results: pd.DataFrame, seeds: list[int], verdicts: dict, meta: dict) -> str:
    lines = [
        "# Drift study (measured by benchmarks/drift_study.py)",
        "",
        f"Dataset `{meta['data']}` (fingerprint {meta['fingerprint'][:16]}...), Test-Seen "
        f"({meta['episodes']} episodes), seeds {seeds}, closed loop, detector stop, `paper` "
        f"assistant. Training: {meta['train']}. "
        + (
            "Tables aggregated from the stored runs (--aggregate-only; the runs' own wall time "
            "is not recorded here)."
            if meta.get("aggregate_only")
            else f"Wall time {meta['seconds']:.0f} s."
        ),
        "Cells: across-seed mean ± 95% t-interval half width (n = number of seeds). SR in %.",
        "",
    ]
    labels = {**{k: v[2] for k, v in TRAINED.items()}, **UNTRAINED}
    order = ["random", "fixed", "cma", "traveluav", "neurokalman", "nk-mem0", "nk-k0.1", "expert"]
    for loc in LOCS:
        lines += [
            f"## SR, localisation `{loc}`",
            "",
            "| Level | Method | Full | Easy | Hard |",
            "|---|---|---:|---:|---:|",
        ]
        for level in LEVELS:
            for tag in order:
                r = results[(results.tag == tag) & (results.loc_ == loc) & (results.level == level)]
                if r.empty:
                    continue
                cells = [_fmt(*_ci(r[f"sr_{sub}"].tolist())[:2]) for sub in SUBSETS]
                lines.append(f"| {level} | {labels[tag]} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Other metrics (Full, mean over seeds)",
        "",
        "| Loc | Level | Method | NE (m) | OSR | SPL | drift 25-74 (m) | drift 100-149 (m) |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for loc in LOCS:
        for level in LEVELS:
            for tag in order:
                r = results[(results.tag == tag) & (results.loc_ == loc) & (results.level == level)]
                if r.empty:
                    continue
                c = [
                    _fmt(*_ci(r[k].tolist())[:2])
                    for k in ("ne_full", "osr_full", "spl_full", "drift_mid", "drift_late")
                ]
                lines.append(f"| {loc} | {level} | {labels[tag]} | " + " | ".join(c) + " |")
    lines += ["", "## Endings (episodes per stop_reason, summed over seeds and levels)", ""]
    for loc in LOCS:
        for tag in order:
            r = results[(results.tag == tag) & (results.loc_ == loc)]
            if r.empty:
                continue
            tot: dict[str, int] = {}
            for d in r["stop_reasons"]:
                for k, v in d.items():
                    tot[k] = tot.get(k, 0) + int(v)
            cells = ", ".join(f"{k} {v}" for k, v in sorted(tot.items(), key=lambda kv: -kv[1]))
            lines.append(f"- {loc}, {labels[tag]}: {cells}")
    lines += ["", "## Verdicts on the paper's findings", ""]
    names = {
        "beats": "NeuroKalman beats the step-wise baseline",
        "hard_gap": "The gap grows on Hard",
        "k01": "K = 0.1 collapses",
        "bounded": "Drift stays bounded for NeuroKalman",
    }
    for key, title in names.items():
        lines.append(f"- **{title}**. Rule: {RULES[key]}")
        for loc in LOCS:
            v = verdicts[loc][key]
            per = ", ".join(f"{x:+.2f}" for x in v[3])
            extra = ""
            if key == "k01":
                extra = f"; mean SR NeuroKalman {v[4]:.1f} vs K=0.1 {v[5]:.1f}"
            lines.append(
                f"  - {loc}: **{v[0]}** (mean {v[1]:+.2f} ± {v[2]:.2f}; per seed {per}{extra})"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("study"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=None, help="Test-Seen episodes (default all)")
    ap.add_argument("--window", type=int, default=40)
    ap.add_argument("--dagger-rounds", type=int, default=2)
    ap.add_argument("--dagger-episodes", type=int, default=96)
    ap.add_argument(
        "--steps",
        nargs="+",
        default=["cma=300", "traveluav=300", "neurokalman=300"],
        help="optimiser steps per model (the NeuroKalman controls use neurokalman's)",
    )
    ap.add_argument("--aggregate-only", action="store_true")
    args = ap.parse_args()
    from nkbench.dataset import Dataset

    ds = Dataset(args.data)
    steps = {k: int(v) for k, v in (s.split("=") for s in args.steps)}
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    train_jobs, eval_jobs = [], []
    for seed in args.seeds:
        for tag, (model, mcfg, _) in TRAINED.items():
            ck = args.out / "checkpoints" / f"{tag}-s{seed}"
            train_jobs.append(
                dict(
                    tag=tag,
                    seed=seed,
                    model=model,
                    model_config=mcfg,
                    out=str(ck),
                    data=str(args.data),
                    steps=steps[model],
                    window=args.window,
                    dagger_rounds=args.dagger_rounds,
                    dagger_episodes=args.dagger_episodes,
                )
            )
            for loc in LOCS:
                for level in LEVELS:
                    eval_jobs.append(
                        dict(
                            tag=tag,
                            seed=seed,
                            model=model,
                            checkpoint=str(ck),
                            loc=loc,
                            level=level,
                            data=str(args.data),
                            episodes=args.episodes,
                            out=str(args.out / "runs" / f"{tag}-s{seed}-{loc}-{level}"),
                        )
                    )
        for tag in UNTRAINED:
            for loc in LOCS:
                eval_jobs.append(
                    dict(
                        tag=tag,
                        seed=seed,
                        model=tag,
                        checkpoint=None,
                        loc=loc,
                        level="L1",
                        data=str(args.data),
                        episodes=args.episodes,
                        out=str(args.out / "runs" / f"{tag}-s{seed}-{loc}-L1"),
                    )
                )
    timings: dict[str, Any] = {}
    if not args.aggregate_only:
        print(f"training {len(train_jobs)} models on {args.jobs} workers")
        tr = _run_all(_train_job, train_jobs, args.jobs, "train")
        timings["train"] = tr
        print(f"evaluating {len(eval_jobs)} runs")
        ev = _run_all(_eval_job, eval_jobs, args.jobs, "eval")
        timings["eval_seconds"] = sum(e["seconds"] for e in ev)
    rows = []
    for j in eval_jobs:
        run = Path(j["out"])
        if not (run / "episodes.parquet").is_file():
            continue
        rows.append(
            {
                "tag": j["tag"],
                "seed": j["seed"],
                "loc_": j["loc"],
                "level": j["level"],
                **_run_metrics(run),
            }
        )
    results = pd.DataFrame(rows)
    verdicts = aggregate(results, args.seeds)
    n_eps = int(len(pd.read_parquet(Path(eval_jobs[0]["out"]) / "episodes.parquet")))
    meta = {
        "data": str(args.data),
        "fingerprint": ds.fingerprint,
        "episodes": n_eps,
        "train": (
            f"steps {steps}, window {args.window}, DAgger {args.dagger_rounds} rounds x "
            f"{args.dagger_episodes} episodes, levels drawn per episode, default noise"
        ),
        "seconds": time.perf_counter() - t0,
        "aggregate_only": args.aggregate_only,
    }
    md = write_markdown(results, args.seeds, verdicts, meta)
    (args.out / "STUDY.md").write_text(md)
    (args.out / "study.json").write_text(
        json.dumps(
            {
                "meta": meta,
                "rules": RULES,
                "results": results.to_dict("records"),
                "verdicts": verdicts,
                "timings": timings,
            },
            indent=1,
            default=str,
        )
    )
    print(md)


if __name__ == "__main__":
    main()
