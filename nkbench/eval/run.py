"""``evaluate(config) -> run directory``: replay a model on a split and write the results.

Layout while running: ``RUN/.partial/`` holds ``identity.json`` (the settings that decide the
content) and one ``episodes-NNNNN.parquet`` / ``steps-NNNNN.parquet`` pair per committed
chunk (each written to a temp sibling, then renamed). When every chunk is there the chunks
are concatenated into ``RUN/episodes.parquet`` and ``RUN/steps.parquet``, ``run.json`` is
written last, and ``.partial/`` is removed. ``resume`` skips the committed chunks; chunks
are fixed by the run's settings and each episode's randomness comes from (seed,
episode_index), so a resumed run's files equal an uninterrupted run's byte for byte.
Bad input is rejected before anything is created.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from nkbench import __version__
from nkbench.dataset import Dataset
from nkbench.errors import CheckpointError, DatasetError, EvalError, NkbenchError
from nkbench.eval.config import EvalConfig
from nkbench.eval.tables import closed_loop_tables, teacher_forced_tables
from nkbench.replay import closed_loop, context_of, teacher_forced
from nkbench.sim.assistant import RunTimeAssistant, level_support
from nkbench.sim.collision import SceneCollider
from nkbench.sim.kinematic import SIM_NAME, KinematicSim, SimConfig
from nkbench.sim.localization import LocalizationConfig
from nkbench.sim.observations import LogReplayProvider, RenderProvider
from nkbench.spec import METRICS_VERSION, RESULTS_SPEC_VERSION

PARTIAL = ".partial"
# Scenes (with their packed stack) and loaded episode batches are kept between evaluate()
# calls of one process: a leaderboard evaluates many models and levels on the same split,
# and loading and stacking the scenes is a large part of a small run. Keys include the
# dataset's fingerprint, so a rewritten dataset is never served from the cache.
_CACHE_BYTES = 1 << 30
# progress(episodes_done, episodes_total, env_steps_done)
Progress = Callable[[int, int, int], None]


@dataclass
class _Plan:
    dataset: Dataset
    episodes: list[int]
    chunks: list[list[int]]
    model: Any
    model_info: dict[str, Any]
    scenes: Any
    render_config: Any
    sim: SimConfig


class _Cache:
    """Least-recently-used values under a byte budget (the newest entry is always kept)."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self._items: OrderedDict[Any, tuple[Any, int]] = OrderedDict()

    def get(self, key: Any, make: Callable[[], Any], size: Callable[[Any], int]) -> Any:
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key][0]
        value = make()
        self._items[key] = (value, int(size(value)))
        while len(self._items) > 1 and sum(s for _, s in self._items.values()) > self.budget:
            self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        self._items.clear()


_SCENES = _Cache(_CACHE_BYTES)
_BATCHES = _Cache(_CACHE_BYTES)


def _nbytes(obj: Any) -> int:
    """Bytes held by the numpy arrays of an object's attributes (one level deep)."""
    total = 0
    for v in vars(obj).values():
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif isinstance(v, list | tuple):
            total += sum(x.nbytes for x in v if isinstance(x, np.ndarray))
    return total


def _load_batch(ds: Dataset, idxs: list[int]) -> Any:
    key = (str(Path(ds.root).resolve()), ds.fingerprint, tuple(idxs))
    return _BATCHES.get(key, lambda: ds.load_batch(idxs), _nbytes)


def _scene_set(ds: Dataset, ids: list[str]) -> Any:
    from nkbench.world import SceneSet

    def make() -> Any:
        scenes = SceneSet.from_dataset(ds, ids)
        scenes.stack  # noqa: B018  (build the packed stack once, cached with the scenes)
        return scenes

    def size(scenes: Any) -> int:
        return sum(_nbytes(s) for s in scenes.values()) + _nbytes(scenes.stack)

    key = (str(Path(ds.root).resolve()), ds.fingerprint, tuple(ids))
    return _SCENES.get(key, make, size)


def _packages() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("numpy", "torch", "pyarrow", "pandas", "nkbench"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def _select(ds: Dataset, cfg: EvalConfig) -> list[int]:
    df = ds.episodes(cfg.split)  # DatasetError naming the available splits
    idx = sorted(int(i) for i in df["episode_index"])
    if not idx:
        raise EvalError(f"{ds.root}: split {cfg.split!r} has no episodes")
    if cfg.episodes is not None:
        idx = idx[: cfg.episodes]
    parts = cfg.shard_parts()
    if parts is not None:
        i, n = parts
        idx = idx[i::n]
        if not idx:
            raise EvalError(f"shard {cfg.shard} of split {cfg.split!r} holds no episodes")
    return idx


def _build_model(cfg: EvalConfig, ds: Dataset) -> tuple[Any, dict[str, Any]]:
    from nkbench import models as models_pkg

    if cfg.checkpoint is not None:
        model = models_pkg.load_checkpoint(cfg.checkpoint, model=cfg.model, device=cfg.device)
        info = dict(getattr(model, "checkpoint_info", {}) or {})
        ck_hash = info.get("sha256")
        ck_hash = None if ck_hash is None else f"sha256:{ck_hash}"
    else:
        # An untrained build must not depend on the process's global RNG state.
        torch.manual_seed(cfg.seed)
        model = models_pkg.build_model(cfg.model, cfg.model_config, dataset=ds)
        model.to(cfg.device)
        model.eval()
        info, ck_hash = {}, None
    # Datasets without view features feed views=None; otherwise the widths must agree.
    if ds.feature_dim and getattr(model, "feature_dim", None) not in (None, ds.feature_dim):
        where = cfg.checkpoint if cfg.checkpoint is not None else f"model {cfg.model!r}"
        raise CheckpointError(
            f"{where}: expects {model.feature_dim}-d view features, {ds.root} has {ds.feature_dim}"
        )
    conf = model.config_dict() if hasattr(model, "config_dict") else {}
    train_fp = None
    for key in ("train_fingerprint", "data_fingerprint", "dataset_fingerprint"):
        if info.get(key):
            train_fp = info[key]
            break
    # Ablation settings the report reads (null = the model's default / not applicable).
    ablation = {
        "gain": (conf.get("gain_value") if conf.get("gain") == "fixed" else conf.get("gain")),
        "memory": conf.get("memory_size"),
        "threshold": conf.get("memory_threshold"),
        "fraction": info.get("fraction"),
        "subset_seed": info.get("subset_seed"),
        "init": info.get("init"),
    }
    model_info = {
        "name": cfg.model,
        "label": info.get("label") or cfg.model,
        "source": models_pkg.model_source(cfg.model),
        "config": _jsonable(conf),
        "checkpoint": None if cfg.checkpoint is None else str(cfg.checkpoint),
        "checkpoint_hash": ck_hash,
        "train_fingerprint": train_fp,
        "ablation": _jsonable(ablation),
    }
    return model, model_info


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def _render_config(ds: Dataset) -> Any:
    from dataclasses import fields

    from nkbench.world import RenderConfig

    views = ds.info.get("views") or {}
    rc = views.get("renderer") or {}
    names = {f.name for f in fields(RenderConfig)}
    return RenderConfig(**{k: v for k, v in rc.items() if k in names})


def _plan(cfg: EvalConfig) -> _Plan:
    ds = Dataset(cfg.data)
    episodes = _select(ds, cfg)
    closed = cfg.mode == "closed-loop"
    needs_scenes = closed and cfg.observations == "render"
    if needs_scenes and not ds.has_scenes:
        raise EvalError(
            f"{ds.root}: split {cfg.split!r} has no scenes for a closed-loop sim; "
            "pass --observations log-replay to replay the recorded frames instead"
        )
    stored_hints = "hint" in ds.info.get("columns", {}).get("steps", [])
    # Teacher-forced L2/L3 (or L1 without stored hints) renders at the expert poses too.
    renders = needs_scenes or (ds.has_scenes and (cfg.level != "L1" or not stored_hints))
    if renders:
        meta = ds.episodes(cfg.split)
        sel = meta[meta["episode_index"].isin(episodes)]
        if "render_seed" not in sel or sel["render_seed"].isna().any():
            raise EvalError(
                f"{ds.root}: rendering views needs the episodes' render_seed column; "
                "pass --observations log-replay (closed-loop) or --level L1 instead"
            )
    if not closed and cfg.observations != "render":
        raise EvalError("--observations log-replay applies to closed-loop runs only")
    problem = level_support(
        cfg.level,
        has_scenes=ds.has_scenes and cfg.observations == "render",
        has_hints=stored_hints,
        mode=cfg.mode,
    )
    if problem:
        raise EvalError(f"{ds.root}: {problem}")
    detector = closed and cfg.stop == "detector" and cfg.observations == "render"
    if detector and not {"front", "down"} & set(ds.view_names):
        raise EvalError(f"{ds.root}: the detector stop needs a 'front' or 'down' view")
    # The dataset says how many of its K waypoints a decision flies (TravelUAV: 5 of 7).
    sim = cfg.sim if cfg.sim is not None else SimConfig(fly=ds.fly)
    if closed and sim.fly > ds.k:
        raise EvalError(f"sim flies {sim.fly} waypoints but {ds.root} has K = {ds.k}")
    scenes = render_config = None
    if renders:
        meta = ds.episodes(cfg.split)
        ids = sorted({str(s) for s in meta[meta["episode_index"].isin(episodes)]["scene_id"]})
        scenes = _scene_set(ds, ids)
        render_config = _render_config(ds)
    try:
        model, model_info = _build_model(cfg, ds)
    except NkbenchError:
        raise
    except (KeyError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"model {cfg.model!r}: cannot be built for {ds.root} ({e})") from None
    if int(getattr(model, "k", ds.k)) != ds.k:
        raise CheckpointError(
            f"model {cfg.model!r} predicts {model.k} waypoints, {ds.root} labels K = {ds.k}"
        )
    size = cfg.chunk_size
    chunks = [episodes[i : i + size] for i in range(0, len(episodes), size)]
    return _Plan(ds, episodes, chunks, model, model_info, scenes, render_config, sim)


def _run_json(cfg: EvalConfig, plan: _Plan, complete: bool) -> dict[str, Any]:
    ds = plan.dataset
    approximate = cfg.mode == "closed-loop" and cfg.observations == "log-replay"
    sim = {
        "name": SIM_NAME if cfg.mode == "closed-loop" else None,
        "approximate": approximate,
        "observations": cfg.observations if cfg.mode == "closed-loop" else "recorded",
        "config": plan.sim.to_dict(),
        "localization": LocalizationConfig(mode=cfg.localization).to_dict(),
        "renderer": None if plan.render_config is None else plan.render_config.to_dict(),
    }
    settings = {
        "max_steps": plan.sim.max_steps,
        "k": ds.k,
        "fly": plan.sim.fly,
        "success_radius_m": plan.sim.success_radius,
        "early_stop": plan.sim.early_stop,
        "detector_range_m": 18.0,
        "episodes_limit": cfg.episodes,
        "shard": cfg.shard,
        "chunk_size": cfg.chunk_size,
        "use_step": cfg.use_step,
        "teacher_forced_positions": "recorded" if cfg.mode == "teacher-forced" else None,
        **plan.model_info["ablation"],
    }
    model = {k: v for k, v in plan.model_info.items() if k != "ablation"}
    return {
        "results_spec_version": RESULTS_SPEC_VERSION,
        "nkbench_version": __version__,
        "model": model,
        "dataset": {
            "path": str(cfg.data),
            "fingerprint": ds.fingerprint,
            "spec_version": ds.info.get("spec_version"),
        },
        "split": cfg.split,
        "level": cfg.level,
        "mode": cfg.mode,
        "localization": cfg.localization,
        "stop_policy": cfg.stop,
        "seed": cfg.seed,
        "sim": sim,
        "metrics_version": METRICS_VERSION,
        "settings": settings,
        "shard": cfg.shard,
        "episodes": len(plan.episodes),
        "complete": complete,
        "packages": _packages(),
    }


def _atomic_parquet(table: pa.Table, path: Path) -> None:
    # Chunk files are scratch for --resume: written plain (no compression, no dictionaries,
    # which cost more time than they save space on float columns).
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    # Arrow's own list field names, so a chunk read back equals the table written
    # (the final files must not depend on which chunks a --resume read back).
    pq.write_table(
        table, tmp, compression="none", use_dictionary=False, use_compliant_nested_type=False
    )
    os.replace(tmp, path)


def _write_final(table: pa.Table, path: Path, **kw: Any) -> None:
    # Dictionary encoding only where it pays: the string columns (hints, ids, labels).
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp, compression="zstd", use_dictionary=strings, **kw)
    os.replace(tmp, path)


def _atomic_text(text: str, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _prepare_out(cfg: EvalConfig, identity: dict[str, Any]) -> tuple[Path, bool]:
    """Create or reuse RUN/.partial; returns (partial dir, already complete)."""
    out = cfg.out
    partial = out / PARTIAL
    if out.exists() and not out.is_dir():
        raise EvalError(f"{out}: exists and is not a directory")
    if out.exists() and cfg.resume:
        if (out / "run.json").is_file() and not partial.exists():
            prev = json.loads((out / "run.json").read_text())
            if prev.get("complete"):
                return partial, True
        if partial.is_dir():
            prev_id = json.loads((partial / "identity.json").read_text())
            if prev_id != identity:
                diff = sorted(k for k in identity if identity.get(k) != prev_id.get(k))
                raise EvalError(
                    f"{out}: --resume with different settings ({', '.join(diff)}); "
                    "use the original ones or --overwrite"
                )
            return partial, False
    if out.exists() and any(out.iterdir()):
        if not cfg.overwrite:
            hint = "--resume to finish it" if partial.is_dir() else "--overwrite to replace it"
            raise EvalError(f"{out}: already holds a run (pass {hint})")
        shutil.rmtree(out)
    partial.mkdir(parents=True, exist_ok=True)
    _atomic_text(json.dumps(identity, indent=1, sort_keys=True) + "\n", partial / "identity.json")
    return partial, False


def _assistant(cfg: EvalConfig, plan: _Plan, batch: Any) -> RunTimeAssistant:
    return RunTimeAssistant(
        cfg.level, batch.reference_paths, plan.dataset.view_names, _targets(batch)
    )


def _targets(batch: Any) -> np.ndarray:
    """(B, 3) targets; episodes without one (converted logs) use their reference end."""
    tgt = context_of(batch).target_positions.numpy().astype(np.float64)
    for i in np.nonzero(~np.isfinite(tgt).all(axis=1))[0]:
        tgt[i] = batch.reference_paths[i][-1]
    return tgt


def _run_chunk_closed(cfg: EvalConfig, plan: _Plan, idxs: list[int], on_step) -> tuple:
    ds = plan.dataset
    batch = _load_batch(ds, idxs)
    ctx = context_of(batch, cfg.seed)
    targets = _targets(batch)
    meta = batch.meta
    if cfg.observations == "render":
        rs = meta.get("render_seed")
        if rs is None or rs.isna().any():
            raise EvalError(f"{ds.root}: closed-loop rendering needs the episodes' render_seed")
        provider = RenderProvider(
            plan.scenes,
            meta["scene_id"].astype(str).to_numpy(),
            rs.to_numpy(np.int64),
            targets,
            plan.render_config,
            view_names=ds.view_names,
        )
        stack = plan.scenes.stack
        collider = SceneCollider(stack, stack.index_of(meta["scene_id"].astype(str).to_numpy()))
    else:
        provider = LogReplayProvider(
            batch.positions, batch.yaw, batch.mask, batch.features, targets, ds.view_names
        )
        collider = None
    sim = KinematicSim(plan.sim, collider)
    assistant = _assistant(cfg, plan, batch)
    res = closed_loop(
        plan.model,
        ctx,
        sim,
        provider,
        targets,
        assistant=assistant,
        localization=LocalizationConfig(mode=cfg.localization),
        stop_policy=cfg.stop,
        seed=cfg.seed,
        progress=on_step,
    )
    expert = [batch.positions[i, : batch.lengths[i]] for i in range(len(idxs))]
    return closed_loop_tables(
        res, meta, batch.reference_paths, expert, targets, cfg.level, ds.k, plan.sim.success_radius
    ), res


def _run_chunk_teacher(cfg: EvalConfig, plan: _Plan, idxs: list[int]) -> tuple:
    ds = plan.dataset
    batch = _load_batch(ds, idxs)
    stored = "hint" in ds.info.get("columns", {}).get("steps", [])
    if cfg.level == "L1" and stored:
        hints = batch.hints  # the dataset's own L1 hints of the expert steps
    else:
        targets = _targets(batch)
        assistant = RunTimeAssistant(cfg.level, batch.reference_paths, ds.view_names, targets)
        hints = assistant.replay_hints(batch, plan.scenes, plan.render_config, targets)
    res = teacher_forced(plan.model, batch, hints, use_step=cfg.use_step, seed=cfg.seed)
    tables = teacher_forced_tables(
        res, batch.meta, batch.positions, batch.yaw, hints, cfg.level, ds.k
    )
    return tables, res


def evaluate(config: EvalConfig, progress: Progress | None = None) -> Path:
    """Run one evaluation and return its run directory (see the module docstring)."""
    threads = torch.get_num_threads()
    if config.threads:
        torch.set_num_threads(config.threads)
    try:
        return _evaluate(config, progress)
    finally:
        torch.set_num_threads(threads)


def _evaluate(config: EvalConfig, progress: Progress | None) -> Path:
    from nkbench.models import model_name

    # `pkg.module:Class` and entry-point models run under their registered name.
    cfg = dataclasses.replace(config, model=model_name(config.model))
    plan = _plan(cfg)  # every input check happens here, before anything is written
    identity = {
        **cfg.identity(),
        "dataset_fingerprint": plan.dataset.fingerprint,
        "checkpoint_hash": plan.model_info["checkpoint_hash"],
        "episode_list_hash": _hash_list(plan.episodes),
    }
    identity = _jsonable(identity)
    partial, complete = _prepare_out(cfg, identity)
    if complete:
        return cfg.out
    total = len(plan.episodes)
    done_eps = 0
    env_steps = 0
    fresh: dict[int, tuple[pa.Table, pa.Table]] = {}  # chunks committed by this call
    for ci, idxs in enumerate(plan.chunks):
        ep_path = partial / f"episodes-{ci:05d}.parquet"
        st_path = partial / f"steps-{ci:05d}.parquet"
        if ep_path.is_file() and st_path.is_file():
            done_eps += len(idxs)
            env_steps += int(pq.read_metadata(st_path).num_rows)
            if progress is not None:
                progress(done_eps, total, env_steps)
            continue
        base_eps = done_eps

        def on_step(active_before: int, active_after: int, _base=base_eps, _n=len(idxs)) -> None:
            nonlocal env_steps
            env_steps += active_before
            if progress is not None:
                progress(_base + (_n - active_after), total, env_steps)

        if cfg.mode == "closed-loop":
            (eps, steps), _ = _run_chunk_closed(cfg, plan, idxs, on_step)
        else:
            (eps, steps), _ = _run_chunk_teacher(cfg, plan, idxs)
            env_steps += steps.num_rows
        # Steps first: a chunk counts as committed only once its episodes file exists.
        _atomic_parquet(steps, st_path)
        _atomic_parquet(eps, ep_path)
        fresh[ci] = (eps, steps)
        done_eps += len(idxs)
        if progress is not None:
            progress(done_eps, total, env_steps)
    _finalize(cfg, plan, partial, fresh)
    return cfg.out


def _hash_list(values: list[int]) -> str:
    import hashlib

    return "sha256:" + hashlib.sha256(np.asarray(values, dtype=np.int64).tobytes()).hexdigest()


def _finalize(
    cfg: EvalConfig,
    plan: _Plan,
    partial: Path,
    fresh: dict[int, tuple[pa.Table, pa.Table]] | None = None,
) -> None:
    out = cfg.out
    n = len(plan.chunks)
    fresh = fresh or {}
    # Chunks of this call are still in memory; only earlier ones (--resume) are read back.
    eps, steps = [], []
    for i in range(n):
        if i in fresh:
            e, s = fresh[i]
        else:
            e = pq.read_table(partial / f"episodes-{i:05d}.parquet")
            s = pq.read_table(partial / f"steps-{i:05d}.parquet")
        eps.append(e)
        steps.append(s)
    try:
        ep_t = pa.concat_tables(eps)
        st_t = pa.concat_tables(steps, promote_options="permissive")
    except (pa.ArrowInvalid, TypeError) as e:
        raise EvalError(f"{partial}: committed chunks do not fit together ({e})") from None
    ep_t = ep_t.combine_chunks()
    st_t = st_t.combine_chunks()
    # Row groups of a fixed size, independent of how the chunks were split.
    _write_final(ep_t, out / "episodes.parquet")
    _write_final(st_t, out / "steps.parquet", row_group_size=65536)
    run = _run_json(cfg, plan, complete=True)
    _atomic_text(json.dumps(run, indent=2, sort_keys=False) + "\n", out / "run.json")
    shutil.rmtree(partial, ignore_errors=True)


def load_run(path: str | Path) -> dict[str, Any]:
    """run.json of a run directory (DatasetError when missing)."""
    p = Path(path) / "run.json"
    if not p.is_file():
        raise DatasetError(f"{path}: not a run directory (run.json is missing)")
    return json.loads(p.read_text())
