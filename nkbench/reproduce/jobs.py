"""A plan expanded into a graph of jobs: synth -> train -> eval -> report -> findings.

Each job's identity is the sha256 of its kind, its resolved configuration and the identities
(fingerprints) of its inputs: a job input is referenced as ``{"job": <id>}`` inside the
configuration, so the hash covers everything upstream, and an existing dataset directory is
referenced by its content fingerprint. Changing one setting changes the ids of the jobs that
depend on it and of no other job, so a rerun recomputes exactly those.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from nkbench._version import __version__
from nkbench.reproduce.kinds import KINDS
from nkbench.reproduce.plan_checks import check_seed_count
from nkbench.reproduce.plan_types import (
    MAX_SEEDS,  # noqa: F401  (re-exported: callers read jobs.MAX_SEEDS)
    SPLITS,
    EvalGrid,
    Plan,
    PlanError,
    Variant,
)
from nkbench.train.config import TrainConfig


@dataclass(frozen=True)
class Job:
    """One unit of work.

    Attributes:
        id: 16 hex digits of the identity hash (the job directory's name).
        kind: ``synth``, ``train``, ``eval``, ``report`` (one seed's leaderboards) or
            ``findings`` (the claims across seeds).
        name: Human-readable label (``train neurokalman seed=0``).
        config: Resolved settings; inputs appear as ``{"job": id}``.
        deps: Ids of the jobs whose outputs this one reads.
        resources: ``num_cpus`` / ``num_gpus`` a backend reserves for it.
        units: Sizes the cost estimate scales with (episodes, steps, ...).
    """

    id: str
    kind: str
    name: str
    config: dict[str, Any]
    deps: tuple[str, ...]
    resources: dict[str, float] = field(default_factory=dict)
    units: dict[str, float] = field(default_factory=dict)

    @property
    def dir(self) -> str:
        """The job directory relative to the store root."""
        return f"jobs/{self.kind}/{self.id}"

    @property
    def output(self) -> str:
        """The job's output directory relative to the store root."""
        return f"{self.dir}/{KINDS[self.kind].output}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "name": self.name,
            "config": self.config,
            "deps": list(self.deps),
            "resources": self.resources,
            "units": self.units,
            "output": self.output,
        }


# TrainConfig's defaults (what a train job gets for a key its plan does not set).
_TRAIN = {f.name: f.default for f in dataclasses.fields(TrainConfig)}


def job_id(kind: str, config: dict[str, Any]) -> str:
    """Identity hash of a job: kind, resolved config (input ids inside) and nkbench version."""
    blob = json.dumps(
        {"kind": kind, "config": config, "nkbench": __version__}, sort_keys=True, default=str
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _refs(obj: Any) -> list[str]:
    """Ids referenced as ``{"job": id}`` anywhere inside ``obj``."""
    if isinstance(obj, dict):
        if set(obj) == {"job"}:
            return [str(obj["job"])]
        return [r for v in obj.values() for r in _refs(v)]
    if isinstance(obj, list):
        return [r for v in obj for r in _refs(v)]
    return []


@dataclass
class JobGraph:
    """Jobs in a valid execution order (every job after its inputs)."""

    jobs: list[Job]

    def by_id(self) -> dict[str, Job]:
        return {j.id: j for j in self.jobs}

    def final(self) -> Job:
        """The findings job (it depends on every eval and report)."""
        return next(j for j in self.jobs if j.kind == "findings")

    def dependents(self, job_id_: str) -> set[str]:
        """Ids of every job downstream of ``job_id_``."""
        out: set[str] = set()
        frontier = {job_id_}
        while frontier:
            nxt = {j.id for j in self.jobs if set(j.deps) & frontier} - out
            out |= nxt
            frontier = nxt
        return out


# Bounds of one plan (MAX_SEEDS beside the plan's other checks): far beyond the paper's
# protocol (paper.toml) and small enough that expanding, hashing and printing the graph takes
# seconds and megabytes, not minutes and GB.
MAX_JOBS = 20_000


class _Builder:
    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.jobs: dict[str, Job] = {}

    def add(self, kind: str, name: str, config: dict[str, Any], units: dict[str, float]) -> str:
        jid = job_id(kind, config)
        if jid not in self.jobs and len(self.jobs) >= MAX_JOBS:
            raise PlanError(
                f"{self.plan.path}: the plan expands to more than {MAX_JOBS} jobs; split it "
                "into several plans (fewer seeds, variants, levels or splits each)"
            )
        if jid not in self.jobs:  # the same work asked for twice (e.g. a shared eval) runs once
            res = dict(self.plan.resources[kind])
            if kind == "train" and config.get("num_gpus"):
                res["num_gpus"] = float(config["num_gpus"])
            self.jobs[jid] = Job(
                jid, kind, name, config, tuple(dict.fromkeys(_refs(config))), res, units
            )
        return jid


def _validation_episodes(
    sets: dict[str, Any], steps: int, dagger: int, sizes: dict[str, int], wraps: bool
) -> float:
    """Validation episodes a training job flies (selection points x subset size; the
    TrainConfig defaults unless the plan's sets change them; 0 without the split, and for a
    wrapper, which like its DAgger rounds has none of its own)."""
    every = int(sets.get("val_every", _TRAIN["val_every"]))
    n_val = min(
        int(sets.get("val_episodes", _TRAIN["val_episodes"])),
        sizes.get(str(sets.get("val_split", _TRAIN["val_split"])), 0),
    )
    if every <= 0 or n_val <= 0 or steps <= 0 or wraps:
        return 0.0
    return float((dagger + 1 + steps // every) * n_val)  # an upper bound of the points


def _split_sizes(plan: Plan) -> dict[str, int]:
    if "preset" in plan.dataset:
        from nkbench.synth.presets import get_preset

        return dict(get_preset(plan.dataset["preset"]).counts)
    from nkbench.dataset import read_info

    info = read_info(plan.dataset["path"])
    out: dict[str, int] = {}
    for split, v in (info.get("splits") or {}).items():
        out[split] = int(v.get("episodes", 0)) if isinstance(v, dict) else int(v)
    return out


def _train_steps(v: Variant, n_episodes: int) -> int:
    from nkbench.models import registered_model

    t = v.train
    assert t is not None
    if t.steps is not None:
        return t.steps
    if t.epochs is not None:
        return max(1, -(-int(t.epochs * n_episodes) // max(t.batch_size, 1)))
    cls = registered_model(v.model)
    steps = getattr(cls, "default_train_steps", 600)
    return int(steps) if isinstance(steps, int) else 600


def _levels_for(v: Variant, split: str, grid: EvalGrid) -> tuple[str, ...]:
    levels = grid.unseen_levels if split.startswith("test_unseen") else grid.levels
    if v.levels is not None:
        levels = tuple(lv for lv in levels if lv in v.levels)
    return levels


def expand_plan(plan: Plan) -> JobGraph:
    """The plan's jobs in execution order (synth, then training in init order, evals, report)."""
    check_seed_count(len(plan.seeds), plan.path)  # a Plan built directly, not read by parse_plan
    b = _Builder(plan)
    sizes = _split_sizes(plan)
    data_ref = _data_ref(b, plan, sizes)
    order = _train_order(plan)
    runs: list[dict[str, Any]] = []
    for seed in plan.seeds:
        ckpts = _train_jobs(b, plan, order, seed, data_ref, sizes)
        runs += _eval_jobs(b, plan, seed, ckpts, data_ref, sizes)
    # One record per eval job (the same job may be asked for by two grids).
    seen: set[str] = set()
    uniq = []
    for r in runs:
        key = json.dumps(r, sort_keys=True)
        if key not in seen:
            seen.add(key)
            uniq.append(r)
    reports = _report_jobs(b, plan, uniq)
    b.add(
        "findings",
        "findings",
        {
            "plan_name": plan.name,
            "runs": uniq,
            "seeds": list(plan.seeds),
            "roles": plan.roles,
            "ablations": None
            if plan.ablations is None
            else {
                "base": plan.ablations.base,
                "values": {k: list(v) for k, v in plan.ablations.values.items()},
            },
            "reports": reports,
        },
        {"runs": float(len(uniq))},
    )
    return JobGraph(list(b.jobs.values()))


def _data_ref(b: _Builder, plan: Plan, sizes: dict[str, int]) -> dict[str, Any]:
    """The plan's dataset as jobs reference it: its synth job, or a directory by content."""
    if "preset" in plan.dataset:
        return {
            "job": b.add(
                "synth",
                f"synth {plan.dataset['preset']} seed={plan.dataset['seed']}",
                {"preset": plan.dataset["preset"], "seed": plan.dataset["seed"]},
                {"episodes": float(sum(sizes.values()))},
            )
        }
    from nkbench.dataset import read_info

    info = read_info(plan.dataset["path"])
    return {"path": plan.dataset["path"], "fingerprint": info.get("fingerprint")}


def _train_jobs(
    b: _Builder,
    plan: Plan,
    order: list[Variant],
    seed: int,
    data_ref: dict[str, Any],
    sizes: dict[str, int],
) -> dict[tuple[str, int], str]:
    """One seed's training jobs; the checkpoint job of each (variant, subset seed)."""
    from nkbench.models import model_class

    n_train = sizes.get("train", 0)
    ckpts: dict[tuple[str, int], str] = {}
    for v in order:
        t = v.train
        assert t is not None
        for ss in t.subset_seeds:
            init_ref = None
            if t.init is not None:
                src = plan.variants[t.init]
                assert src.train is not None
                init_ref = {"job": ckpts[(t.init, src.train.subset_seeds[0])]}
            n_sub = max(1, round(t.fraction * n_train)) if n_train else 0
            steps = _train_steps(v, n_sub)
            sets = {**v.model_config, **t.sets}
            cfg = {
                "model": v.model,
                "label": v.label,
                "data": data_ref,
                "init": init_ref,
                "fraction": t.fraction,
                "subset_seed": ss if t.fraction < 1.0 else 0,
                "seed": seed,
                "steps": t.steps,
                "epochs": t.epochs,
                "batch_size": t.batch_size,
                "lr": t.lr,
                "sets": sets,
                "device": t.device,
                "num_gpus": t.num_gpus,
            }
            # A wrapper (its card says so) trains only what it wraps: no DAgger rounds of its own.
            wraps = bool(getattr(model_class(v.model).card, "wraps", False))
            dagger = 0 if wraps else int(sets.get("dagger_rounds", _TRAIN["dagger_rounds"]))
            val_eps = _validation_episodes(sets, steps, dagger, sizes, wraps)
            name = f"train {v.name} seed={seed}" + (
                f" subset={ss}" if len(t.subset_seeds) > 1 else ""
            )
            ckpts[(v.name, ss)] = b.add(
                "train",
                name,
                cfg,
                {
                    "steps": float(steps),
                    "batch_size": float(t.batch_size),
                    "episodes": float(n_sub),
                    "data_episodes": float(n_train),
                    "window": float(sets.get("window") or 0),
                    "dagger_episodes": float(
                        dagger
                        * min(int(sets.get("dagger_episodes", _TRAIN["dagger_episodes"])), n_sub)
                    ),
                    "val_episodes": val_eps,
                    "model": v.model,  # type: ignore[dict-item]
                },
            )
    return ckpts


def _eval_jobs(
    b: _Builder,
    plan: Plan,
    seed: int,
    ckpts: dict[tuple[str, int], str],
    data_ref: dict[str, Any],
    sizes: dict[str, int],
) -> list[dict[str, Any]]:
    """One seed's eval jobs; the findings' record of each run asked for (in order)."""
    runs: list[dict[str, Any]] = []
    for v, grid, mode in _eval_cells(plan):
        subset_seeds = v.train.subset_seeds if v.train is not None else (0,)
        for ss in subset_seeds:
            ck = None if v.train is None else {"job": ckpts[(v.name, ss)]}
            splits = grid.splits
            if v.splits is not None and grid is plan.grid:
                splits = tuple(sp for sp in splits if sp in v.splits)
            for split in splits:
                levels = ("L1",) if mode == "teacher-forced" else _levels_for(v, split, grid)
                for level in levels:
                    cfg = {
                        "model": v.model,
                        "checkpoint": ck,
                        "data": data_ref,
                        "split": split,
                        "level": level,
                        "mode": mode,
                        "localization": grid.localization if mode == "closed-loop" else "gps",
                        "stop": grid.stop if mode == "closed-loop" else "model",
                        "assistant": grid.assistant,
                        "seed": seed,
                        "episodes": grid.episodes,
                        "max_steps": grid.max_steps,
                        "model_config": v.model_config if v.train is None else None,
                    }
                    n_eps = sizes.get(split, 0)
                    if grid.episodes is not None:
                        n_eps = min(n_eps, grid.episodes)
                    tag = "tf" if mode == "teacher-forced" else cfg["localization"]
                    name = f"eval {v.name} {split} {level} {tag} seed={seed}" + (
                        f" subset={ss}" if len(subset_seeds) > 1 else ""
                    )
                    jid = b.add(
                        "eval",
                        name,
                        cfg,
                        {
                            "episodes": float(n_eps),
                            "max_steps": float(grid.max_steps or 0),
                            "mode": mode,
                            "model": v.model,  # type: ignore[dict-item]
                        },  # type: ignore[dict-item]
                    )
                    runs.append(
                        {
                            "run": {"job": jid},
                            "variant": v.name,
                            "seed": seed,
                            "subset_seed": ss,
                            "split": split,
                            "level": level,
                            "mode": mode,
                            "localization": cfg["localization"],
                            "stop": cfg["stop"],
                        }
                    )
    return runs


def _report_jobs(b: _Builder, plan: Plan, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One report job per seed over its runs; the reference of each by seed."""
    report_opts = {
        "paper_rows": bool(plan.report.get("paper_rows", True)),
        "figures": bool(plan.report.get("figures", True)),
        "ci": bool(plan.report.get("ci", True)),
    }
    reports: dict[str, Any] = {}
    by_seed: dict[int, dict[str, None]] = {seed: {} for seed in plan.seeds}
    for r in runs:  # one pass, not one per seed: expansion stays linear in the seeds
        by_seed[r["seed"]][r["run"]["job"]] = None
    for seed in plan.seeds:
        refs = list(by_seed[seed])
        reports[str(seed)] = {
            "job": b.add(
                "report",
                f"report seed={seed}",
                {"runs": [{"job": r} for r in refs], "seed": seed, **report_opts},
                {"runs": float(len(refs))},
            )
        }
    return reports


def _train_order(plan: Plan) -> list[Variant]:
    """Trained variants, every one after the variant it is initialised from."""
    out: list[Variant] = []
    done: set[str] = set()

    def visit(v: Variant) -> None:
        if v.name in done or v.train is None:
            return
        if v.train.init is not None:
            visit(plan.variants[v.train.init])
        done.add(v.name)
        out.append(v)

    for v in plan.variants.values():
        visit(v)
    return out


def _eval_cells(plan: Plan) -> list[tuple[Variant, EvalGrid, str]]:
    """(variant, grid, mode) triples of every evaluation the plan asks for."""
    cells: list[tuple[Variant, EvalGrid, str]] = []
    for v in plan.variants.values():
        if v.grid == "main":
            cells.append((v, plan.grid, plan.grid.mode))
            if v.train is not None and v.teacher_forced and plan.teacher_forced_splits:
                tf = EvalGrid(
                    levels=("L1",),
                    splits=plan.teacher_forced_splits,
                    unseen_levels=("L1",),
                    mode="teacher-forced",
                    assistant=plan.grid.assistant,
                    episodes=plan.grid.episodes,
                    max_steps=plan.grid.max_steps,
                )
                cells.append((v, tf, "teacher-forced"))
    if plan.ablations is not None:
        base = plan.variants[plan.ablations.base]
        cells.append((base, plan.ablations.grid, plan.ablations.grid.mode))
        for v in plan.variants.values():
            if v.grid == "ablation":
                cells.append((v, plan.ablations.grid, plan.ablations.grid.mode))
    if plan.drift is not None:
        for name in plan.drift.variants:
            cells.append((plan.variants[name], plan.drift.grid, plan.drift.grid.mode))
    for _v, grid, _ in cells:
        for split in grid.splits:
            if split not in SPLITS:
                raise PlanError(f"{plan.path}: unknown split {split!r}")
    return cells
