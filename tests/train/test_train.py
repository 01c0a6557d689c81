"""Teacher-forced training: loss goes down, determinism, subsets, init, batching, noise, CLI."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nkbench.cli.app import app
from nkbench.errors import CheckpointError
from nkbench.models import checkpoint_hash, load_checkpoint
from nkbench.train import (
    PositionNoise,
    TrainConfig,
    TrainError,
    perturb_positions,
    select_subset,
    sequence_batch,
    train,
)


def _history(path):
    return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(open(path / "history.csv"))]


@pytest.mark.parametrize("name", ["neurokalman", "traveluav", "cma"])
def test_short_training_lowers_the_loss(name, dataset_path, tmp_path):
    cfg = TrainConfig(
        model=name,
        data=dataset_path,
        out=tmp_path / "ck",
        steps=50,
        batch_size=8,
        log_every=10,
        lr=3e-3,
    )
    path = train(cfg)
    hist = _history(path)
    assert len(hist) == 5
    assert hist[-1]["loss"] < 0.7 * hist[0]["loss"]
    assert hist[-1]["wp_l1"] < hist[0]["wp_l1"]
    if name == "neurokalman":
        assert hist[0]["aux_l1"] > 0
    info = json.loads((path / "config.json").read_text())
    assert info["train"]["total_steps"] == 50 and info["data"]["n_episodes"] == 36


def test_same_seed_same_weights(dataset_path, tmp_path):
    hashes = []
    for i in range(2):
        cfg = TrainConfig(
            model="neurokalman",
            data=dataset_path,
            out=tmp_path / f"c{i}",
            steps=4,
            batch_size=4,
            seed=7,
        )
        hashes.append(checkpoint_hash(train(cfg)))
    other = train(
        TrainConfig(
            model="neurokalman",
            data=dataset_path,
            out=tmp_path / "c3",
            steps=4,
            batch_size=4,
            seed=8,
        )
    )
    assert hashes[0] == hashes[1] != checkpoint_hash(other)


def test_subsets_are_fixed_uniform_and_keep_difficulty_proportions(dataset):
    eps = dataset.episodes("train")
    a = select_subset(eps, 0.5, seed=0)
    assert a == select_subset(eps, 0.5, seed=0)
    assert a != select_subset(eps, 0.5, seed=1)
    counts = eps.groupby("difficulty").size()
    sub = eps[eps["episode_index"].isin(a)].groupby("difficulty").size()
    for diff, n in counts.items():
        assert sub[diff] == int(np.floor(0.5 * n + 0.5))
    assert select_subset(eps, 1.0, 3) == sorted(eps["episode_index"].tolist())
    with pytest.raises(TrainError):
        select_subset(eps, 0.0, 0)


def test_pretrain_then_finetune_on_a_subset(dataset_path, tmp_path):
    pre = train(TrainConfig(model="traveluav", data=dataset_path, out=tmp_path / "pre", steps=5))
    ft = train(
        TrainConfig(
            model="traveluav",
            data=dataset_path,
            out=tmp_path / "ft",
            steps=5,
            init=pre,
            fraction=0.25,
            subset_seed=2,
        )
    )
    info = json.loads((ft / "config.json").read_text())
    assert info["init_checkpoint"]["sha256"] == checkpoint_hash(pre)
    assert info["init"] == str(pre) and info["fraction"] == 0.25 and info["subset_seed"] == 2
    assert info["data"]["fraction"] == 0.25 and info["data"]["n_episodes"] == 10
    # Vocabulary and view statistics come from the pretrained model, not the subset.
    assert load_checkpoint(ft).config.vocab == load_checkpoint(pre).config.vocab
    # A post-KF wrapper takes a trained model's weights as its inner model.
    kf = train(
        TrainConfig(model="postkf", data=dataset_path, out=tmp_path / "kf", init=pre, steps=0)
    )
    wrapped = load_checkpoint(kf)
    assert wrapped.config.inner == "traveluav"
    inner = load_checkpoint(pre)
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            wrapped.inner.state_dict().values(), inner.state_dict().values(), strict=True
        )
    )
    # An expert shares no encoder with TravelUAV: one line saying so.
    with pytest.raises(CheckpointError, match="shares no encoder tensor"):
        train(TrainConfig(model="expert", data=dataset_path, out=tmp_path / "x", init=pre))


def test_init_from_another_model_copies_the_shared_encoders(dataset_path, tmp_path):
    """The paper's protocol: TravelUAV's view/text/hint encoders start NeuroKalman."""
    pre = train(TrainConfig(model="traveluav", data=dataset_path, out=tmp_path / "tu", steps=3))
    nk = train(
        TrainConfig(
            model="neurokalman",
            data=dataset_path,
            out=tmp_path / "nk",
            init=pre,
            fraction=0.25,
            steps=0,
        )
    )
    info = json.loads((nk / "config.json").read_text())
    rec = info["init_checkpoint"]
    assert rec["model"] == "traveluav" and rec["sha256"] == checkpoint_hash(pre)
    src, dst = load_checkpoint(pre).state_dict(), load_checkpoint(nk).state_dict()
    copied = set(rec["tensors"])
    assert {k.split(".")[0] for k in copied} == {"views_enc", "text_enc", "hint_enc"}
    assert all(
        rec["tensors"][k] == f"traveluav:{k}" and torch.equal(dst[k], src[k]) for k in copied
    )
    # Everything else is NeuroKalman's own, freshly initialised, and listed as such.
    assert set(rec["fresh"]) == set(dst) - copied and "gain_net.weight" in rec["fresh"]
    assert "vocab" in rec["config_from_init"] and "visual_dim" in rec["config_from_init"]
    assert load_checkpoint(nk).config.visual_dim == load_checkpoint(pre).config.visual_dim
    # A width set against the checkpoint: the error names the first tensor that does not fit.
    with pytest.raises(CheckpointError, match=r"tensor views_enc\.\S+ does not fit: \(\d+"):
        train(
            TrainConfig(
                model="neurokalman",
                data=dataset_path,
                out=tmp_path / "bad",
                init=pre,
                steps=0,
                model_config={"view_dim": 8},
            )
        )
    assert not (tmp_path / "bad").exists()


def test_parameter_free_models_still_write_checkpoints(dataset_path, tmp_path):
    path = train(TrainConfig(model="expert", data=dataset_path, out=tmp_path / "e"))
    assert load_checkpoint(path, model="expert").privileged
    assert _history(path) == []


def test_sequence_batch_matches_the_dataset(dataset):
    idx = dataset.episodes("train")["episode_index"].tolist()[:4]
    eb = dataset.load_batch(idx)
    sb = sequence_batch(eb)
    assert sb.views.shape == (4, eb.mask.shape[1], 5, dataset.feature_dim)
    m = eb.mask[:, 1:] & eb.mask[:, :-1]
    prev = sb.prev_waypoint[:, 1:].numpy()
    assert np.allclose(prev[m], eb.waypoints[:, :-1][m], atol=1e-4)
    assert float(sb.prev_waypoint[:, 0].abs().max()) == 0.0
    assert torch.equal(sb.stop, torch.as_tensor(eb.stop))


def test_position_noise_modes(dataset):
    eb = dataset.load_batch(dataset.episodes("train")["episode_index"].tolist()[:6])
    rng = np.random.default_rng(0)
    same, _ = perturb_positions(eb.positions, eb.yaw, eb.mask, PositionNoise(mode="none"), rng)
    assert np.array_equal(same, eb.positions)
    odo, _ = perturb_positions(
        eb.positions, eb.yaw, eb.mask, PositionNoise(mode="odometry", odo_yaw_rate_sigma=0.1), rng
    )
    assert np.allclose(odo[:, 0], eb.positions[:, 0])  # odometry starts at the true start
    err = np.linalg.norm(odo - eb.positions, axis=-1)
    n = eb.mask.sum(1)
    assert np.mean([err[i, n[i] - 1] for i in range(6)]) > np.mean(err[:, 1])  # drift grows


def test_cli_train_writes_a_checkpoint_and_rejects_bad_sets(dataset_path, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(
        app,
        [
            "train",
            "--model",
            "traveluav",
            "--data",
            str(dataset_path),
            "--out",
            str(out),
            "--steps",
            "3",
            "--set",
            "hidden=16",
        ],
    )
    assert res.exit_code == 0, res.output
    assert load_checkpoint(out).config.hidden == 16
    res = runner.invoke(
        app,
        [
            "train",
            "--model",
            "traveluav",
            "--data",
            str(dataset_path),
            "--out",
            str(tmp_path / "bad"),
            "--set",
            "nosuch=1",
        ],
    )
    assert res.exit_code == 1 and "nosuch" in res.output
    res = runner.invoke(
        app,
        [
            "train",
            "--model",
            "traveluav",
            "--data",
            str(dataset_path),
            "--out",
            str(tmp_path / "bad"),
            "--split",
            "nope",
        ],
    )
    assert res.exit_code == 1 and "no split 'nope'" in res.output
    assert not (tmp_path / "bad").exists()
