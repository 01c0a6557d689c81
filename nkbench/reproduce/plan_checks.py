"""Checks of a reproduce plan's values as :mod:`nkbench.reproduce.plan` reads them: typed
keys, tables, choices and unknown keys refused naming ``<file>: <key>``, config fields and
builds checked against their bounds, seeds, the variants' graph, and the ablation values the
base model's card allows."""

from __future__ import annotations

import math
import typing
from pathlib import Path
from typing import Any

from nkbench.config import check_field, from_dict
from nkbench.errors import ConfigError, NkbenchError
from nkbench.reproduce.plan_types import MAX_SEEDS, PlanError, Variant
from nkbench.train.config import TrainConfig, train_config_from_sets


def plan_error(path: Path, where: str, msg: str) -> PlanError:
    return PlanError(f"{path}: {where}: {msg}")


def typed_value(d: dict[str, Any], key: str, typ: Any, default: Any, path: Path, where: str) -> Any:
    if key not in d:
        return default
    v = d[key]
    ok = isinstance(v, typ) and not (isinstance(v, bool) and typ in (int, float, (int, float)))
    if not ok:
        name = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        raise plan_error(path, f"{where}.{key}", f"expected {name}, got {v!r}")
    return v


def config_field(
    d: dict[str, Any], key: str, cls: type, name: str, default: Any, path: Path, where: str
) -> Any:
    """``d[key]`` checked against field ``name`` of config ``cls`` (its type and bounds)."""
    if key not in d:
        return default
    try:
        return check_field(cls, name, d[key], f"{path}: {where}.{key}")
    except ConfigError as e:
        raise PlanError(str(e)) from None


def check_config(check: Any, path: Path, where: str) -> None:
    """Run ``check(keys)`` (a config build) with keys named ``<path>: <where>.<key>``."""
    try:
        check(lambda k: f"{path}: {where}.{k}")
    except NkbenchError as e:
        raise PlanError(str(e)) from None


def checked_choices(
    values: Any, allowed: tuple[str, ...], path: Path, where: str
) -> tuple[str, ...]:
    if isinstance(values, str):
        values = [values]
    if not isinstance(values, list) or not values:
        raise plan_error(path, where, f"expected a non-empty list of {', '.join(allowed)}")
    bad = [v for v in values if v not in allowed]
    if bad:
        raise plan_error(path, where, f"unknown {bad[0]!r}; use {', '.join(allowed)}")
    return tuple(values)


def subtable(d: dict[str, Any], key: str, path: Path, where: str) -> dict[str, Any]:
    """``d[key]`` as a table (``{}`` when absent): a section of another type is refused here,
    before anything indexes it."""
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise plan_error(path, where, f"expected a table, got {v!r}"[:200])
    return v


def refuse_unknown(d: dict[str, Any], known: set[str], path: Path, where: str) -> None:
    extra = sorted(set(d) - known)
    if extra:
        raise plan_error(
            path, where, f"unknown key {extra[0]!r}; known: {', '.join(sorted(known))}"
        )


def gpu_count(d: dict[str, Any], path: Path, where: str) -> float:
    n = float(typed_value(d, "num_gpus", (int, float), 0.0, path, where))
    if not 0.0 <= n <= 1024:
        raise plan_error(path, f"{where}.num_gpus", f"must lie in [0, 1024], not {n:g}")
    return n


def check_seeds(seeds: list[Any], path: Path, where: str) -> None:
    """Every seed an integer within the bounds of the seeds it becomes (TrainConfig.seed)."""
    for i, seed in enumerate(seeds):
        try:
            check_field(TrainConfig, "seed", seed, f"{path}: {where}[{i}]")
        except ConfigError as e:
            raise PlanError(str(e)) from None


def check_seed_count(n: int, path: Path) -> None:
    """Refuse a plan of more than :data:`MAX_SEEDS` seeds, in one line."""
    if n > MAX_SEEDS:
        raise PlanError(
            f"{path}: seeds: {n} seeds, more than the {MAX_SEEDS} one plan "
            "may hold; split it into several plans"
        )


def check_variant(v: Variant, path: Path, where: str, set_where: str) -> None:
    """The variant's model config and training sets built now, as its jobs will build them,
    so that a value out of its config's bounds is refused at plan time naming its key."""
    from nkbench.models import model_class

    cls = model_class(v.model).config_class
    check_config(
        lambda keys: from_dict(cls, v.model_config, f"{path}: {set_where}", keys=keys),
        path,
        set_where,
    )
    if v.train is not None:
        base = TrainConfig(model=v.model, data=".", out=".", model_config=dict(v.model_config))
        sets = v.train.sets
        check_config(
            lambda keys: train_config_from_sets(base, sets, keys=keys), path, f"{where}.train.set"
        )


def ablation_dims(model: str) -> tuple[str, ...]:
    """The ablation dimensions a plan may name for ``model``: its card's knobs."""
    from nkbench.models import model_class

    card = model_class(model).card
    return tuple(a.name for a in (card.ablations if card is not None else ()))


def ablation_config(dim: str, value: Any, model: str = "neurokalman") -> dict[str, Any]:
    """The model config overrides of one ablation value: the card's knob applied, numbers in
    the type of the config field they set."""
    from nkbench.models import model_class

    cls = model_class(model)
    knobs = {a.name: a for a in (cls.card.ablations if cls.card is not None else ())}
    if dim not in knobs:
        raise PlanError(f"unknown ablation {dim!r} of {model!r}; use {', '.join(knobs)}")
    hints = typing.get_type_hints(cls.config_class)
    return {
        k: _number(v, hints[k]) if hints.get(k) in (int, float) else v
        for k, v in knobs[dim].apply(value).items()
    }


def _number(value: Any, kind: type) -> Any:
    """``value`` as ``kind`` when it is one (5.0 -> 5 for an int); anything else unchanged,
    for the model config's bounds to refuse naming the key."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return value
    if kind is int and not float(value).is_integer():
        return value
    return kind(value)


def ablation_name(base: str, dim: str, value: Any) -> str:
    return f"{base}@{dim}={value:g}" if isinstance(value, float) else f"{base}@{dim}={value}"


def check_acyclic(variants: dict[str, Variant], path: Path) -> None:
    for v in variants.values():
        seen = [v.name]
        cur = v
        while cur.train is not None and cur.train.init is not None:
            nxt = cur.train.init
            if nxt in seen:
                raise plan_error(
                    path, f"variant {v.name}", f"init cycle {' -> '.join([*seen, nxt])}"
                )
            seen.append(nxt)
            cur = variants[nxt]
