"""Training and teacher-forced replay feed a model identical tensors for the same episodes."""

from __future__ import annotations

import torch

from nkbench.models import MODELS, load_checkpoint
from nkbench.models.traveluav_baseline import TravelUAV
from nkbench.replay import teacher_forced
from nkbench.train import PositionNoise, TrainConfig, train

SEEN: dict[str, list] = {}


class Recorder(TravelUAV):
    """The step-wise baseline, recording every batch it is given."""

    name = "test_recorder"

    def forward_sequence(self, batch):
        SEEN.setdefault("batches", []).append(batch)
        return super().forward_sequence(batch)

    def forward_sequence_reference(self, batch):  # replay's per-step reference form
        SEEN.setdefault("batches", []).append(batch)
        return super().forward_sequence_reference(batch)


def _per_episode(batch) -> dict[int, dict[str, object]]:
    """Each episode's inputs, cut to its real steps (batches differ in padding and order)."""
    out = {}
    c = batch.context
    for row, ep in enumerate(c.episode_index.tolist()):
        n = int(batch.mask[row].sum())
        steps = {
            name: getattr(batch, name)[row, :n]
            for name in ("views", "position", "yaw", "hint", "prev_waypoint", "mask", "lookahead")
        }
        steps |= {
            "start_position": c.start_position[row],
            "start_yaw": c.start_yaw[row],
            "target_positions": c.target_positions[row],
            "instruction": c.instructions[row],
            "reference_path": c.reference_paths[row],
        }
        out[ep] = steps
    return out


def _same(a, b) -> bool:
    if torch.is_tensor(a):
        return (
            a.dtype == b.dtype
            and a.shape == b.shape
            and torch.equal(a.nan_to_num(), b.nan_to_num())
        )
    if hasattr(a, "shape"):
        return a.shape == b.shape and (a == b).all()
    return a == b


def test_training_and_teacher_forced_replay_feed_identical_tensors(dataset, tmp_path, monkeypatch):
    monkeypatch.setitem(MODELS._entries, Recorder.name, Recorder)
    SEEN.clear()
    cfg = TrainConfig(
        model=Recorder.name,
        data=dataset.root,
        out=tmp_path / "ckpt",
        steps=1,
        batch_size=64,  # one batch holds every training episode
        noise=PositionNoise(mode="none"),  # noise changes positions on purpose
        dagger_rounds=0,
    )
    train(cfg)
    trained = _per_episode(SEEN["batches"][0])
    idx = sorted(trained)
    SEEN.clear()
    model = load_checkpoint(tmp_path / "ckpt")
    assert isinstance(model, Recorder)
    teacher_forced(model, dataset.load_batch(idx))
    replayed = _per_episode(SEEN["batches"][0])
    assert sorted(replayed) == idx and len(idx) >= 4
    for ep in idx:
        for name, value in trained[ep].items():
            assert _same(value, replayed[ep][name]), f"episode {ep}: {name} differs"
