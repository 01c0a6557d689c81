"""Teacher-forced batches: ``EpisodeBatch`` (numpy, from the dataset) -> ``SequenceBatch``.

Shared by training and teacher-forced replay so both feed models exactly the same inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from nkbench.dataset import EpisodeBatch
from nkbench.geometry import yaw_rotate_to_body
from nkbench.models.base import EpisodeContext, SequenceBatch
from nkbench.models.contract import select_rows


def heading_displacements(positions: np.ndarray, yaw: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """prev_waypoint (B, T, 3): displacement from t-1 to t in the heading frame of t-1.

    Zeros at t = 0 and on padded steps; equals the dataset's step ``waypoint`` of t-1.
    """
    d = np.zeros_like(positions, dtype=np.float64)
    d[:, 1:] = positions[:, 1:] - positions[:, :-1]
    y = np.zeros_like(yaw, dtype=np.float64)
    y[:, 1:] = yaw[:, :-1]
    out = yaw_rotate_to_body(d, y)
    valid = mask.copy()
    valid[:, 0] = False
    return np.where(valid[..., None], out, 0.0)


def _targets(batch: EpisodeBatch) -> torch.Tensor | None:
    if "target_position" not in batch.meta.columns:
        return None
    rows = []
    for v in batch.meta["target_position"]:
        a = None if v is None else np.asarray(v, dtype=np.float64).reshape(-1)
        rows.append(a if a is not None and a.shape == (3,) else np.full(3, np.nan))
    return torch.as_tensor(np.stack(rows))


def sequence_batch(
    batch: EpisodeBatch,
    device: str | torch.device = "cpu",
    positions: np.ndarray | None = None,
    seed: int = 0,
) -> SequenceBatch:
    """The teacher-forced ``SequenceBatch`` of an ``EpisodeBatch`` on ``device``.

    Args:
        batch: Padded episodes from ``Dataset.load_batch``.
        device: Torch device of the tensors.
        positions: Positions as the model may see them (B, T, 3), e.g. with odometry drift;
            default the recorded ones. ``prev_waypoint`` is derived from these, like the sim's
            localiser derives it from its estimate.
        seed: Stored in the episode context (models with randomness use it).
    """
    pos = batch.positions if positions is None else np.asarray(positions, dtype=np.float64)
    prev = heading_displacements(pos, batch.yaw, batch.mask)
    ctx = EpisodeContext(
        instructions=list(batch.instructions),
        start_position=torch.as_tensor(batch.positions[:, 0], dtype=torch.float64, device=device),
        start_yaw=torch.as_tensor(batch.yaw[:, 0], dtype=torch.float32, device=device),
        episode_index=torch.as_tensor(batch.episode_index, dtype=torch.long, device=device),
        reference_paths=list(batch.reference_paths) or None,
        target_positions=None if (tp := _targets(batch)) is None else tp.to(device),
        seed=seed,
    )
    f32 = torch.float32
    return SequenceBatch(
        views=None
        if batch.features is None
        else torch.as_tensor(batch.features, dtype=f32, device=device),
        position=torch.as_tensor(pos, dtype=f32, device=device),
        yaw=torch.as_tensor(batch.yaw, dtype=f32, device=device),
        hint=torch.as_tensor(batch.hints, dtype=torch.long, device=device),
        prev_waypoint=torch.as_tensor(prev, dtype=f32, device=device),
        mask=torch.as_tensor(batch.mask, dtype=torch.bool, device=device),
        context=ctx,
        lookahead=torch.as_tensor(batch.lookahead, dtype=f32, device=device),
        stop=torch.as_tensor(batch.stop, dtype=torch.bool, device=device),
    )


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
