"""Teacher-forced replay: expert observations fed to the model, predictions recorded.

The model sees the dataset's own steps (recorded views, positions, yaw, the level's hints,
the previous expert displacement) through ``forward_sequence`` (one call for the batch) or,
with ``use_step=True``, through ``step`` one decision at a time. Errors are against the
dataset's lookahead labels: per step the mean L2 over the K waypoints; ADE is its mean over
the episode's steps and FDE the mean of the K-th waypoint's error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from nkbench.dataset.reader import EpisodeBatch
from nkbench.models.base import EpisodeContext, SequenceBatch


@dataclass
class TeacherForcedResult:
    """Predictions and errors of B episodes, padded to T steps (``mask`` marks real steps)."""

    episode_index: np.ndarray  # (B,)
    mask: np.ndarray  # (B, T)
    waypoints: np.ndarray  # (B, T, K, 3) float32 predictions
    stop_prob: np.ndarray  # (B, T)
    waypoint_error: np.ndarray  # (B, T) mean L2 over K (NaN on padding)
    final_error: np.ndarray  # (B, T) L2 of the K-th waypoint
    ade: np.ndarray  # (B,)
    fde: np.ndarray  # (B,)
    diag: dict[str, np.ndarray] = field(default_factory=dict)  # (B, T)


def context_of(batch: EpisodeBatch, seed: int = 0) -> EpisodeContext:
    """The EpisodeContext of a dataset batch (start poses, instructions, privileged info)."""
    meta = batch.meta
    tgt = np.full((len(batch), 3), np.nan)
    if "target_position" in meta:
        for i, v in enumerate(meta["target_position"].tolist()):
            if v is not None and len(v) == 3:
                tgt[i] = np.asarray(v, dtype=np.float64)
    return EpisodeContext(
        instructions=list(batch.instructions),
        start_position=torch.as_tensor(batch.positions[:, 0], dtype=torch.float32),
        start_yaw=torch.as_tensor(batch.yaw[:, 0], dtype=torch.float32),
        episode_index=torch.as_tensor(batch.episode_index, dtype=torch.long),
        reference_paths=list(batch.reference_paths),
        target_positions=torch.as_tensor(tgt, dtype=torch.float32),
        seed=int(seed),
    )


def sequence_batch(batch: EpisodeBatch, hints: np.ndarray, seed: int = 0) -> SequenceBatch:
    """A SequenceBatch of the recorded steps with the given (B, T) hint indices."""
    prev = np.zeros_like(batch.waypoints)
    prev[:, 1:] = batch.waypoints[:, :-1]
    return SequenceBatch(
        views=None if batch.features is None else torch.as_tensor(batch.features),
        position=torch.as_tensor(batch.positions, dtype=torch.float32),
        yaw=torch.as_tensor(batch.yaw, dtype=torch.float32),
        hint=torch.as_tensor(hints, dtype=torch.long),
        prev_waypoint=torch.as_tensor(prev, dtype=torch.float32),
        mask=torch.as_tensor(batch.mask),
        context=context_of(batch, seed),
        lookahead=torch.as_tensor(batch.lookahead, dtype=torch.float32),
        stop=torch.as_tensor(batch.stop),
    )


def teacher_forced(
    model,
    batch: EpisodeBatch,
    hints: np.ndarray | None = None,
    *,
    use_step: bool = False,
    seed: int = 0,
) -> TeacherForcedResult:
    """Replay B recorded episodes through the model.

    Args:
        model: A NavModel.
        batch: The episodes (``Dataset.load_batch``).
        hints: (B, T) hint indices for the level (default: the dataset's L1 hints).
        use_step: Feed ``model.step`` decision by decision instead of ``forward_sequence``.
        seed: Run seed (for models with randomness).
    """
    hints = batch.hints if hints is None else hints
    seq = sequence_batch(batch, hints, seed)
    k = batch.lookahead.shape[2]
    with torch.no_grad():
        if use_step:
            state = model.init_state(seq.context)
            wps, stops, diags = [], [], {}
            for t in range(seq.position.shape[1]):
                action, state, diag = model.step(seq.observation(t), state)
                wps.append(action.waypoints)
                stops.append(action.stop_logit)
                for n, v in diag.items():
                    if torch.is_tensor(v) and v.shape == (len(batch),):
                        diags.setdefault(n, []).append(v)
            wp = torch.stack(wps, 1)
            logit = torch.stack(stops, 1)
            diag_out = {n: torch.stack(v, 1) for n, v in diags.items()}
        else:
            # The reference form: replay results stay those of the per-step computation.
            fwd = getattr(model, "forward_sequence_reference", model.forward_sequence)
            out = fwd(seq)
            wp, logit, diag_out = out.waypoints, out.stop_logit, out.diag
    pred = wp.detach().float().cpu().numpy()[:, :, :k]
    stop_prob = torch.sigmoid(logit.detach().float()).cpu().numpy()
    err = np.linalg.norm(pred.astype(np.float64) - batch.lookahead.astype(np.float64), axis=-1)
    mask = batch.mask
    wp_err = np.where(mask, err.mean(-1), np.nan)
    fin_err = np.where(mask, err[..., -1], np.nan)
    n = mask.sum(1)
    ade = np.nansum(wp_err, 1) / np.maximum(n, 1)
    fde = np.nansum(fin_err, 1) / np.maximum(n, 1)
    diag = {}
    for name, v in diag_out.items():
        a = v.detach().float().cpu().numpy() if torch.is_tensor(v) else np.asarray(v)
        if a.shape == mask.shape:
            diag[name] = np.where(mask, a, np.nan)
    return TeacherForcedResult(
        episode_index=batch.episode_index.copy(),
        mask=mask.copy(),
        waypoints=pred.astype(np.float32),
        stop_prob=np.where(mask, stop_prob, np.nan),
        waypoint_error=wp_err,
        final_error=fin_err,
        ade=ade,
        fde=fde,
        diag=diag,
    )
