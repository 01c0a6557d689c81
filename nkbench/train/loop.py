"""Teacher-forced sequence training of any registered model, to a checkpoint directory.

Each optimiser step draws ``batch_size`` whole episodes (or ``window``-step windows of them),
feeds the recorded observations (optionally with localisation noise, see ``noise.py``) through
``forward_sequence`` (backpropagation through time over the window) and minimises

    L1(waypoints, lookahead labels) + stop_weight * BCE(stop logit, stop flag)
      + aux_weight * [L1(prior waypoints) + L1(measurement waypoints)]   (NeuroKalman: 0.2)

with Adam. Deterministic for a given seed on CPU.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nkbench.config import to_dict
from nkbench.dataset import Dataset
from nkbench.dataset.layout import data_layout
from nkbench.dataset.validate import open_checked
from nkbench.errors import DatasetError, TrainError
from nkbench.models import (
    NavModule,
    SequenceBatch,
    build_model,
    load_weights,
    model_class,
    model_name,
    read_checkpoint_config,
    save_checkpoint,
)
from nkbench.models.checkpoint import build_for_weights, checkpoint_hash
from nkbench.outputs import output_guard
from nkbench.replay.inputs import sequence_batch
from nkbench.train.batching import to_device, with_observed_pose
from nkbench.train.config import TrainConfig, train_config_from_sets  # noqa: F401  (re-exported)
from nkbench.train.hints import draw_levels, level_hints
from nkbench.train.localization_noise import NOISE_MODES, perturb_positions
from nkbench.train.loss import sequence_loss
from nkbench.train.result import TrainResult
from nkbench.train.selection import SelectionRule, Stopper, Validator, better
from nkbench.train.subsets import select_subset, subset_digest
from nkbench.train.windows import draw_batch
from nkbench.vocab import LEVELS

Progress = Callable[[int, int, dict[str, float]], None]


def make_optimizer(
    params: list[torch.nn.Parameter], cfg: TrainConfig, reference: bool = False
) -> torch.optim.Optimizer:
    """Adam over ``params``: torch's fused kernel where it exists (one call for all tensors
    instead of a loop of small ones; the same update within float rounding), the per-tensor
    loop when ``reference``."""
    if not reference:
        try:
            return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
        except (RuntimeError, ValueError, TypeError):  # a device or torch without it
            pass
    return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=False)


def optimisation_step(
    model: NavModule,
    opt: torch.optim.Optimizer,
    params: list[torch.nn.Parameter],
    batch: SequenceBatch,
    cfg: TrainConfig,
    reference: bool = False,
) -> dict[str, float]:
    """One optimiser step on one batch: forward, loss, backward, clip, Adam; the loss parts.

    ``reference``: the model's per-step reference forward and no cached instruction parsing,
    i.e. the step as it ran before the training-speed work (benchmarks and tests compare).
    """
    if reference:
        from nkbench.models.encoders import clear_instruction_cache

        clear_instruction_cache()
        out = model.forward_sequence_reference(batch)
    else:
        out = model.forward_sequence(batch)
    parts = sequence_loss(out, batch, cfg)
    opt.zero_grad(set_to_none=True)
    parts["loss"].backward()
    if cfg.grad_clip > 0:
        if reference:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        else:
            clip_gradients(params, cfg.grad_clip)
    opt.step()
    return {k: float(v.detach()) for k, v in parts.items()}


def clip_gradients(params: list[torch.nn.Parameter], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` (2-norm) for parameters on one device: the same
    per-tensor norms, total and scaling, so the same gradients bit for bit (tests), without
    its grouping of tensors by device and dtype on every call. Returns the total norm."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    total = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
    coef = torch.clamp(max_norm / (total + 1e-6), max=1.0)
    for g in grads:
        g.mul_(coef)
    return total


def _build(cfg: TrainConfig, ds: Dataset, subset: list[int]) -> tuple[NavModule, dict[str, Any]]:
    if cfg.init is None:
        return build_model(cfg.model, cfg.model_config, ds, episodes=subset), {}
    init_cfg = read_checkpoint_config(cfg.init)
    init_name = init_cfg.get("model")
    init_meta = {"path": str(cfg.init), "sha256": checkpoint_hash(cfg.init), "model": init_name}
    cls = model_class(cfg.model)
    wraps = bool(getattr(cls.card, "wraps", False))  # the card's fact, not a config field
    if init_name != cfg.model and wraps and cfg.model_config.get("inner", init_name) == init_name:
        # A wrapper (post-KF) around a trained model: its weights become the inner model's.
        values = {
            **cfg.model_config,
            "inner": init_name,
            "inner_config": dict(init_cfg.get("config") or {}),
        }
        model = build_for_weights(cls, values, cfg.init)
        load_weights(model.inner, cfg.init)  # type: ignore[attr-defined]
        return model, init_meta
    if init_name != cfg.model:
        # Another model sharing parts (TravelUAV's encoders into NeuroKalman): by name and shape.
        from nkbench.models.transfer import shared_config, transfer_weights

        src = dict(init_cfg.get("config") or {})
        taken = shared_config(src, cls.config_class, cfg.model_config)
        model = build_model(cfg.model, {**taken, **cfg.model_config}, ds, episodes=subset)
        record = transfer_weights(model, cfg.init, str(init_name))
        return model, {**init_meta, **record, "config_from_init": sorted(taken)}
    values = {**(init_cfg.get("config") or {}), **cfg.model_config}
    model = build_for_weights(cls, values, cfg.init)
    load_weights(model, cfg.init)
    return model, init_meta


def total_steps(cfg: TrainConfig, model: NavModule, n_episodes: int) -> int:
    """Optimiser steps of a run: --steps, else --epochs over the subset, else the default."""
    if cfg.steps is not None and cfg.epochs is not None:
        raise TrainError("give --steps or --epochs, not both")
    if cfg.steps is not None:
        if cfg.steps < 0:
            raise TrainError("--steps must be >= 0")
        return int(cfg.steps)
    if cfg.epochs is not None:
        if cfg.epochs <= 0:
            raise TrainError("--epochs must be > 0")
        return max(1, math.ceil(cfg.epochs * n_episodes / max(cfg.batch_size, 1)))
    return int(model.default_train_steps)


def train(config: TrainConfig, progress: Progress | None = None) -> TrainResult:
    """Train ``config.model`` on ``config.data`` and write the checkpoint ``config.out``.

    Args:
        config: The run's settings.
        progress: Called as ``progress(step, total, metrics)`` after each optimiser step.

    Returns:
        The checkpoint (its directory, model, episodes, steps, time and final metrics).
    """
    before = torch.get_num_threads()
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    try:
        with output_guard(config.out):
            return _train(config, progress)
    finally:
        torch.set_num_threads(before)


def _train(config: TrainConfig, progress: Progress | None) -> TrainResult:
    # `pkg.module:Class` and entry-point models are trained under their registered name.
    cfg = dataclasses.replace(config, model=model_name(config.model))
    _check_run(cfg)
    ds = open_checked(cfg.data)  # validated, fingerprint recomputed
    if cfg.split not in ds.splits:
        raise DatasetError(f"{ds.root}: no split {cfg.split!r}; available: {', '.join(ds.splits)}")
    eps = ds.episodes(cfg.split)
    if len(eps) == 0:
        raise DatasetError(f"{ds.root}: split {cfg.split!r} has no episodes")
    subset = select_subset(eps, cfg.fraction, cfg.subset_seed)
    _check_selection(cfg, model_class(cfg.model))
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model, init_meta = _build(cfg, ds, subset)
    model.to(cfg.device)
    model.train()
    n_total = total_steps(cfg, model, len(subset))
    params = [p for p in model.parameters() if p.requires_grad]
    history: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    selection: dict[str, Any] = {"enabled": False}
    if model.trainable and params and n_total > 0:
        levels = tuple(cfg.levels)
        bad = [lv for lv in levels if lv not in LEVELS]
        if not levels or bad:
            raise TrainError(f"levels must be a non-empty subset of {', '.join(LEVELS)}")
        eb = ds.load_batch(subset)
        full = with_stop_radius(sequence_batch(eb, seed=cfg.seed), cfg.stop_radius_m)
        # (N, levels, T) hints per level; each batch draws a level per episode.
        hint_bank = torch.as_tensor(level_hints(ds, eb, levels, cfg.assistant))
        opt = make_optimizer(params, cfg)
        order = rng.permutation(len(subset))
        cursor, epoch = 0, 0
        running: dict[str, float] = {}
        rounds = max(int(cfg.dagger_rounds), 0) if ds.has_scenes else 0
        collect_at = {int(n_total * (r + 1) / (rounds + 1)): r for r in range(rounds)}
        dagger_log: list[dict[str, Any]] = []
        validator, selection = _selection_setup(cfg, ds, n_total)
        stopper = Stopper(cfg.patience, cfg.min_gain)
        best: dict[str, Any] | None = None
        best_state: dict[str, torch.Tensor] | None = None
        since_val: dict[str, float] = {}
        n_since = 0
        for step in range(1, n_total + 1):
            if step in collect_at:
                full, new_hints, info = _dagger_round(
                    model, ds, subset, full, cfg, collect_at[step], rng
                )
                hint_bank = _concat_hints(hint_bank, new_hints, len(levels))
                dagger_log.append({"step": step, **info})
                order, cursor = rng.permutation(len(full.mask)), 0
            if cursor + cfg.batch_size > len(order) and cursor > 0:
                order, cursor, epoch = rng.permutation(len(full.mask)), 0, epoch + 1
            rows = order[cursor : cursor + cfg.batch_size].tolist()
            cursor += cfg.batch_size
            lvl = torch.as_tensor(draw_levels(len(rows), levels, rng))
            hints = hint_bank[torch.as_tensor(rows), lvl]
            batch = draw_batch(full, rows, cfg.window, rng, hint=hints)
            if cfg.noise.mode != "none":
                pos, yaw = perturb_positions(
                    batch.position.numpy(), batch.yaw.numpy(), batch.mask.numpy(), cfg.noise, rng
                )
                batch = with_observed_pose(batch, pos, yaw)
            batch = to_device(batch, cfg.device)
            vals = optimisation_step(model, opt, params, batch, cfg)
            for k, v in vals.items():
                running[k] = running.get(k, 0.0) + v
                since_val[k] = since_val.get(k, 0.0) + v
            n_since += 1
            elapsed = time.perf_counter() - t_start
            metrics = {**vals, "steps_per_s": step / max(elapsed, 1e-9), "epoch": float(epoch)}
            if step % cfg.log_every == 0 or step == n_total:
                n = cfg.log_every if step % cfg.log_every == 0 else step % cfg.log_every
                history.append(
                    {
                        "step": step,
                        "epoch": epoch,
                        **{k: round(v / n, 6) for k, v in running.items()},
                        "elapsed_s": round(elapsed, 3),
                    }
                )
                running = {}
            if progress is not None:
                progress(step, n_total, metrics)
            if validator is not None and _validate_now(step, n_total, cfg.val_every, collect_at):
                point = {
                    "step": step,
                    "dagger_round": len(dagger_log),
                    "train_loss": round(since_val.get("loss", 0.0) / max(n_since, 1), 6),
                    **validator(model),
                }
                since_val, n_since = {}, 0
                selection["curve"].append(point)
                if better(point, best):
                    best = point
                    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
                if stopper.update(point["val_sr"]) and step < n_total:
                    selection["stopped"] = {"step": step, "reason": "patience"}
                    break
        if validator is not None:
            selection.setdefault("stopped", {"step": n_total, "reason": "budget"})
            if best_state is not None and best is not None:
                model.load_state_dict(best_state)
                selection["chosen"] = dict(best)
    else:
        dagger_log = []
    model.eval()
    model.to("cpu")
    meta = _checkpoint_meta(
        cfg, ds, eps, subset, init_meta, n_total, dagger_log, selection, t_start, history
    )
    path = save_checkpoint(model, cfg.out, meta, history)
    return TrainResult(
        path=Path(path),
        model=model.name,
        n_episodes=len(subset),
        total_steps=n_total,
        seconds=meta["train_seconds"],
        final=dict(meta["final"] or {}),
    )


def _check_run(cfg: TrainConfig) -> None:
    """Refuse a run that cannot train: an unknown noise mode, an empty batch, CUDA without a
    CUDA device."""
    if cfg.noise.mode not in NOISE_MODES:
        raise TrainError(
            f"noise mode must be one of {', '.join(NOISE_MODES)}, not {cfg.noise.mode!r}"
        )
    if cfg.batch_size < 1:
        raise TrainError("batch size must be >= 1")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device is available")


def _checkpoint_meta(
    cfg: TrainConfig,
    ds: Dataset,
    eps: Any,
    subset: list[int],
    init_meta: dict[str, Any],
    n_total: int,
    dagger_log: list[dict[str, Any]],
    selection: dict[str, Any],
    t_start: float,
    history: list[dict[str, Any]],
) -> dict[str, Any]:
    """The checkpoint's config.json: the training data, the config, DAgger, selection."""
    sub_eps = eps.set_index("episode_index").loc[subset]
    return {
        # Flat keys that runs record (eval reads them from ``checkpoint_info``).
        "train_fingerprint": ds.fingerprint,
        "fraction": cfg.fraction,
        "subset_seed": cfg.subset_seed if cfg.fraction < 1.0 else None,
        "init": str(cfg.init) if cfg.init is not None else None,
        "label": cfg.label,
        "data": {
            "path": str(ds.root),
            "fingerprint": ds.fingerprint,
            "split": cfg.split,
            "fraction": cfg.fraction,
            "subset_seed": cfg.subset_seed,
            "n_episodes": len(subset),
            "n_by_difficulty": {
                str(k): int(v) for k, v in sub_eps["difficulty"].value_counts().sort_index().items()
            },
            "episode_ids_sha256": subset_digest(sub_eps["episode_id"].astype(str).tolist()),
            # What eval compares with the dataset it is given (nkbench.dataset.layout).
            "layout": data_layout(ds.info),
        },
        "init_checkpoint": init_meta or None,
        "train": {**to_dict(cfg), "total_steps": n_total},
        "dagger": dagger_log or None,
        "selection": selection,
        "train_seconds": round(time.perf_counter() - t_start, 3),
        "final": history[-1] if history else None,
    }


def _validate_now(step: int, n_total: int, every: int, collect_at: dict[int, int]) -> bool:
    """Validation points: the end, each DAgger round's last step of training (just before the
    next round collects) and every ``every`` steps, skipping a periodic point that falls
    within ``every / 2`` steps after a round's point (the same weights, nearly)."""
    if step == n_total or (step + 1) in collect_at:
        return True
    if step % every:
        return False
    return not any(0 <= step - (c - 1) < every / 2 for c in collect_at)


def _check_selection(cfg: TrainConfig, cls: type) -> None:
    """No eval-time option (a card's ``test_options``) in training (the selection fields'
    bounds are TrainConfig's, checked when it is built)."""
    card = getattr(cls, "card", None)
    for key in getattr(card, "test_options", ()) or ():
        if cfg.model_config.get(key) is not None:
            raise TrainError(f"--set {key}: an evaluation-time option; training refuses it")


def _selection_setup(
    cfg: TrainConfig, ds: Dataset, n_total: int
) -> tuple[Validator | None, dict[str, Any]]:
    """The validator and the checkpoint's ``selection`` record (the rule, before any point)."""
    rule = SelectionRule(cfg.val_split, cfg.val_episodes, cfg.val_every, cfg.patience, cfg.min_gain)
    why = None
    if cfg.val_every == 0:
        why = "val_every = 0"
    elif cfg.val_split not in ds.splits:
        why = f"the dataset has no {cfg.val_split!r} split"
    elif not ds.has_scenes:
        why = "the dataset has no scenes to fly"
    if why is not None:
        return None, {"enabled": False, "why": f"{why}: the last step is kept"}
    validator = Validator(
        ds,
        cfg.val_split,
        cfg.val_episodes,
        tuple(cfg.levels),
        cfg.assistant,
        cfg.seed,
        cfg.stop_radius_m,
    )
    record = {
        "enabled": True,
        "rule": rule.to_json(),
        "budget": {
            "max_steps": n_total,
            "dagger_rounds": int(cfg.dagger_rounds),
            "dagger_episodes": int(cfg.dagger_episodes),
        },
        "val_episodes": len(validator.idx),
        "curve": [],
    }
    return validator, record


def with_stop_radius(batch: SequenceBatch, radius_m: float) -> SequenceBatch:
    """Stop labels widened to every real step within ``radius_m`` of the reference end."""
    refs = batch.context.reference_paths
    if radius_m <= 0 or not refs or batch.stop is None:
        return batch
    end = torch.as_tensor(np.stack([np.asarray(r)[-1] for r in refs]), dtype=torch.float32)
    near = (batch.position - end[:, None, :].to(batch.position.device)).norm(dim=-1) <= radius_m
    return dataclasses.replace(batch, stop=batch.stop | (near & batch.mask))


def _dagger_round(
    model: NavModule,
    ds: Dataset,
    subset: list[int],
    pool: SequenceBatch,
    cfg: TrainConfig,
    round_index: int,
    rng: np.random.Generator,
) -> tuple[SequenceBatch, dict[str, Any]]:
    from nkbench.train.dagger import collect_rollouts, concat_sequence_batches, rollout_summary

    n = min(cfg.dagger_episodes, len(subset))
    pick = sorted(int(i) for i in rng.choice(subset, size=n, replace=False))
    levels = tuple(cfg.levels)
    drawn = [levels[k] for k in draw_levels(n, levels, rng)]
    t0 = time.perf_counter()
    model.to("cpu")
    eb, observed = collect_rollouts(
        model,
        ds,
        pick,
        seed=cfg.seed * 1000 + round_index,
        stop_radius_m=cfg.stop_radius_m,
        levels=drawn,
        assistant=cfg.assistant,
    )
    model.to(cfg.device)
    new = sequence_batch(eb, positions=observed, seed=cfg.seed)
    info = {
        "round": round_index,
        **rollout_summary(eb),
        "levels": {lv: drawn.count(lv) for lv in levels},
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return concat_sequence_batches(pool, new), new.hint, info


def _concat_hints(bank: torch.Tensor, new: torch.Tensor, n_levels: int) -> torch.Tensor:
    """Hint bank rows of a DAgger round: each rollout keeps the hints of the level it flew
    (the same in every level slot), padded to the longer T with -1."""
    t = max(bank.shape[2], new.shape[1])
    bank = torch.nn.functional.pad(bank, (0, t - bank.shape[2]), value=-1)
    new = torch.nn.functional.pad(new, (0, t - new.shape[1]), value=-1)
    return torch.cat([bank, new[:, None, :].expand(-1, n_levels, -1)], 0)


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}
