"""Checkpoints: round trip, safetensors only, one clear line for every mismatch."""

from __future__ import annotations

import json

import pytest
import torch

from nkbench.errors import CheckpointError
from nkbench.models import build_model, load_checkpoint, save_checkpoint
from nkbench.models.contract import synthetic_sequence_batch


@pytest.mark.parametrize("name", ["neurokalman", "cma", "postkf", "fixed"])
def test_round_trip_gives_identical_outputs(name, dataset, tmp_path):
    torch.manual_seed(1)
    model = build_model(name, dataset=dataset).eval()
    path = save_checkpoint(model, tmp_path / "ck", {"data": {"fingerprint": dataset.fingerprint}})
    assert {p.name for p in path.iterdir()} == {"config.json", "model.safetensors", "history.csv"}
    loaded = load_checkpoint(path, model=name)
    assert loaded.checkpoint_info["data"]["fingerprint"] == dataset.fingerprint
    assert loaded.config == model.config
    batch = synthetic_sequence_batch(n_views=5, feature_dim=dataset.feature_dim)
    with torch.no_grad():
        a, b = model.forward_sequence(batch), loaded.forward_sequence(batch)
    assert torch.equal(a.waypoints, b.waypoints)
    # View statistics are buffers: they travel with the weights.
    if name == "neurokalman":
        assert torch.equal(loaded.views_enc.feat_std, model.views_enc.feat_std)


def _one_line(excinfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg
    return msg


def test_wrong_model_and_mismatched_config(dataset, tmp_path):
    path = save_checkpoint(build_model("cma", dataset=dataset), tmp_path / "ck")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path, model="neurokalman")
    assert "for model 'cma', not 'neurokalman'" in _one_line(e)
    cfg = json.loads((path / "config.json").read_text())
    cfg["config"]["hidden"] = 16
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    assert "do not match" in _one_line(e)
    cfg["config"]["bogus"] = 1
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    assert "bogus" in _one_line(e)


def test_missing_and_foreign_directories(tmp_path):
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(tmp_path / "nothing")
    _one_line(e)
    (tmp_path / "x").mkdir()
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_checkpoint(tmp_path / "x")
    (tmp_path / "x" / "config.json").write_text('{"format": "other"}')
    with pytest.raises(CheckpointError, match="not a nkbench-checkpoint"):
        load_checkpoint(tmp_path / "x")
