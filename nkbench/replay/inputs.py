"""Model inputs from recorded episodes: the one builder training and replay share.

``sequence_batch`` turns an ``EpisodeBatch`` (numpy, from the dataset) into the
``SequenceBatch`` a model reads; training, teacher-forced replay and DAgger all call it, so a
model sees exactly the same tensors for the same episodes wherever it runs. ``context_of``
builds the per-episode part alone (closed-loop replay starts from it).
"""

from __future__ import annotations

import numpy as np
import torch

from nkbench.dataset.reader import EpisodeBatch
from nkbench.geometry import yaw_rotate_to_body
from nkbench.models.base import EpisodeContext, SequenceBatch


def heading_displacements(positions: np.ndarray, yaw: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """prev_waypoint (B, T, 3): displacement from t-1 to t in the heading frame of t-1.

    Zeros at t = 0 and on padded steps; on recorded positions it equals the dataset's step
    ``waypoint`` of t-1. The closed-loop sim derives it the same way from its position estimate.
    """
    d = np.zeros_like(positions, dtype=np.float64)
    d[:, 1:] = positions[:, 1:] - positions[:, :-1]
    y = np.zeros_like(yaw, dtype=np.float64)
    y[:, 1:] = yaw[:, :-1]
    out = yaw_rotate_to_body(d, y)
    valid = mask.copy()
    valid[:, 0] = False
    return np.where(valid[..., None], out, 0.0)


def target_positions(batch: EpisodeBatch) -> np.ndarray:
    """(B, 3) float64 targets as recorded; NaN rows where an episode has none."""
    out = np.full((len(batch), 3), np.nan)
    if "target_position" in batch.meta.columns:
        for i, v in enumerate(batch.meta["target_position"].tolist()):
            a = None if v is None else np.asarray(v, dtype=np.float64).reshape(-1)
            if a is not None and a.shape == (3,):
                out[i] = a
    return out


def goal_positions(batch: EpisodeBatch) -> np.ndarray:
    """(B, 3) where each episode must arrive: its target, else its reference path's end
    (converted logs have no target object)."""
    tgt = target_positions(batch)
    for i in np.nonzero(~np.isfinite(tgt).all(axis=1))[0]:
        tgt[i] = batch.reference_paths[i][-1]
    return tgt


def context_of(
    batch: EpisodeBatch, seed: int = 0, device: str | torch.device = "cpu"
) -> EpisodeContext:
    """The EpisodeContext of a dataset batch (start poses, instructions, privileged info)."""
    return EpisodeContext(
        instructions=list(batch.instructions),
        start_position=torch.as_tensor(batch.positions[:, 0], dtype=torch.float64, device=device),
        start_yaw=torch.as_tensor(batch.yaw[:, 0], dtype=torch.float32, device=device),
        episode_index=torch.as_tensor(batch.episode_index, dtype=torch.long, device=device),
        reference_paths=list(batch.reference_paths) or None,
        target_positions=torch.as_tensor(target_positions(batch), device=device),
        seed=int(seed),
    )


def sequence_batch(
    batch: EpisodeBatch,
    hints: np.ndarray | None = None,
    *,
    positions: np.ndarray | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
) -> SequenceBatch:
    """The teacher-forced ``SequenceBatch`` of an ``EpisodeBatch`` on ``device``.

    Args:
        batch: Padded episodes from ``Dataset.load_batch``.
        hints: (B, T) hint indices for the level (default: the dataset's L1 hints).
        positions: Positions as the model may see them (B, T, 3), e.g. with odometry drift;
            default the recorded ones. ``prev_waypoint`` is derived from these, like the sim's
            localiser derives it from its estimate.
        device: Torch device of the tensors.
        seed: Stored in the episode context (models with randomness use it).
    """
    pos = batch.positions if positions is None else np.asarray(positions, dtype=np.float64)
    prev = heading_displacements(pos, batch.yaw, batch.mask)
    hints = batch.hints if hints is None else hints
    f32 = torch.float32
    return SequenceBatch(
        views=None
        if batch.features is None
        else torch.as_tensor(batch.features, dtype=f32, device=device),
        position=torch.as_tensor(pos, dtype=f32, device=device),
        yaw=torch.as_tensor(batch.yaw, dtype=f32, device=device),
        hint=torch.as_tensor(hints, dtype=torch.long, device=device),
        prev_waypoint=torch.as_tensor(prev, dtype=f32, device=device),
        mask=torch.as_tensor(batch.mask, dtype=torch.bool, device=device),
        context=context_of(batch, seed, device),
        lookahead=torch.as_tensor(batch.lookahead, dtype=f32, device=device),
        stop=torch.as_tensor(batch.stop, dtype=torch.bool, device=device),
    )
