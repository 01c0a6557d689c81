"""Reproduce plans: one TOML file declaring the paper's whole protocol (data_specs/reproduce.md).

A plan names the dataset, the model *variants* (a registry model with its training protocol:
100% training, fine-tuning from another variant's checkpoint on a fraction, a fraction over
several subset seeds, or untrained), the evaluation grid, the ablations of one base variant,
the drift evaluation, the findings' roles and the list of seeds. :func:`load_plan` parses and
validates it; every problem is one ``PlanError`` line naming the file and the key. What it
returns is in :mod:`nkbench.reproduce.plan_types`, the value checks in
:mod:`nkbench.reproduce.plan_checks`.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

from nkbench.errors import NkbenchError
from nkbench.reproduce.kinds import KINDS
from nkbench.reproduce.plan_checks import (
    ablation_config,
    ablation_dims,
    ablation_name,
    check_acyclic,
    check_seed_count,
    check_seeds,
    check_variant,
    checked_choices,
    config_field,
    gpu_count,
    plan_error,
    refuse_unknown,
    subtable,
    typed_value,
)
from nkbench.reproduce.plan_types import (
    DEFAULT_ROLES,
    SPLITS,
    Ablations,
    Drift,
    EvalGrid,
    Plan,
    PlanError,
    TrainSpec,
    Variant,
)
from nkbench.train.config import TrainConfig

# The evaluation settings a plan may name are the eval engine's own.
from nkbench.vocab import ASSISTANTS, LEVELS, LOCALIZATIONS, MODES
from nkbench.vocab import STOP_POLICIES as STOPS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def _grid(d: dict[str, Any], base: EvalGrid, path: Path, where: str) -> EvalGrid:
    known = {
        "levels",
        "splits",
        "unseen_levels",
        "mode",
        "localization",
        "stop",
        "assistant",
        "episodes",
        "max_steps",
    }
    refuse_unknown(d, known, path, where)
    from nkbench.eval.config import EvalConfig
    from nkbench.sim.kinematic import SimConfig

    episodes = config_field(d, "episodes", EvalConfig, "episodes", base.episodes, path, where)
    max_steps = config_field(d, "max_steps", SimConfig, "max_steps", base.max_steps, path, where)
    return EvalGrid(
        levels=checked_choices(d["levels"], LEVELS, path, f"{where}.levels")
        if "levels" in d
        else base.levels,
        splits=checked_choices(d["splits"], SPLITS, path, f"{where}.splits")
        if "splits" in d
        else base.splits,
        unseen_levels=checked_choices(d["unseen_levels"], LEVELS, path, f"{where}.unseen_levels")
        if "unseen_levels" in d
        else base.unseen_levels,
        mode=checked_choices(d.get("mode", base.mode), MODES, path, f"{where}.mode")[0],
        localization=checked_choices(
            d.get("localization", base.localization), LOCALIZATIONS, path, f"{where}.localization"
        )[0],
        stop=checked_choices(d.get("stop", base.stop), STOPS, path, f"{where}.stop")[0],
        assistant=checked_choices(
            d.get("assistant", base.assistant), ASSISTANTS, path, f"{where}.assistant"
        )[0],
        episodes=episodes,
        max_steps=max_steps,
    )


def _train(d: dict[str, Any], defaults: dict[str, Any], path: Path, where: str) -> TrainSpec:
    known = {
        "steps",
        "epochs",
        "batch_size",
        "lr",
        "fraction",
        "subset_seeds",
        "init",
        "set",
        "device",
        "num_gpus",
    }
    refuse_unknown(d, known, path, where)
    merged = {**defaults, **d}
    sets = {
        **subtable(defaults, "set", path, "train.set"),
        **subtable(d, "set", path, f"{where}.set"),
    }
    steps = config_field(merged, "steps", TrainConfig, "steps", None, path, where)
    epochs = config_field(merged, "epochs", TrainConfig, "epochs", None, path, where)
    if "steps" in d and "epochs" not in d:
        epochs = None  # a variant's own steps win over the defaults' epochs
    if "epochs" in d and "steps" not in d:
        steps = None
    fraction = float(config_field(merged, "fraction", TrainConfig, "fraction", 1.0, path, where))
    if not 0.0 < fraction <= 1.0:
        raise plan_error(path, f"{where}.fraction", f"must lie in (0, 1], not {fraction}")
    subset_seeds = typed_value(merged, "subset_seeds", list, [0], path, where)
    if not subset_seeds:
        raise plan_error(path, f"{where}.subset_seeds", "expected a non-empty list of integers")
    check_seeds(subset_seeds, path, f"{where}.subset_seeds")
    if fraction >= 1.0 and len(subset_seeds) > 1:
        raise plan_error(path, f"{where}.subset_seeds", "several subset seeds need fraction < 1")
    if not isinstance(sets, dict):
        raise plan_error(path, f"{where}.set", "expected a table of key = value")
    return TrainSpec(
        steps=steps,
        epochs=None if epochs is None else float(epochs),
        batch_size=int(
            config_field(merged, "batch_size", TrainConfig, "batch_size", 32, path, where)
        ),
        lr=float(config_field(merged, "lr", TrainConfig, "lr", 1e-3, path, where)),
        fraction=fraction,
        subset_seeds=tuple(subset_seeds),
        init=typed_value(merged, "init", str, None, path, where),
        sets=sets,
        device=config_field(merged, "device", TrainConfig, "device", "cpu", path, where),
        num_gpus=gpu_count(merged, path, where),
    )


# The top-level keys of a plan (data_specs/reproduce.md).
_PLAN_KEYS = {
    "name",
    "description",
    "seeds",
    "dataset",
    "train",
    "variants",
    "eval",
    "ablations",
    "drift",
    "findings",
    "report",
    "resources",
}
_VARIANT_KEYS = {"name", "model", "label", "train", "levels", "splits", "teacher_forced", "set"}


def parse_plan(raw: dict[str, Any], path: Path) -> Plan:
    """Validate a plan's TOML table (see data_specs/reproduce.md) into a :class:`Plan`.

    The sections are read in order of dependence, and a plan's first problem is the one
    reported: seeds, dataset, training defaults, the eval grid, variants, ablations (which
    add their variants), drift, findings roles, report and resources.
    """
    refuse_unknown(raw, _PLAN_KEYS, path, "plan")
    seeds = _plan_seeds(raw, path)
    dataset = _dataset(raw, path)
    train_defaults = subtable(raw, "train", path, "train")
    _train(train_defaults, {}, path, "train")  # validates the defaults on their own
    eval_raw = subtable(raw, "eval", path, "eval")
    tf = eval_raw.get("teacher_forced_splits", ["test_seen"])
    tf_splits = (
        () if tf in (False, []) else checked_choices(tf, SPLITS, path, "eval.teacher_forced_splits")
    )
    grid_raw = {k: v for k, v in eval_raw.items() if k != "teacher_forced_splits"}
    grid = _grid(grid_raw, EvalGrid(), path, "eval")
    variants = _variants(raw, train_defaults, path)
    ablations = _ablations(raw, variants, grid, path)
    drift = _drift(raw, variants, grid, path)
    roles = _roles(raw, path)
    report = _report(raw, path)
    resources = _resources(raw, path)
    return Plan(
        path=path,
        name=str(raw.get("name", path.stem)),
        description=str(raw.get("description", "")),
        seeds=tuple(seeds),
        dataset=dataset,
        variants=variants,
        grid=grid,
        teacher_forced_splits=tf_splits,
        ablations=ablations,
        drift=drift,
        roles=roles,
        report=report,
        resources=resources,
        raw=raw,
    )


def _plan_seeds(raw: dict[str, Any], path: Path) -> list[Any]:
    seeds = raw.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds:
        raise plan_error(path, "seeds", "expected a non-empty list of integers")
    check_seed_count(len(seeds), path)  # before each seed is checked: 200,000 of them take seconds
    check_seeds(seeds, path, "seeds")
    if len(set(seeds)) != len(seeds):
        raise plan_error(path, "seeds", "repeated seed")
    return seeds


def _dataset(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    """``[dataset]``: a synth preset and seed, or a dataset directory (relative to the plan)."""
    ds = raw.get("dataset")
    if not isinstance(ds, dict):
        raise plan_error(path, "dataset", "missing [dataset] table (preset = ... or path = ...)")
    refuse_unknown(ds, {"preset", "seed", "path"}, path, "dataset")
    if ("preset" in ds) == ("path" in ds):
        raise plan_error(path, "dataset", "give exactly one of preset or path")
    if "preset" in ds:
        from nkbench.synth.presets import PRESETS

        if typed_value(ds, "preset", str, None, path, "dataset") not in PRESETS:
            raise plan_error(
                path, "dataset.preset", f"unknown {ds['preset']!r}; use {', '.join(PRESETS)}"
            )
        check_seeds([typed_value(ds, "seed", int, 0, path, "dataset")], path, "dataset.seed")
        return {
            "preset": ds["preset"],
            "seed": int(typed_value(ds, "seed", int, 0, path, "dataset")),
        }
    p = Path(typed_value(ds, "path", str, None, path, "dataset"))
    if not p.is_absolute():
        p = (path.parent / p).resolve()
    return {"path": str(p)}


def _variants(
    raw: dict[str, Any], train_defaults: dict[str, Any], path: Path
) -> dict[str, Variant]:
    """``[[variants]]`` by name, their ``train.init`` references checked."""
    from nkbench.models import registered_model

    variants: dict[str, Variant] = {}
    vlist = raw.get("variants")
    if not isinstance(vlist, list) or not vlist:
        raise plan_error(path, "variants", "expected at least one [[variants]] table")
    for i, v in enumerate(vlist):
        where = f"variants[{i}]"
        if not isinstance(v, dict):
            raise plan_error(path, where, "expected a table")
        refuse_unknown(v, _VARIANT_KEYS, path, where)
        name = typed_value(v, "name", str, None, path, where)
        model = typed_value(v, "model", str, None, path, where)
        if not name or not model:
            raise plan_error(path, where, "name and model are required")
        if "@" in name or "/" in name:
            raise plan_error(path, f"{where}.name", "must not contain '@' or '/'")
        if name in variants:
            raise plan_error(path, f"{where}.name", f"variant {name!r} is defined twice")
        try:  # a plan is a file: it names registered models only, never an import spec
            registered_model(model)
        except NkbenchError as e:
            raise plan_error(path, f"{where}.model", str(e)) from None
        train = v.get("train")
        if train is not None and not isinstance(train, dict):
            raise plan_error(
                path, f"{where}.train", "expected a table (or leave it out: untrained)"
            )
        variants[name] = Variant(
            name=name,
            model=model,
            label=typed_value(v, "label", str, None, path, where),
            train=None if train is None else _train(train, train_defaults, path, f"{where}.train"),
            levels=checked_choices(v["levels"], LEVELS, path, f"{where}.levels")
            if "levels" in v
            else None,
            splits=checked_choices(v["splits"], SPLITS, path, f"{where}.splits")
            if "splits" in v
            else None,
            teacher_forced=bool(typed_value(v, "teacher_forced", bool, True, path, where)),
            model_config=dict(typed_value(v, "set", dict, {}, path, where)),
        )
        check_variant(variants[name], path, where, f"{where}.set")
    for v in variants.values():
        init = v.train.init if v.train else None
        if init is not None:
            if init not in variants:
                raise plan_error(path, f"variant {v.name}.train.init", f"no variant named {init!r}")
            src = variants[init]
            if src.train is None:
                raise plan_error(path, f"variant {v.name}.train.init", f"{init!r} is not trained")
            if src.train.fraction < 1.0 and len(src.train.subset_seeds) > 1:
                raise plan_error(
                    path, f"variant {v.name}.train.init", f"{init!r} has several subset seeds"
                )
    check_acyclic(variants, path)
    return variants


def _ablations(
    raw: dict[str, Any], variants: dict[str, Variant], grid: EvalGrid, path: Path
) -> Ablations | None:
    """``[ablations]``: one setting of the base variant varied at a time; adds a variant per
    value to ``variants``. Their grid defaults to the main grid's protocol at L1, Test-Seen."""
    if "ablations" not in raw:
        return None
    a = subtable(raw, "ablations", path, "ablations")
    base = typed_value(a, "base", str, "neurokalman", path, "ablations")
    if base not in variants:
        raise plan_error(path, "ablations.base", f"no variant named {base!r}")
    dims = ablation_dims(variants[base].model)
    refuse_unknown(a, {"base", *dims, "eval"}, path, "ablations")
    values: dict[str, tuple[Any, ...]] = {}
    for dim in dims:
        if dim in a:
            vals = a[dim]
            if not isinstance(vals, list) or not vals:
                raise plan_error(path, f"ablations.{dim}", "expected a non-empty list")
            values[dim] = tuple(vals)
    agrid = _grid(
        subtable(a, "eval", path, "ablations.eval"),
        dataclasses.replace(grid, levels=("L1",), splits=("test_seen",), unseen_levels=("L1",)),
        path,
        "ablations.eval",
    )
    bv = variants[base]
    for dim, vals in values.items():
        for i, val in enumerate(vals):
            vname = ablation_name(base, dim, val)
            variants[vname] = Variant(
                name=vname,
                model=bv.model,
                label=bv.label,
                train=bv.train
                if bv.train is None
                else TrainSpec(**{**bv.train.__dict__, "sets": dict(bv.train.sets)}),
                teacher_forced=False,
                model_config={**bv.model_config, **ablation_config(dim, val, bv.model)},
                ablation=(dim, val),
                grid="ablation",
            )
            check_variant(variants[vname], path, f"ablations.{dim}[{i}]", f"ablations.{dim}[{i}]")
    return Ablations(base, values, agrid)


def _drift(
    raw: dict[str, Any], variants: dict[str, Variant], grid: EvalGrid, path: Path
) -> Drift | None:
    """``[drift]``: variants flown on drifting odometry (closed loop, L1, Test-Seen unless
    the table says otherwise)."""
    if "drift" not in raw:
        return None
    d = subtable(raw, "drift", path, "drift")
    names = d.get("variants")
    if not isinstance(names, list) or not names:
        raise plan_error(path, "drift.variants", "expected a non-empty list of variant names")
    for n in names:
        if not isinstance(n, str) or n not in variants:
            raise plan_error(path, "drift.variants", f"no variant named {n!r}")
    dgrid = _grid(
        {k: v for k, v in d.items() if k != "variants"},
        dataclasses.replace(
            grid,
            levels=("L1",),
            splits=("test_seen",),
            unseen_levels=("L1",),
            mode="closed-loop",
            localization="odometry",
        ),
        path,
        "drift",
    )
    return Drift(tuple(names), dgrid)


def _roles(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    roles = {**DEFAULT_ROLES, **subtable(raw, "findings", path, "findings")}
    refuse_unknown(roles, set(DEFAULT_ROLES), path, "findings")
    for role, default in DEFAULT_ROLES.items():
        if role in raw.get("findings", {}):
            typed_value(roles, role, type(default), None, path, "findings")
    return roles


def _report(raw: dict[str, Any], path: Path) -> dict[str, Any]:
    report = dict(subtable(raw, "report", path, "report"))
    refuse_unknown(report, {"paper_rows", "figures", "ci"}, path, "report")
    for key in report:
        typed_value(report, key, bool, None, path, "report")
    return report


def _resources(raw: dict[str, Any], path: Path) -> dict[str, dict[str, float]]:
    """``[resources.<kind>]``: the CPUs and GPUs a backend reserves for each job kind."""
    resources = subtable(raw, "resources", path, "resources")
    refuse_unknown(resources, set(KINDS), path, "resources")
    res: dict[str, dict[str, float]] = {}
    for kind in KINDS:
        r = subtable(resources, kind, path, f"resources.{kind}")
        refuse_unknown(r, {"num_cpus", "num_gpus"}, path, f"resources.{kind}")
        res[kind] = {
            "num_cpus": float(
                typed_value(r, "num_cpus", (int, float), 1, path, f"resources.{kind}")
            ),
            "num_gpus": float(
                typed_value(r, "num_gpus", (int, float), 0, path, f"resources.{kind}")
            ),
        }
    return res


def load_plan(path: str | Path) -> Plan:
    """Read and validate a plan file (TOML)."""
    p = Path(path)
    if not p.is_file():
        raise PlanError(f"{p}: no such plan file")
    try:
        raw = tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise PlanError(f"{p}: unreadable ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise PlanError(f"{p}: not valid TOML ({e})") from None
    except RecursionError:
        raise PlanError(f"{p}: arrays or tables nested too deeply to be a plan") from None
    return parse_plan(raw, p.resolve())
