"""Closed-loop throughput: env-steps/s of the batched engine at B = 1,410 against B = 1.

    python benchmarks/bench_sim.py [--batch 1410] [--steps 60] [--checkpoint CKPT]
                                   [--data SMALL_PRESET] [--drift-checkpoint CKPT]

One env-step is one decision of one active episode (views rendered, assistant hint, model
step, sim flight of 5 waypoints with collision checks, localisation). Two workloads:

- the drift benchmark (the target rows): the ``small`` synth preset's test_seen episodes
  repeated to B rows, the eval's default sim (up to 200 decisions), a trained NeuroKalman, so
  episodes end at different decisions; run with and without dropping finished episodes from
  the stepped batch (same results), side by side;
- every row active (the per-decision cost): 4 procedural 1 km maps built in memory, starts and
  targets 50-400 m apart, the default NeuroKalman untrained (unless --checkpoint; timings do not
  depend on the weights), 60 decisions that no episode leaves early. The same ``closed_loop``
  engine runs the big batch, the B = 1 comparison and the scaling curve.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from nkbench.models import EpisodeContext, build_model, load_checkpoint
from nkbench.replay import closed_loop
from nkbench.sim import KinematicSim, RenderProvider, RunTimeAssistant, SimConfig
from nkbench.sim.collision import SceneCollider
from nkbench.world import FEATURE_DIM, VIEW_NAMES, RenderConfig, Scene, SceneSet

PAPER_TEST_SEEN = 1410


def _scenes(n: int = 4, seed: int = 0) -> SceneSet:
    rng = np.random.default_rng(seed)
    out = []
    for s in range(n):
        res, cells = 2.0, 500  # 1 km x 1 km
        h = np.zeros((cells, cells), dtype=np.float32)
        for _ in range(120):  # buildings
            i, j = rng.integers(0, cells - 20, 2)
            w, d = rng.integers(5, 20, 2)
            h[j : j + d, i : i + w] = rng.uniform(8, 60)
        m = 200
        pos = np.column_stack([rng.uniform(-480, 480, (m, 2)), np.full(m, 1.0)])
        out.append(
            Scene(
                f"bench{s}",
                "city",
                np.array([-500.0, -500.0]),
                res,
                h,
                obj_position=pos,
                obj_radius=np.full(m, 1.5, np.float32),
                obj_height=np.full(m, 2.0, np.float32),
                obj_category=["car"] * m,
                obj_color=["red"] * m,
                obj_size=["medium"] * m,
                obj_kind=["vehicle"] * m,
            )
        )
    return SceneSet(out)


def _episodes(scenes: SceneSet, b: int, seed: int = 1, part: tuple[int, int] = (0, 1)):
    rng = np.random.default_rng(seed)
    ids = np.array([scenes.stack.ids[i % len(scenes)] for i in range(b)])
    start = np.column_stack([rng.uniform(-300, 300, (b, 2)), np.full(b, 65.0)])
    ang = rng.uniform(-np.pi, np.pi, b)
    dist = rng.uniform(50, 400, b)
    target = start + np.column_stack([np.cos(ang) * dist, np.sin(ang) * dist, np.full(b, -64)])
    paths = [np.linspace(start[i], target[i] + [0, 0, 10], max(int(dist[i]), 2)) for i in range(b)]
    keep = np.arange(b)[part[0] :: part[1]]
    ids, start, ang, target = ids[keep], start[keep], ang[keep], target[keep]
    paths = [paths[i] for i in keep]
    b = len(keep)
    ctx = EpisodeContext(
        instructions=["fly to the medium red car"] * b,
        start_position=torch.as_tensor(start, dtype=torch.float32),
        start_yaw=torch.as_tensor(ang, dtype=torch.float32),
        episode_index=torch.as_tensor(keep),
        reference_paths=paths,
        target_positions=torch.as_tensor(target, dtype=torch.float32),
    )
    return ids, ctx, target, paths


def measure(
    model,
    scenes: SceneSet,
    b: int,
    max_steps: int,
    seed: int = 0,
    part: tuple[int, int] = (0, 1),
    workers: int | None = None,
) -> dict:
    ids, ctx, target, paths = _episodes(scenes, b, part=part)
    stack = scenes.stack
    rows = stack.index_of(ids)
    sim = KinematicSim(SimConfig(max_steps=max_steps), SceneCollider(stack, rows), workers=workers)
    seeds = ctx.episode_index.numpy() + 7
    prov = RenderProvider(scenes, ids, seeds, target, RenderConfig(), workers=workers)
    asst = RunTimeAssistant("L1", paths, list(VIEW_NAMES), target)
    steps = [0]

    def progress(active_before: int, active_after: int) -> None:
        steps[0] += active_before

    t0 = time.perf_counter()
    res = closed_loop(model, ctx, sim, prov, target, assistant=asst, seed=seed, progress=progress)
    wall = time.perf_counter() - t0
    return {
        "batch": b,
        "env_steps": steps[0],
        "wall_s": wall,
        "rate": steps[0] / wall,
        "timing": res.timing,
    }


_SHARED: dict = {}


def _shard_worker(args: tuple[int, int, int]) -> dict:
    """One of two processes, each stepping half of the batch (``--shard i/2``)."""
    i, batch, steps = args
    torch.set_num_threads(1)
    model, scenes = _SHARED["model"], _SHARED["scenes"]
    measure(model, scenes, 8, 3, workers=1)
    return measure(model, scenes, batch, steps, part=(i, 2), workers=1)


def measure_two_processes(model, scenes: SceneSet, batch: int, steps: int) -> dict:
    """Aggregate env-steps/s of two concurrent processes on the two halves of the batch."""
    import multiprocessing as mp

    _SHARED.update(model=model, scenes=scenes)
    ctx = mp.get_context("fork")
    t0 = time.perf_counter()
    with ctx.Pool(2) as pool:
        parts = pool.map(_shard_worker, [(0, batch, steps), (1, batch, steps)])
    wall = time.perf_counter() - t0
    env = sum(p["env_steps"] for p in parts)
    return {
        "env_steps": env,
        "rate": env / max(p["wall_s"] for p in parts),
        "wall_incl_start_s": wall,
        "parts": parts,
    }


def gru_ceiling(model, b: int, iters: int = 100, repeats: int = 5) -> dict:
    """Rows/s of a bare torch GRUCell with the model's recurrent sizes at batch ``b``.

    The physical reference of an eval step: one recurrent cell update per env-step, no views,
    no sim. Forward only, under no_grad, like eval. Best of ``repeats`` (a ceiling: the run
    least slowed by other work on the machine).
    """
    cell = getattr(model, "prior_gru", None)
    if cell is None:
        cell = torch.nn.GRUCell(67, 64)
    cell = torch.nn.GRUCell(cell.input_size, cell.hidden_size)
    x = torch.randn(b, cell.input_size)
    h = torch.zeros(b, cell.hidden_size)
    rates = []
    with torch.no_grad():
        for _ in range(3):
            h = cell(x, h)
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(iters):
                h = cell(x, h)
            rates.append(b * iters / (time.perf_counter() - t0))
    return {
        "rows_per_s": sorted(rates)[len(rates) // 2],
        "input": cell.input_size,
        "hidden": cell.hidden_size,
    }


CURVE_BATCHES = (1, 10, 100, 1410, 5000)
TAIL_BATCHES = (1, 2, 4, 8, 16, 32, 64)  # the last rows of a shrinking batch


def tail_regime(model, scenes: SceneSet, steps: int, repeats: int = 3) -> dict:
    """Per-decision cost at B = 1..64, where fixed costs dominate (every row active).

    Each batch size is measured ``repeats`` times, interleaved with the others, and the
    fastest kept. Returns per-B milliseconds per decision (whole and per stage) and the
    least-squares line ``ms = fixed + per_row * B``: ``fixed`` is what each decision pays
    whatever its batch.
    """
    best: dict[int, dict] = {}
    for _ in range(repeats):
        for b in TAIL_BATCHES:
            m = measure(model, scenes, b, steps)
            if b not in best or m["wall_s"] < best[b]["wall_s"]:
                best[b] = m
    rows = []
    for b in TAIL_BATCHES:
        m = best[b]
        decisions = m["env_steps"] / b
        rows.append(
            {
                "batch": b,
                "ms_per_decision": 1e3 * m["wall_s"] / decisions,
                "stages_ms": {k: 1e3 * v / decisions for k, v in m["timing"].items()},
            }
        )
    x = np.array([r["batch"] for r in rows], dtype=float)
    y = np.array([r["ms_per_decision"] for r in rows])
    per_row, fixed = np.polyfit(x, y, 1)
    return {"rows": rows, "fixed_ms": float(fixed), "per_row_ms": float(per_row)}


def _tail_rows(tail: dict) -> list[tuple[str, object, str]]:
    out: list[tuple[str, object, str]] = []
    for r in tail["rows"]:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_ms"].items())
        out.append(
            (
                f"tail: B = {r['batch']} ms per decision ({stages})",
                round(r["ms_per_decision"], 2),
                "ms",
            )
        )
    out.append(("tail: fixed cost per decision (line fit over B = 1..64)", round(tail["fixed_ms"], 2), "ms"))  # fmt: skip
    out.append(("tail: cost per row per decision (same fit)", round(1e3 * tail["per_row_ms"], 1), "us"))  # fmt: skip
    return out


def _share_rows(label: str, shares: dict[str, float]) -> list[tuple[str, float, str]]:
    """The time-share rows of one closed-loop run."""
    parts = (
        ("render", "renderer"),
        ("model", "model"),
        ("sim", "sim (flight, collisions, localisation)"),
        ("assistant", "assistant"),
        ("record", "recording"),
    )
    return [(f"{label}: share in {name}", round(100 * shares[k], 1), "%") for k, name in parts]


def drift_benchmark(
    tmp: str,
    batch: int = PAPER_TEST_SEEN,
    data: str | None = None,
    checkpoint: str | None = None,
    train_steps: int = 600,
) -> dict:
    """Closed-loop eval on the drift benchmark, with and without dropping finished episodes.

    The ``small`` preset's test_seen episodes (synth maps, the sim and views eval builds,
    ``dataset_flight``: the default sim flying the dataset's ``fly``, up to 200 decisions,
    detector stop, L1), repeated to ``batch`` rows, each copy with its own episode
    index (its own sim and localisation noise) and render seed. NeuroKalman trained as the
    drift study trains it (``train_steps`` optimisation steps on the preset's training split,
    seed 0, 40-decision windows, 2 DAgger rounds of 96 episodes) unless ``checkpoint`` is
    given: episode lengths are what the comparison is about, and a model trained without
    DAgger ends most episodes within 40 decisions.
    """
    from nkbench.dataset import Dataset
    from nkbench.replay import context_of, goal_positions
    from nkbench.sim.scene_flight import dataset_flight
    from nkbench.train.loop import TrainConfig, train

    t0 = time.perf_counter()
    if data is None:
        from nkbench.synth import generate_benchmark

        data = f"{tmp}/small"
        generate_benchmark(data, preset="small", seed=0)
    t_data = time.perf_counter() - t0
    t0 = time.perf_counter()
    if checkpoint is None:
        checkpoint = train(
            TrainConfig(
                model="neurokalman",
                data=data,
                out=f"{tmp}/nk",
                steps=train_steps,
                window=40,
                dagger_rounds=2,
                dagger_episodes=96,
                seed=0,
            )
        )
    t_train = time.perf_counter() - t0
    ds = Dataset(data)
    model = load_checkpoint(str(checkpoint))
    model.eval()
    test = ds.episodes("test_seen")["episode_index"].tolist()
    idxs = (test * (batch // len(test) + 1))[:batch]
    eb = ds.load_batch(idxs)
    copy = np.arange(batch) // len(test)
    ctx = context_of(eb)
    ctx.episode_index = torch.arange(batch)
    targets = goal_positions(eb)
    scenes = SceneSet.from_dataset(ds)
    # Each copy renders with its own seed; the views and sim are eval's (sim/scene_flight.py).
    meta = eb.meta.assign(render_seed=eb.meta["render_seed"].to_numpy(np.int64) + 100_003 * copy)

    def once(compact: bool) -> dict:
        prov, sim = dataset_flight(ds, meta, targets, scenes)
        asst = RunTimeAssistant("L1", eb.reference_paths, ds.view_names, targets)
        steps = [0]

        marks: list[tuple[float, int]] = []  # (time at the end of a decision, rows it stepped)

        def progress(active_before: int, active_after: int) -> None:
            steps[0] += active_before
            marks.append((time.perf_counter(), active_before))

        t0 = time.perf_counter()
        res = closed_loop(
            model,
            ctx,
            sim,
            prov,
            targets,
            assistant=asst,
            stop_policy="detector",
            progress=progress,
            compact=compact,
        )
        wall = time.perf_counter() - t0
        ends = np.array([m[0] for m in marks])
        spent = np.diff(np.concatenate([[t0], ends]))
        small = np.array([m[1] for m in marks]) <= max(TAIL_BATCHES)
        return {
            "rate": steps[0] / wall,
            "wall_s": wall,
            "env_steps": steps[0],
            "res": res,
            "tail_decisions": int(small.sum()),
            "tail_share": float(spent[small].sum() / wall),
        }

    once(True)  # warm-up: kernels and allocations at these shapes
    runs = {True: [], False: []}
    for _ in range(2):  # interleaved, so other load hits both alike
        for compact in (True, False):
            runs[compact].append(once(compact))
    best = {k: min(v, key=lambda r: r["wall_s"]) for k, v in runs.items()}
    same = all(
        np.array_equal(getattr(best[True]["res"], f), getattr(best[False]["res"], f))
        for f in ("steps", "reason", "position", "flown_points")
    )
    res = best[True]["res"]
    t = res.timing
    total = sum(t.values())
    return {
        "rate": best[True]["rate"],
        "rate_whole": best[False]["rate"],
        "wall_s": best[True]["wall_s"],
        "wall_whole_s": best[False]["wall_s"],
        "env_steps": best[True]["env_steps"],
        "mean_steps": float(res.steps.mean()),
        "max_steps": int(res.steps.max()),
        "active_share": best[True]["env_steps"] / (batch * int(res.steps.max())),
        "tail_decisions": best[True]["tail_decisions"],
        "tail_share": best[True]["tail_share"],
        "shares": {k: v / total for k, v in t.items()},
        "identical": same,
        "t_data": t_data,
        "t_train": t_train,
        "generated": data.startswith(tmp),
        "trained": checkpoint is not None and str(checkpoint).startswith(tmp),
    }


def run(
    batch: int = PAPER_TEST_SEEN,
    steps: int = 60,
    checkpoint: str | None = None,
    threads: int = 1,
    curve: tuple[int, ...] = CURVE_BATCHES,
    data: str | None = None,
    drift_checkpoint: str | None = None,
) -> dict:
    """All measurements; returns the benchmarks/run.py result dict."""
    import tempfile

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        drift = drift_benchmark(tmp, batch, data, drift_checkpoint)
    torch.set_num_threads(threads)
    scenes = _scenes()
    if checkpoint:
        model, label = load_checkpoint(checkpoint), f"neurokalman ({checkpoint})"
    else:
        torch.manual_seed(0)
        model = build_model("neurokalman", {"n_views": len(VIEW_NAMES), "feature_dim": FEATURE_DIM})
        label = "neurokalman (default config, untrained weights)"
    model.eval()
    measure(model, scenes, 8, 3)  # warm-up (allocations, torch kernels)
    # B = 1 too: numba compiles a kernel once per argument layout, and a single row's slices
    # take layouts the batch's do not (in a fresh install that compile landed in the B = 1 row).
    measure(model, scenes, 1, 3)
    big = measure(model, scenes, batch, steps)
    ceiling = gru_ceiling(model, batch)
    one_eps = []
    for i in range(3):
        one_eps.append(measure(model, scenes, 1, steps, seed=i))
    one_rate = sum(m["env_steps"] for m in one_eps) / sum(m["wall_s"] for m in one_eps)
    two = measure_two_processes(model, scenes, batch, steps)
    points = []
    for b in curve:
        if b == 1:
            rate = one_rate
        elif b == batch:
            rate = big["rate"]
        else:
            rate = measure(model, scenes, b, steps)["rate"]
        points.append({"batch": b, "env_steps_per_s": rate, "ceiling_rows_per_s": None})
    tail = tail_regime(model, scenes, steps)
    for p in points:  # the ceiling at each batch, after the eval points (same run)
        p["ceiling_rows_per_s"] = gru_ceiling(
            model, p["batch"], iters=max(20, 20_000 // p["batch"])
        )["rows_per_s"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t = big["timing"]
    total = sum(t.values())
    shares = {k: v / total for k, v in t.items()}
    ds_share = drift["shares"]
    rows = [
        (
            f"drift benchmark: env-steps/s, B = {batch} (finished episodes leave the batch)",
            round(drift["rate"]),
            "steps/s",
        ),
        (
            f"drift benchmark: env-steps/s, B = {batch}, every row stepped to the end",
            round(drift["rate_whole"]),
            "steps/s",
        ),
        (
            "drift benchmark: speed-up from dropping finished episodes",
            round(drift["rate"] / drift["rate_whole"], 2),
            "x",
        ),
        (
            "drift benchmark: decisions per episode, mean / max (running share of B x max)",
            f"{drift['mean_steps']:.0f} / {drift['max_steps']} ({drift['active_share']:.2f})",
            "",
        ),
        (
            f"drift benchmark: decisions with B <= {max(TAIL_BATCHES)} (share of its wall time)",
            f"{drift['tail_decisions']} ({100 * drift['tail_share']:.1f} %)",
            "",
        ),
        *_share_rows("drift benchmark", ds_share),
        (f"every row active: env-steps/s, B = {batch}", round(big["rate"]), "steps/s"),
        ("env-steps/s, B = 1 (same engine)", round(one_rate), "steps/s"),
        (
            f"env-steps/s, B = {batch} as 2 processes x {batch // 2} (--shard i/2)",
            round(two["rate"]),
            "steps/s",
        ),
        (f"speed-up B = {batch} vs B = 1", round(big["rate"] / one_rate, 1), "x"),
        (
            f"ceiling: torch GRUCell({ceiling['input']}, {ceiling['hidden']}) rows/s, B = {batch}",
            round(ceiling["rows_per_s"]),
            "rows/s",
        ),
        (
            "drift benchmark eval / ceiling",
            round(drift["rate"] / ceiling["rows_per_s"], 3),
            "ratio",
        ),
        (
            "every row active: eval / ceiling",
            round(big["rate"] / ceiling["rows_per_s"], 3),
            "ratio",
        ),
        *_share_rows("every row active", shares),
        (f"wall time B = {batch} ({big['env_steps']} env-steps)", round(big["wall_s"], 2), "s"),
    ]
    for p in points:
        rows.append(
            (
                f"scaling: B = {p['batch']:,} env-steps/s (ceiling rows/s)",
                f"{p['env_steps_per_s']:,.0f} ({p['ceiling_rows_per_s']:,.0f})",
                "steps/s",
            )
        )
    rows += _tail_rows(tail)
    from curves import write_curve

    paths = write_curve(
        "eval",
        "batch",
        points,
        ["env_steps_per_s", "ceiling_rows_per_s"],
        title="closed-loop eval: env-steps/s against batch size B (NeuroKalman, 1 process)",
        x_label="episodes stepped as one batch (B)",
        y_label="env-steps/s (ceiling: GRUCell rows/s)",
    )
    return {
        "title": "Closed-loop eval throughput (nkbench.replay.closed_loop)",
        "rows": rows,
        "notes": [
            "drift benchmark (the target rows): the `small` preset's 150 test_seen episodes "
            f"repeated to {batch} rows, each copy with its own episode index (sim and "
            "localisation noise) and render seed; the eval's default sim (up to 200 decisions), "
            "detector stop, L1, GPS; NeuroKalman "
            + (
                "from --drift-checkpoint (trained beforehand as the drift study trains it)"
                if drift_checkpoint
                else "trained as the drift study trains it (600 optimisation steps on the "
                "preset's training split, seed 0, 40-decision windows, 2 DAgger rounds of 96 "
                "episodes)"
            )
            + "; compacted and whole-batch runs interleaved twice, best of each; their "
            f"results identical: {drift['identical']}; time shares from the compacted run",
            f"every row active (the per-decision cost): model: {label}; {threads} torch "
            f"threads; max {steps} decisions per episode, no episode ends before",
            "scenes: 4 procedural 1 km maps (2 m grid, 120 blocks, 200 objects each)",
            "B = 1 is the same engine on 3 single episodes, run one after another",
            "time shares are of the single-process B run; one process uses 1 torch thread and "
            "the renderer's and the sim's default row threads (2; compiled loops release the "
            "GIL), each of the 2 processes 1 of each",
            "ceiling: a bare GRUCell with the model's recurrent sizes, forward under no_grad, "
            "the same batch, same run: one cell update per env-step and nothing else",
            f"1-minute load average at the end: {load:.1f} (other work on the machine slows "
            "every row alike; compare rows of one run, not runs)",
            "scaling curve: " + ", ".join(f"[{p.name}]({p.name})" for p in paths),
            "tail: every row active, B = 1..64 measured 3 times interleaved, fastest kept; "
            "stage times are the engine's own timers (ms per decision); the line's intercept "
            "is the fixed cost a decision pays whatever its batch",
        ],
        "results": {
            "eval_env_steps_per_s": drift["rate"],
            "eval_ceiling_rows_per_s": ceiling["rows_per_s"],
            "eval_share_outside_model": 1.0 - ds_share["model"],
        },
        "raw": {
            "big": big,
            "one": one_eps,
            "two_processes": two,
            "curve": points,
            "tail": tail,
            "drift": {k: v for k, v in drift.items() if k != "shares"},
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=PAPER_TEST_SEEN)
    ap.add_argument("--steps", type=int, default=60, help="max decisions per episode")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", default=None, help="the small preset (default: generate it)")
    ap.add_argument(
        "--drift-checkpoint", default=None, help="NeuroKalman for the drift rows (default: train)"
    )
    ap.add_argument(
        "--tail-only", action="store_true", help="only the B = 1..64 rows (fixed costs; ~1 min)"
    )
    a = ap.parse_args()
    if a.tail_only:
        torch.set_num_threads(a.threads)
        torch.manual_seed(0)
        model = build_model("neurokalman", {"n_views": len(VIEW_NAMES), "feature_dim": FEATURE_DIM})
        model.eval()
        scenes = _scenes()
        measure(model, scenes, 8, 3)
        measure(model, scenes, 1, 3)  # numba's single-row layouts compiled outside the rows
        for name, value, unit in _tail_rows(tail_regime(model, scenes, a.steps)):
            print(f"  {name:<52} {value:>10} {unit}")
        return
    out = run(
        a.batch, a.steps, a.checkpoint, a.threads, data=a.data, drift_checkpoint=a.drift_checkpoint
    )
    print(out["title"])
    for name, value, unit in out["rows"]:
        print(f"  {name:<52} {value:>10} {unit}")
    for n in out["notes"]:
        print(f"  - {n}")


if __name__ == "__main__":
    main()
