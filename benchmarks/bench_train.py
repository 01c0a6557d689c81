"""Training throughput: optimisation steps/s of NeuroKalman, TravelUAV and CMA at the demo's
settings, against the step-by-step reference and a same-run GRU forward+backward ceiling.

    python benchmarks/bench_train.py [--data DATASET]

The dataset is the demo's (`small` preset, seed 0, generated into a temporary folder unless
--data names one). One optimisation step is ``nkbench.train.loop.optimisation_step`` (forward
over whole episodes, the loss, backward, gradient clipping, Adam) on a batch of 32 training
episodes drawn as the loop draws them (whole episodes; a second row per model crops them to
the demo plan's training window, as the demo trains). Each model's ``forward_sequence`` (fused
over the episode's steps where the model allows it, its loss on the real steps' flat rows) is
timed with the loop's draw (``draw_batch``) and instruction-parse cache (warm, as after the
first epoch) against its ``forward_sequence_reference`` (the per-step form, kept as the tests'
oracle) with the draw, optimiser and instruction parsing as they were (``take_rows`` then the
crop, per-tensor Adam, no parse cache): the optimisation step before the training-speed work
against the one now, interleaved, medians of repeats.

Ceiling: ``torch.nn.GRU`` with NeuroKalman's recurrent sizes over the same (B, T), forward and
backward of a sum: the cost of one fused recurrent layer through time and nothing else.
Scaling: steps/s against the batch size, to ``scaling_train.csv`` / ``.png``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

MODELS = ("neurokalman", "traveluav", "cma")
CURVE_BATCHES = (8, 16, 32, 64, 128)


def _setup(name: str, ds, subset: list[int], full, seed: int = 0):
    """Model, both optimisers (current and reference form), parameters and config."""
    from nkbench.models import build_model
    from nkbench.train.loop import TrainConfig, make_optimizer

    torch.manual_seed(seed)
    model = build_model(name, {}, ds, episodes=subset)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    cfg = TrainConfig(model=name, data=str(ds.root), out="-")
    opts = {False: make_optimizer(params, cfg), True: make_optimizer(params, cfg, reference=True)}
    return model, opts, params, cfg


def _time_steps(
    model, opts, params, cfg, full, batch: int, n: int, rng, reference: bool, window: int = 0
) -> float:
    """Seconds per optimisation step over ``n`` steps (after one warm-up step); ``window``:
    each episode cropped to that many decisions as the training loop crops them. The draw is
    the loop's (``draw_batch``), or for the reference the one before it (``take_rows`` of the
    whole padded episodes, then the crop)."""
    from nkbench.train.batching import take_rows
    from nkbench.train.loop import optimisation_step
    from nkbench.train.windows import _window, draw_batch

    def draw(rows):
        if reference:
            return _window(take_rows(full, rows), window, rng)
        return draw_batch(full, rows, window, rng)

    opt = opts[reference]
    rows_all = [rng.choice(len(full.mask), batch, replace=False).tolist() for _ in range(n + 1)]
    if not reference:
        # The parse cache as training runs with it: every instruction parsed after the first
        # epoch (the reference steps in between clear it, and parse every batch anew).
        from nkbench.models.encoders import encode_instructions

        encode_instructions(full.context.instructions, model.config.vocab)
    optimisation_step(model, opt, params, draw(rows_all[0]), cfg, reference)
    t0 = time.perf_counter()
    for rows in rows_all[1:]:
        optimisation_step(model, opt, params, draw(rows), cfg, reference)
    return (time.perf_counter() - t0) / n


def _window_mask(full, rows: list[int], window: int, rng) -> torch.Tensor:
    """The mask of a batch drawn and cropped as ``_time_steps`` draws it."""
    from nkbench.train.batching import take_rows
    from nkbench.train.windows import _window

    return _window(take_rows(full, rows), window, rng).mask


def traveluav_multiply_adds(model) -> tuple[int, int]:
    """Multiply-adds per step of TravelUAV's products, forward and backward: the reference
    (the modules through autograd, over the (B, T) steps) and the training trunk."""
    from nkbench.models.encoders import POSE_FEATURES

    c = model.config
    per_view = c.n_views * c.feature_dim * c.view_dim
    fuse = c.n_views * c.view_dim * c.visual_dim
    body1 = (c.visual_dim + c.text_dim + c.hint_dim + POSE_FEATURES) * c.hidden
    rest = c.hidden * c.hidden + c.hidden * (c.k * 3 + 1)
    fwd = per_view + fuse + body1 + rest
    # Reference: weight gradients of every layer, input gradients of all but the first.
    ref = fwd + fwd + (fwd - per_view)
    # Trunk: text and hint columns once per episode; input gradient of the body's first
    # layer for the visual columns only.
    fwd_t = fwd - (c.text_dim + c.hint_dim) * c.hidden
    cur = fwd_t + fwd_t + fuse + c.visual_dim * c.hidden + rest
    return ref, cur


def product_share(
    model, opts, params, cfg, full, batch: int, rng, window: int, n: int = 6
) -> float:
    """Share of the training form's step (wall time, under the profiler) spent in matrix
    products (torch.profiler, their self CPU time)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        per_step = _time_steps(model, opts, params, cfg, full, batch, n, rng, False, window)
    names = ("aten::mm", "aten::addmm", "aten::addmm_", "aten::bmm")
    mm = sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in names)
    return mm * 1e-6 / (n + 1) / per_step  # the warm-up step is profiled too


def gru_ceiling(b: int, t: int, input_size: int, hidden: int, n: int = 10) -> float:
    """Forward+backward passes/s of one nn.GRU layer over (b, t) (best of 3 blocks)."""
    gru = torch.nn.GRU(input_size, hidden, batch_first=True)
    x = torch.randn(b, t, input_size, requires_grad=True)
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            out, _h = gru(x)
            out.sum().backward()
        best = max(best, n / (time.perf_counter() - t0))
    return best


def _dataset(data: str | None, tmp: Path):
    from nkbench.dataset import Dataset

    if data is None:
        from nkbench.synth import generate_benchmark

        data = str(tmp / "small")
        generate_benchmark(data, preset="small", seed=0)
    return Dataset(data)


def run(
    data: str | None = None,
    batch: int = 32,
    repeats: int = 3,
    steps: dict[str, int] | None = None,
    curve: tuple[int, ...] = CURVE_BATCHES,
    threads: int = 1,
) -> dict:
    """Measure and return the benchmarks/run.py result dict."""
    from nkbench.demo import PLANS
    from nkbench.replay.inputs import sequence_batch
    from nkbench.train.loop import with_stop_radius

    window = int(PLANS["small"].train["window"])
    torch.set_num_threads(threads)
    steps = steps or {"neurokalman": 6, "traveluav": 20, "cma": 10}
    med = statistics.median
    rows, notes, points = [], [], []
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        ds = _dataset(data, Path(tmp))
        t_data = time.perf_counter() - t0
        eps = ds.episodes("train")
        subset = [int(i) for i in eps["episode_index"]]
        full = with_stop_radius(sequence_batch(ds.load_batch(subset), seed=0), 10.0)
        b_all, t_max = full.mask.shape
        notes.append(
            f"data: {len(subset)} training episodes of the `small` preset (T up to {t_max} "
            f"steps, {full.views.shape[-2] if full.views is not None else 0} views)"
            + (f", generated in {t_data:.0f} s" if data is None else "")
        )
        rng = np.random.default_rng(0)
        rates: dict[str, float] = {}
        step_s: dict[tuple[str, int], tuple[float, float]] = {}  # (current, reference)
        for name in MODELS:
            model, opts, params, cfg = _setup(name, ds, subset, full)
            has_ref = True
            fused, ref = [], []
            for _ in range(repeats):  # interleaved, so other load hits both alike
                fused.append(
                    _time_steps(model, opts, params, cfg, full, batch, steps[name], rng, False)
                )
                if has_ref:
                    ref.append(
                        _time_steps(model, opts, params, cfg, full, batch, steps[name], rng, True)
                    )
            rates[name] = 1.0 / med(fused)
            rows.append((f"{name}: optimisation steps/s (B = {batch})", rates[name], "steps/s"))
            if has_ref:
                rows.append((f"{name}: reference (per-step) steps/s", 1.0 / med(ref), "steps/s"))
                rows.append((f"{name}: speed-up over the reference", med(ref) / med(fused), "x"))
            results[f"train_speedup_{name}"] = med(ref) / med(fused) if has_ref else 1.0
            # The demo trains on windows of its plan's length, where padding is rarer.
            win_f, win_r = [], []
            for _ in range(repeats):
                args = (model, opts, params, cfg, full, batch, 2 * steps[name], rng)
                win_f.append(_time_steps(*args, False, window=window))
                win_r.append(_time_steps(*args, True, window=window))
            results[f"train_speedup_{name}_windows"] = med(win_r) / med(win_f)
            step_s[name, 0] = (med(fused), med(ref))
            step_s[name, window] = (med(win_f), med(win_r))
            rows.append(
                (
                    f"{name}: speed-up over the reference, {window}-decision windows (demo)",
                    med(win_r) / med(win_f),
                    "x",
                )
            )
        # TravelUAV has no recurrence: its reference was already one batched pass over all
        # (B, T) steps. The training form runs the real steps only, with fewer products per
        # step; what bounds its speed-up is measured here: the share of real steps, the
        # multiply-adds of both forms, and the time the training form spends in products.
        fill = {}
        for w in (0, window):
            picks = [
                _window_mask(full, rng.choice(b_all, batch, replace=False).tolist(), w, rng)
                for _ in range(50)
            ]
            fill[w] = statistics.mean(float(m.float().mean()) for m in picks)
        model, opts, params, cfg = _setup("traveluav", ds, subset, full)
        ref_macs, cur_macs = traveluav_multiply_adds(model)
        share = {
            w: product_share(model, opts, params, cfg, full, batch, rng, w) for w in (0, window)
        }
        bound = {w: ref_macs / cur_macs / fill[w] for w in (0, window)}
        cur_w, ref_w = step_s["traveluav", window]
        notes.append(
            "traveluav is memoryless: its reference already ran as one batched pass over every "
            "(B, T) step. The training form runs the real steps only "
            f"({100 * fill[0]:.0f}% of a whole-episode batch, {100 * fill[window]:.0f}% of a "
            f"{window}-decision one) through a hand-written trunk with "
            f"{100 * (1 - cur_macs / ref_macs):.0f}% fewer multiply-adds per step "
            f"({cur_macs:,} against {ref_macs:,}, forward and backward: the instruction and "
            "hint enter the first layer once per episode, no gradients for data inputs), so "
            f"its matrix products are {bound[0]:.2f}x / {bound[window]:.2f}x fewer (whole / "
            f"windows); they take {100 * share[0]:.0f}% / {100 * share[window]:.0f}% of "
            f"its step (profiled; {1e3 * share[0] * step_s['traveluav', 0][0]:.2f} / "
            f"{1e3 * share[window] * step_s['traveluav', window][0]:.2f} ms of the steps "
            "timed above), the rest is the draw, the inputs, the loss, clipping and Adam. At "
            "windows 2x would need the whole step within half the reference's; the products "
            f"alone take {share[window] * cur_w / (0.5 * ref_w):.0%} of that"
        )
        nk_cell = (67, 64)
        ceiling = gru_ceiling(batch, t_max, *nk_cell)
        results["train_speedup_vs_ceiling"] = rates["neurokalman"] / ceiling
        rows += [
            (
                f"ceiling: nn.GRU{nk_cell} forward+backward over ({batch}, {t_max})",
                ceiling,
                "steps/s",
            ),
            ("neurokalman steps/s / ceiling", rates["neurokalman"] / ceiling, "ratio"),
            ("traveluav steps/s / ceiling", rates["traveluav"] / ceiling, "ratio"),
            ("cma steps/s / ceiling", rates["cma"] / ceiling, "ratio"),
        ]
        for b in curve:
            point = {"batch": b}
            for name in MODELS:
                model, opts, params, cfg = _setup(name, ds, subset, full)
                n = max(2, steps[name] // 2)
                point[f"{name}_steps_per_s"] = 1.0 / _time_steps(
                    model, opts, params, cfg, full, min(b, b_all), n, rng, False
                )
            point["gru_ceiling_steps_per_s"] = gru_ceiling(b, t_max, *nk_cell, n=4)
            points.append(point)
            rows.append(
                (
                    f"scaling: B = {b} steps/s (NK / TU / CMA / ceiling)",
                    " / ".join(
                        f"{point[k]:.3g}"
                        for k in (
                            "neurokalman_steps_per_s",
                            "traveluav_steps_per_s",
                            "cma_steps_per_s",
                            "gru_ceiling_steps_per_s",
                        )
                    ),
                    "steps/s",
                )
            )
    from curves import write_curve

    paths = write_curve(
        "train",
        "batch",
        points,
        [f"{m}_steps_per_s" for m in MODELS] + ["gru_ceiling_steps_per_s"],
        title="training: optimisation steps/s against batch size (whole episodes, 1 thread)",
        x_label="episodes per optimisation step",
        y_label="optimisation steps/s",
    )
    notes += [
        f"{threads} torch thread(s), {repeats} interleaved repeats of {steps} steps, medians",
        f"whole episodes (the target's rows), and the demo's {window}-decision training "
        "windows (the draw inside the timing: `nkbench.train.windows.draw_batch`, one gather of "
        "the kept steps; the reference's `take_rows` then `_window`)",
        "target: each model >= 2x its per-step reference per optimisation step",
        f"1-minute load average at the end: {os.getloadavg()[0]:.1f} (other work on the machine "
        "slows every row alike; compare rows of one run, not runs)",
        "scaling curve: " + ", ".join(f"[{p.name}]({p.name})" for p in paths),
    ]
    return {
        "title": "Training throughput (optimisation steps at the demo's settings)",
        "rows": rows,
        "notes": notes,
        "results": results,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", default=None, help="dataset (default: generate the small preset)")
    ap.add_argument("--batch", type=int, default=32)
    args = ap.parse_args()
    res = run(args.data, args.batch)
    print(res["title"])
    for name, val, unit in res["rows"]:
        print(
            f"  {name}: {val:,.4g} {unit}" if isinstance(val, float) else f"  {name}: {val} {unit}"
        )
    for n in res["notes"]:
        print(f"  - {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
