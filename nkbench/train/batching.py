"""Operations on teacher-forced ``SequenceBatch`` es for training: rows, steps, devices, poses.

The batches themselves come from :func:`nkbench.replay.inputs.sequence_batch`, the one builder
training and teacher-forced replay share.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from nkbench.models.base import EpisodeContext, SequenceBatch
from nkbench.models.contract import select_rows
from nkbench.replay.inputs import heading_displacements


def take_rows(batch: SequenceBatch, rows: Sequence[int], trim: bool = True) -> SequenceBatch:
    """Rows of a SequenceBatch, trimmed to the longest selected episode when ``trim``."""
    sub = select_rows(batch, list(rows))
    if trim:
        t = int(sub.mask.sum(1).max().item()) if len(rows) else 0
        sub = trim_steps(sub, max(t, 1))
    return sub


def trim_steps(batch: SequenceBatch, t: int) -> SequenceBatch:
    """The first ``t`` steps of every tensor of a SequenceBatch."""

    def cut(x):
        return None if x is None else x[:, :t]

    return SequenceBatch(
        views=cut(batch.views),
        position=cut(batch.position),
        yaw=cut(batch.yaw),
        hint=cut(batch.hint),
        prev_waypoint=cut(batch.prev_waypoint),
        mask=cut(batch.mask),
        context=batch.context,
        lookahead=cut(batch.lookahead),
        stop=cut(batch.stop),
    )


def to_device(batch: SequenceBatch, device: str | torch.device) -> SequenceBatch:
    """A copy of ``batch`` with its tensors on ``device``."""

    def mv(x):
        return None if x is None else x.to(device)

    c = batch.context
    ctx = EpisodeContext(
        instructions=c.instructions,
        start_position=c.start_position.to(device),
        start_yaw=c.start_yaw.to(device),
        episode_index=c.episode_index.to(device),
        reference_paths=c.reference_paths,
        target_positions=mv(c.target_positions),
        seed=c.seed,
    )
    return SequenceBatch(
        views=mv(batch.views),
        position=batch.position.to(device),
        yaw=batch.yaw.to(device),
        hint=batch.hint.to(device),
        prev_waypoint=batch.prev_waypoint.to(device),
        mask=batch.mask.to(device),
        context=ctx,
        lookahead=mv(batch.lookahead),
        stop=mv(batch.stop),
    )


def with_observed_pose(
    batch: SequenceBatch, positions: np.ndarray, yaw: np.ndarray
) -> SequenceBatch:
    """``batch`` with the positions/yaw the model sees replaced (prev_waypoint re-derived)."""
    mask = batch.mask.cpu().numpy()
    prev = heading_displacements(positions, yaw, mask)
    dev = batch.position.device
    f32 = torch.float32
    return SequenceBatch(
        views=batch.views,
        position=torch.as_tensor(positions, dtype=f32, device=dev),
        yaw=torch.as_tensor(yaw, dtype=f32, device=dev),
        hint=batch.hint,
        prev_waypoint=torch.as_tensor(prev, dtype=f32, device=dev),
        mask=batch.mask,
        context=batch.context,
        lookahead=batch.lookahead,
        stop=batch.stop,
    )
