"""Closed-loop throughput: env-steps/s of the batched engine at B = 1,410 against B = 1.

    python benchmarks/bench_sim.py [--batch 1410] [--steps 60] [--checkpoint CKPT]

One env-step is one decision of one active episode (views rendered, assistant hint, model
step, sim flight of 5 waypoints with collision checks, localisation). The scene set, the
episodes and the model are built in memory (no dataset needed): 4 procedural 1 km maps with
blocks, starts and targets 50-400 m apart, the default NeuroKalman (untrained weights unless
--checkpoint is given; the timings do not depend on the weights' values). The same
``closed_loop`` engine runs the big batch and the B = 1 comparison.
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


def run(
    batch: int = PAPER_TEST_SEEN,
    steps: int = 60,
    checkpoint: str | None = None,
    threads: int = 1,
    curve: tuple[int, ...] = CURVE_BATCHES,
) -> dict:
    """All measurements; returns the benchmarks/run.py result dict."""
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
    for p in points:  # the ceiling at each batch, after the eval points (same run)
        p["ceiling_rows_per_s"] = gru_ceiling(
            model, p["batch"], iters=max(20, 20_000 // p["batch"])
        )["rows_per_s"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t = big["timing"]
    total = sum(t.values())
    shares = {k: v / total for k, v in t.items()}
    rows = [
        (f"env-steps/s, B = {batch}", round(big["rate"]), "steps/s"),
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
        ("eval / ceiling", round(big["rate"] / ceiling["rows_per_s"], 3), "ratio"),
        ("share in renderer", round(100 * shares["render"], 1), "%"),
        ("share in model", round(100 * shares["model"], 1), "%"),
        ("share in sim (flight, collisions, localisation)", round(100 * shares["sim"], 1), "%"),
        ("share in assistant", round(100 * shares["assistant"], 1), "%"),
        ("share in recording", round(100 * shares["record"], 1), "%"),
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
            f"model: {label}; {threads} torch threads; max {steps} decisions per episode",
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
        ],
        "results": {
            "eval_env_steps_per_s": big["rate"],
            "eval_ceiling_rows_per_s": ceiling["rows_per_s"],
            "eval_share_outside_model": 1.0 - shares["model"],
        },
        "raw": {"big": big, "one": one_eps, "two_processes": two, "curve": points},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=PAPER_TEST_SEEN)
    ap.add_argument("--steps", type=int, default=60, help="max decisions per episode")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    out = run(a.batch, a.steps, a.checkpoint, a.threads)
    print(out["title"])
    for name, value, unit in out["rows"]:
        print(f"  {name:<52} {value:>10} {unit}")
    for n in out["notes"]:
        print(f"  - {n}")


if __name__ == "__main__":
    main()
