"""The training forms (fused over steps, packed real steps, hand-written recurrences, padded
LSTM runs, fused Adam) give the reference forms' outputs, gradients and loss curve within
float rounding."""

from __future__ import annotations

import csv
import functools

import pytest
import torch

import nkbench.train.loop as loop
import nkbench.train.loss as train_loss
import nkbench.train.windows as windows
from nkbench.models import build_model
from nkbench.replay.inputs import sequence_batch
from nkbench.train import TrainConfig, train


def _pair(model, batch):
    outs = {}
    for name in ("forward_sequence", "forward_sequence_reference"):
        model.zero_grad()
        out = getattr(model, name)(batch)
        m = batch.mask
        loss = out.waypoints[m].abs().mean() + out.stop_logit[m].sigmoid().mean()
        for v in out.aux.values():
            loss = loss + v[m].abs().mean()
        loss.backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        outs[name] = (out, grads)
    return outs["forward_sequence"], outs["forward_sequence_reference"]


def _close(a, b, m, tol=2e-5):
    assert torch.allclose(a[m], b[m], atol=tol, rtol=1e-4), float((a[m] - b[m]).abs().max())


@pytest.mark.parametrize(
    "name,config",
    [
        ("neurokalman", {}),
        ("neurokalman", {"memory_size": 3, "memory_threshold": 0.0}),
        ("neurokalman", {"gain": "fixed"}),
        ("traveluav", {}),
        ("cma", {}),
        ("postkf", {"inner": "neurokalman"}),
    ],
)
def test_training_forward_equals_the_reference(dataset, name, config):
    torch.manual_seed(0)
    ep = [int(i) for i in dataset.episodes("train")["episode_index"]][:12]
    model = build_model(name, config, dataset, episodes=ep).train()
    batch = sequence_batch(dataset.load_batch(ep))
    assert not bool(batch.mask.all())  # episodes of different lengths: padding is exercised
    (fast, g_fast), (ref, g_ref) = _pair(model, batch)
    m = batch.mask
    _close(fast.waypoints, ref.waypoints, m)
    _close(fast.stop_logit, ref.stop_logit, m)
    for key in ref.aux:
        _close(fast.aux[key], ref.aux[key], m)
    for key in ref.diag:
        _close(fast.diag[key].float(), ref.diag[key].float(), m)
    assert g_fast.keys() == g_ref.keys()
    for key in g_ref:
        assert torch.allclose(g_fast[key], g_ref[key], atol=1e-6, rtol=1e-3), key


def test_neurokalman_masks_with_gaps_take_the_general_path(dataset):
    """Steps inactive in the middle (not how batches are built) still give the reference."""
    torch.manual_seed(1)
    ep = [int(i) for i in dataset.episodes("train")["episode_index"]][:6]
    model = build_model("neurokalman", {"memory_threshold": 0.0}, dataset, episodes=ep).train()
    batch = sequence_batch(dataset.load_batch(ep))
    batch.mask[0, 2:4] = False
    batch.mask[1, 0] = False
    (fast, _), (ref, _) = _pair(model, batch)
    _close(fast.waypoints, ref.waypoints, batch.mask)
    _close(fast.diag["memory_size"], ref.diag["memory_size"], batch.mask)


def _losses(path):
    return [float(r["loss"]) for r in csv.DictReader(open(path / "history.csv"))]


@pytest.mark.parametrize("window", [0, 10])
@pytest.mark.parametrize("name", ["neurokalman", "traveluav", "cma"])
def test_same_loss_curve_as_the_reference_step(name, window, dataset_path, tmp_path, monkeypatch):
    cfg = dict(
        model=name, data=dataset_path, steps=12, batch_size=8, log_every=1, seed=3, window=window
    )
    fast = train(TrainConfig(out=tmp_path / "fast", **cfg, dagger_rounds=0))
    monkeypatch.setattr(
        loop, "optimisation_step", functools.partial(loop.optimisation_step, reference=True)
    )
    monkeypatch.setattr(
        loop, "make_optimizer", functools.partial(loop.make_optimizer, reference=True)
    )
    ref = train(TrainConfig(out=tmp_path / "ref", **cfg, dagger_rounds=0))
    a, b = _losses(fast), _losses(ref)
    assert len(a) == len(b) == 12
    # Float rounding only (fused Adam, reordered sums, hand-written backward passes): the
    # logged curves (6 decimals) agree to well under 1e-5.
    assert max(abs(x - y) / abs(y) for x, y in zip(a, b, strict=True)) < 1e-5, (a, b)


@pytest.mark.parametrize("window", [0, 5, 12, 100])
def test_draw_batch_is_take_rows_then_the_window(dataset, window):
    """One gather per tensor gives the old draw's values and makes the same rng draws."""
    import numpy as np

    from nkbench.train.batching import take_rows

    ep = [int(i) for i in dataset.episodes("train")["episode_index"]]
    full = sequence_batch(dataset.load_batch(ep))
    rows = [5, 0, 17, 3, 11, 2]
    hint = torch.randint(-1, 5, (len(rows), full.mask.shape[1] + 3))
    a_rng, b_rng = np.random.default_rng(4), np.random.default_rng(4)
    picked = take_rows(full, rows)
    for h in (None, hint):
        if h is not None:
            picked.hint = h[:, : picked.hint.shape[1]]
        old = windows._window(picked, window, a_rng)
        new = windows.draw_batch(full, rows, window, b_rng, hint=h)
        for key in ("views", "position", "yaw", "hint", "prev_waypoint", "mask", "lookahead"):
            x, y = getattr(old, key), getattr(new, key)
            assert x.dtype == y.dtype and torch.equal(x, y), key
        assert torch.equal(old.stop, new.stop)
        assert new.context.instructions == old.context.instructions
        for key in ("start_position", "start_yaw", "episode_index"):
            assert torch.equal(getattr(old.context, key), getattr(new.context, key))
        assert a_rng.integers(1 << 30) == b_rng.integers(1 << 30)


@pytest.mark.parametrize("name", ["neurokalman", "traveluav", "cma"])
def test_the_real_steps_loss_is_the_masked_loss(dataset, name):
    """The loss on a form's flat real-step rows (hand-written backward) gives the masked
    loss over the padded outputs and its gradients."""
    import dataclasses

    import numpy as np

    torch.manual_seed(2)
    ep = [int(i) for i in dataset.episodes("train")["episode_index"]]
    model = build_model(name, {}, dataset, episodes=ep).train()
    full = sequence_batch(dataset.load_batch(ep))
    batch = windows.draw_batch(full, list(range(10)), 12, np.random.default_rng(0))
    assert not bool(batch.mask.all())
    cfg = TrainConfig(model=name, data="-", out="-")
    results = []
    for flat in (True, False):
        model.zero_grad()
        out = model.forward_sequence(batch)
        assert out.real is not None
        assert sorted(out.real.index.tolist()) == batch.mask.reshape(-1).nonzero()[:, 0].tolist()
        if not flat:
            out = dataclasses.replace(out, real=None)
        parts = train_loss.sequence_loss(out, batch, cfg)
        parts["loss"].backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        results.append(({k: float(v.detach()) for k, v in parts.items()}, grads))
    (p_flat, g_flat), (p_mask, g_mask) = results
    assert p_flat["aux_l1"] > 0 or name != "neurokalman"
    for key in p_mask:
        assert p_flat[key] == pytest.approx(p_mask[key], rel=1e-6, abs=1e-7), key
    assert g_flat.keys() == g_mask.keys()
    for key in g_mask:
        assert torch.allclose(g_flat[key], g_mask[key], atol=1e-7, rtol=1e-4), key


@pytest.mark.parametrize("name", ["traveluav", "cma"])
def test_training_forward_without_views_equals_the_reference(dataset, name):
    """A dataset without view features: the training forms see the standardised mean views
    (zeros), as the reference does."""
    import dataclasses

    torch.manual_seed(5)
    ep = [int(i) for i in dataset.episodes("train")["episode_index"]][:8]
    model = build_model(name, {}, dataset, episodes=ep).train()
    batch = dataclasses.replace(sequence_batch(dataset.load_batch(ep)), views=None)
    (fast, g_fast), (ref, g_ref) = _pair(model, batch)
    _close(fast.waypoints, ref.waypoints, batch.mask)
    _close(fast.stop_logit, ref.stop_logit, batch.mask)
    for key in g_ref:
        assert torch.allclose(g_fast[key], g_ref[key], atol=1e-6, rtol=1e-3), key


@pytest.mark.parametrize("max_norm", [1e-3, 1.0, 1e6])
def test_clip_gradients_is_torchs_clip_bit_for_bit(dataset, max_norm):
    torch.manual_seed(4)
    ep = [int(i) for i in dataset.episodes("train")["episode_index"]][:8]
    model = build_model("cma", {}, dataset, episodes=ep).train()
    batch = sequence_batch(dataset.load_batch(ep))
    grads = []
    for clip in (loop.clip_gradients, torch.nn.utils.clip_grad_norm_):
        model.zero_grad()
        out = model.forward_sequence(batch)
        (out.waypoints[batch.mask].abs().mean() * 100).backward()
        params = [p for p in model.parameters() if p.requires_grad]
        total = clip(params, max_norm)
        grads.append((float(total), [p.grad.clone() for p in params if p.grad is not None]))
    (t_a, g_a), (t_b, g_b) = grads
    assert t_a == t_b
    assert len(g_a) == len(g_b) and all(torch.equal(a, b) for a, b in zip(g_a, g_b, strict=True))
