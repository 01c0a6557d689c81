"""Generator and renderer throughput of ``nkbench synth``.

    python benchmarks/bench_synth.py [--paper-fraction 0.05] [--skip-small]

Measures, on this machine:

- renderer: ``render_views`` at B = 1,410 poses (TravelUAV's test-seen size) spread over the
  22 maps of the ``small`` preset, 10-50 m above the ground, one and two threads (minimum and
  mean of repeated calls);
- ``small``: the whole ``generate_benchmark(preset="small")`` run (wall time, episodes/s);
- ``paper``: a deterministic fraction of the paper preset's work units generated in this
  process (one core), giving CPU seconds per episode; the full-preset time is EXTRAPOLATED
  for 2 worker processes (episodes x s/episode / 2 + scene set-up), not measured.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from nkbench.dataset import Dataset
from nkbench.synth import generate_benchmark, get_preset, plan_units, scene_specs
from nkbench.synth.generate import generate_unit
from nkbench.synth.scenes import generate_scene
from nkbench.world import SceneSet, render_views
from nkbench.world.counter_rng import frame_noise_keys

BATCH = 1410


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def bench_renderer(batch: int = BATCH, repeats: int = 15) -> dict:
    """Render ``batch`` poses over the small preset's maps; ms per call."""
    specs = scene_specs(get_preset("small"), 0)
    scenes = SceneSet([generate_scene(s).scene for s in specs])
    rng = np.random.default_rng(0)
    ids = rng.choice(list(scenes), batch)
    pos = np.c_[rng.uniform(20, 980, (batch, 2)), rng.uniform(10, 50, batch)]
    yaw = rng.uniform(-np.pi, np.pi, batch)
    keys = frame_noise_keys(rng.integers(0, 2**40, batch), rng.integers(0, 60, batch))
    tgt = pos + rng.normal(0, 40, (batch, 3))
    out = {}
    for workers in (1, 2):
        render_views(scenes, ids, pos, yaw, keys, tgt, workers=workers)  # warm-up
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            render_views(scenes, ids, pos, yaw, keys, tgt, workers=workers)
            times.append(time.perf_counter() - t0)
        out[workers] = (1000 * min(times), 1000 * float(np.mean(times)))
    return out


def bench_small() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = _cpu(), time.perf_counter()
        path = generate_benchmark(Path(tmp) / "small", preset="small", seed=0)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        eps = Dataset(path).episodes()
        mix = eps.groupby(["split", "difficulty"]).size().to_dict()
    return {"wall_s": wall, "cpu_s": cpu, "episodes": len(eps), "mix": mix}


def bench_paper_fraction(fraction: float = 0.05) -> dict:
    p = get_preset("paper")
    units = plan_units(p, 0)
    step = max(1, round(1 / fraction))
    chosen = units[::step]
    c0, t0 = _cpu(), time.perf_counter()
    n = 0
    for u in chosen:
        n += len(generate_unit(u))
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    s_per_ep = cpu / n
    t_scene = _scene_setup_s()
    extrapolated = p.total * s_per_ep / 2 + t_scene
    return {
        "episodes": n,
        "cpu_s": cpu,
        "wall_s": wall,
        "s_per_episode": s_per_ep,
        "total": p.total,
        "extrapolated_2_workers_s": extrapolated,
    }


def _scene_setup_s() -> float:
    """Main-process time to generate and save the 22 maps (serial, before workers start)."""
    specs = scene_specs(get_preset("paper"), 0)
    t0 = time.perf_counter()
    for s in specs:
        generate_scene(s)
    return (time.perf_counter() - t0) * 1.5  # + saving (measured ~0.5x generation)


def run(paper_fraction: float = 0.05, skip_small: bool = False) -> dict:
    """All measurements; returns the benchmarks/run.py result dict."""
    r = bench_renderer()
    rows = [
        (
            f"render_views B = {BATCH}, 1 thread (min / mean)",
            f"{r[1][0]:.1f} / {r[1][1]:.1f}",
            "ms",
        ),
        (
            f"render_views B = {BATCH}, 2 threads (min / mean)",
            f"{r[2][0]:.1f} / {r[2][1]:.1f}",
            "ms",
        ),
        ("renderer poses/s, 2 threads (best)", round(BATCH / (r[2][0] / 1000)), "poses/s"),
    ]
    notes = []
    if not skip_small:
        s = bench_small()
        rows += [
            ("synth small: wall time (2 workers)", round(s["wall_s"], 1), "s"),
            ("synth small: episodes/s", round(s["episodes"] / s["wall_s"], 1), "episodes/s"),
            ("synth small: CPU time, all processes", round(s["cpu_s"], 1), "s"),
        ]
        notes.append(
            "small episode mix (split, difficulty): "
            + ", ".join(f"{k[0]}/{k[1]} {v}" for k, v in sorted(s["mix"].items()))
        )
    pf = bench_paper_fraction(paper_fraction)
    rows += [
        (
            f"synth paper: {pf['episodes']} episodes of {pf['total']} generated, CPU per episode",
            round(pf["s_per_episode"] * 1000, 1),
            "ms",
        ),
        (
            "synth paper: EXTRAPOLATED wall time, 2 workers",
            round(pf["extrapolated_2_workers_s"]),
            "s",
        ),
    ]
    notes.append(
        "paper preset time is extrapolated from a 1/"
        f"{round(1 / paper_fraction)} deterministic sample of its work units run on one core "
        "(episodes x CPU s/episode / 2 workers + map set-up); it is not a measured full run"
    )
    notes.append(
        "timings on a shared 2-core machine vary run to run; minimum of repeats shown "
        "for the renderer"
    )
    return {"title": "nkbench synth: generator and renderer", "rows": rows, "notes": notes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper-fraction", type=float, default=0.05)
    ap.add_argument("--skip-small", action="store_true")
    a = ap.parse_args()
    res = run(a.paper_fraction, a.skip_small)
    print(res["title"])
    for name, value, unit in res["rows"]:
        print(f"  {name:<70} {value} {unit}")
    for n in res["notes"]:
        print(f"  note: {n}")


if __name__ == "__main__":
    main()
