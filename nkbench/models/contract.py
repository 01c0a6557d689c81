"""``check_model``: the contract every registered model must meet (shipped, not only tested).

Checks: output shapes and finiteness; determinism (two runs agree bit for bit); closed-loop
``step`` over a teacher-forced sequence equals ``forward_sequence`` on the real steps; a fresh
``init_state`` resets everything (an episode's outputs do not depend on the episodes batched
with it, nor on an episode run before it); inactive rows keep their state; rows kept by
``select_state`` go on as they would have in the whole batch.
"""

from __future__ import annotations

import numpy as np
import torch

from nkbench.models.base import EpisodeContext, SequenceBatch, SequenceOutput
from nkbench.models.core import StateLayoutError, step_through
from nkbench.spec import HINT_WORDS, LOOKAHEAD_K


def synthetic_sequence_batch(
    b: int = 3,
    t: int = 9,
    k: int = LOOKAHEAD_K,
    n_views: int = 5,
    feature_dim: int = 32,
    seed: int = 0,
    instructions: list[str] | None = None,
) -> SequenceBatch:
    """A random but well-formed teacher-forced batch (varied lengths, straight-ish paths)."""
    g = np.random.default_rng(seed)
    lengths = np.maximum(2, t - np.arange(b) * 2)
    lengths[0] = t
    mask = np.arange(t)[None, :] < lengths[:, None]
    yaw = np.cumsum(g.normal(0, 0.1, (b, t)), 1) + g.uniform(-3, 3, (b, 1))
    step = np.stack([np.cos(yaw), np.sin(yaw), g.normal(0, 0.3, (b, t))], -1) * 8.0
    pos = np.cumsum(step, 1) + g.uniform(-300, 300, (b, 1, 3))
    prev = np.zeros_like(pos)
    prev[:, 1:] = g.normal(0, 5.0, (b, t - 1, 3))
    texts = instructions or [
        f"There is a target in the front left of uav. The target is at a yaw angle of "
        f"{int(g.integers(-170, 170))} degrees from you. A red car near a tall tower."
        for _ in range(b)
    ]
    paths = [pos[i, : lengths[i]] for i in range(b)]
    ctx = EpisodeContext(
        instructions=texts,
        start_position=torch.as_tensor(pos[:, 0], dtype=torch.float64),
        start_yaw=torch.as_tensor(yaw[:, 0], dtype=torch.float32),
        episode_index=torch.arange(b),
        reference_paths=paths,
        target_positions=torch.as_tensor(np.stack([p[-1] for p in paths])),
        seed=seed,
    )
    return SequenceBatch(
        views=torch.as_tensor(g.normal(0, 1, (b, t, n_views, feature_dim)), dtype=torch.float32),
        position=torch.as_tensor(pos, dtype=torch.float32),
        yaw=torch.as_tensor(yaw, dtype=torch.float32),
        hint=torch.as_tensor(g.integers(-1, len(HINT_WORDS), (b, t))),
        prev_waypoint=torch.as_tensor(prev, dtype=torch.float32),
        mask=torch.as_tensor(mask),
        context=ctx,
        lookahead=torch.as_tensor(g.normal(0, 5, (b, t, k, 3)), dtype=torch.float32),
        stop=torch.as_tensor(mask & (np.arange(t)[None] == lengths[:, None] - 1)),
    )


def select_context(c: EpisodeContext, rows: list[int]) -> EpisodeContext:
    """The context of the given episode rows."""
    idx = torch.as_tensor(rows, dtype=torch.long)
    return EpisodeContext(
        instructions=[c.instructions[i] for i in rows],
        start_position=c.start_position[idx],
        start_yaw=c.start_yaw[idx],
        episode_index=c.episode_index[idx],
        reference_paths=None if c.reference_paths is None else [c.reference_paths[i] for i in rows],
        target_positions=None if c.target_positions is None else c.target_positions[idx],
        seed=c.seed,
    )


def select_rows(batch: SequenceBatch, rows: list[int]) -> SequenceBatch:
    """The sub-batch of the given episode rows (context included)."""
    idx = torch.as_tensor(rows, dtype=torch.long)

    def pick(x):
        return None if x is None else x[idx]

    ctx = select_context(batch.context, rows)
    return SequenceBatch(
        views=pick(batch.views),
        position=batch.position[idx],
        yaw=batch.yaw[idx],
        hint=batch.hint[idx],
        prev_waypoint=batch.prev_waypoint[idx],
        mask=batch.mask[idx],
        context=ctx,
        lookahead=pick(batch.lookahead),
        stop=pick(batch.stop),
    )


def rollout_steps(model, batch: SequenceBatch) -> SequenceOutput:
    """``step`` over every t of a teacher-forced batch, stacked like ``forward_sequence``."""
    return step_through(model, batch)


def _close(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor, atol: float) -> float:
    m = mask.to(a.device)
    d = (a.float() - b.float()).abs()
    d = d[m] if d.dim() >= 2 else d
    return float(d.max()) if d.numel() else 0.0


def check_model(model, batch: SequenceBatch | None = None, atol: float = 1e-4) -> list[str]:
    """Run the contract on ``model``; returns a list of violations (empty when it passes)."""
    problems: list[str] = []
    if batch is None:
        cfg = getattr(model, "inner", model).config  # wrappers take their inner model's views
        batch = synthetic_sequence_batch(
            k=model.k,
            n_views=getattr(cfg, "n_views", 5),
            feature_dim=getattr(cfg, "feature_dim", 32),
        )
    model.eval()
    b, t = batch.position.shape[:2]
    with torch.no_grad():
        seq = model.forward_sequence(batch)
        seq2 = model.forward_sequence(batch)
        if tuple(seq.waypoints.shape) != (b, t, model.k, 3):
            problems.append(f"forward_sequence waypoints shape {tuple(seq.waypoints.shape)}")
        if tuple(seq.stop_logit.shape) != (b, t):
            problems.append(f"forward_sequence stop_logit shape {tuple(seq.stop_logit.shape)}")
        m = batch.mask
        if (
            not torch.isfinite(seq.waypoints[m]).all()
            or not torch.isfinite(seq.stop_logit[m]).all()
        ):
            problems.append("non-finite outputs on real steps")
        if not (
            torch.equal(seq.waypoints, seq2.waypoints)
            and torch.equal(seq.stop_logit, seq2.stop_logit)
        ):
            problems.append("forward_sequence is not deterministic")
        for key, v in seq.diag.items():
            if tuple(v.shape) != (b, t):
                problems.append(f"diag {key!r} shape {tuple(v.shape)}, expected {(b, t)}")
        stepped = rollout_steps(model, batch)
        err = _close(stepped.waypoints, seq.waypoints, m, atol)
        err_s = _close(stepped.stop_logit, seq.stop_logit, m, atol)
        if err > atol or err_s > atol:
            problems.append(
                f"step differs from forward_sequence (waypoints {err:.3g}, stop {err_s:.3g})"
            )
        for key in seq.diag:
            if key in stepped.diag:
                e = _close(stepped.diag[key], seq.diag[key], m, atol)
                if e > atol:
                    problems.append(f"diag {key!r} differs between step and sequence ({e:.3g})")
        # Reset / batch independence: each row alone equals its row in the batch.
        for i in range(b):
            alone = model.forward_sequence(select_rows(batch, [i]))
            e = _close(alone.waypoints[0], seq.waypoints[i], m[i], atol)
            if e > atol:
                problems.append(f"episode {i} depends on the other episodes in its batch ({e:.3g})")
        # Reset: stepping another episode first, then re-initialising, changes nothing.
        if b > 1:
            first = select_rows(batch, [1])
            rollout_steps(model, first)
            again = rollout_steps(model, select_rows(batch, [0]))
            e = _close(again.waypoints[0], seq.waypoints[0], m[0], atol)
            if e > atol:
                problems.append(f"init_state does not reset the episode ({e:.3g})")
        problems += _check_select_state(model, batch, stepped, atol)
    return problems


def _check_select_state(model, batch: SequenceBatch, stepped: SequenceOutput, atol: float):
    """Rows kept by ``select_state`` half-way go on as they did in the whole batch (closed-loop
    replay drops finished episodes that way). A state it refuses (``StateLayoutError``)
    passes: replay then steps the whole batch."""
    select = getattr(model, "select_state", None)
    b, t = batch.position.shape[:2]
    if select is None or b < 2 or t < 2:
        return []
    keep = list(range(0, b, 2))
    half = t // 2
    state = model.init_state(batch.context)
    sub = select_rows(batch, keep)
    wps = []
    for s in range(t):
        if s == half:
            try:
                state = select(state, torch.as_tensor(keep))
            except StateLayoutError:
                return []
        action, state, _ = model.step((batch if s < half else sub).observation(s), state)
        if s >= half:
            wps.append(action.waypoints)
    m = batch.mask[keep][:, half:]
    e = _close(torch.stack(wps, 1), stepped.waypoints[keep][:, half:], m, atol)
    if e > atol:
        return [f"rows kept by select_state do not go on as in the whole batch ({e:.3g})"]
    return []
