"""Run-time assistant: which hint (if any) the model gets at each decision, per level.

The hint rules themselves live in ``nkbench.world.assistant_hints`` (shared with the generator,
which stores the L1 hint of every expert step). This module only decides WHEN and WHICH:

- L1: the reference hint every step (TravelUAV ``always_help`` with the reference).
- L2: the reference hint only on steps where help is triggered (deviation from the
  reference, or danger: obstacle proximity, target detected); no hint otherwise.
- L3: rule hints (views only, never the reference) only on triggered steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nkbench.errors import EvalError

LEVELS = ("L1", "L2", "L3")
GROUPS = 4  # length groups of the reference paths
MIN_GROUP_ROWS = 64


def level_support(level: str, *, has_scenes: bool, has_hints: bool, mode: str) -> str | None:
    """None when ``level`` can run on a dataset like this, else the reason (one line)."""
    if level not in LEVELS:
        return f"unsupported level {level!r}; use one of {', '.join(LEVELS)}"
    if level == "L1":
        return None  # the reference hint needs only the pose and the reference path
    if not has_scenes:
        return (
            f"level {level} needs scene geometry (depth and target visibility decide when help "
            "is triggered) and this dataset has none; use --level L1"
        )
    return None


class RunTimeAssistant:
    """Hints for B episodes at run time, using the shared rules of ``nkbench.world.assistant_hints``.

    Args:
        level: "L1", "L2" or "L3".
        reference_paths: B dense reference paths (N_b, 3).
        view_names: The dataset's view names (mapped onto the renderer's view order).
        targets: (B, 3) target positions; L3's "turn toward the target's side" rule uses them.
    """

    def __init__(
        self,
        level: str,
        reference_paths: list[np.ndarray],
        view_names: list[str],
        targets: np.ndarray | None = None,
    ) -> None:
        from nkbench.world import assistant_hints as rules
        from nkbench.world.render import VIEW_NAMES

        if level not in LEVELS:
            raise EvalError(f"unsupported level {level!r}; use one of {', '.join(LEVELS)}")
        self.level = level
        self.rules = rules
        self.view_names = list(view_names)
        b = len(reference_paths)
        # Rows grouped by path length and padded per group (one batch-wide padding to the
        # longest path would waste most of the work); each group keeps a ReferenceIndex so a
        # decision measures only the path chunks near the drone.
        order = np.argsort([len(p) for p in reference_paths], kind="stable")
        n_groups = max(1, min(GROUPS, b // MIN_GROUP_ROWS))
        self._groups = []
        for rows in np.array_split(order, n_groups):
            if len(rows):
                pts, lengths = rules.pad_paths([reference_paths[i] for i in rows])
                index = rules.ReferenceIndex(pts, lengths)
                self._groups.append((rows, pts, lengths, index))
        self._targets = (
            np.full((b, 3), np.nan) if targets is None else np.asarray(targets, dtype=np.float64)
        )
        # Column of each renderer view (front, rear, left, right, down) in the dataset's order.
        missing = [v for v in VIEW_NAMES if v not in self.view_names]
        self._cols = None if missing else [self.view_names.index(v) for v in VIEW_NAMES]

    def _view_arrays(self, views: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
        if views is None or views.min_depth is None or self._cols is None:
            return None, None
        return views.min_depth[:, self._cols], views.target_visible[:, self._cols]

    def hints(
        self,
        step: np.ndarray,
        positions: np.ndarray,
        yaws: np.ndarray,
        views: Any,
        active: np.ndarray,
    ) -> np.ndarray:
        """(B,) hint indices into HINT_WORDS for this decision, -1 where no hint is given."""
        r = self.rules
        b = len(positions)
        depth, visible = self._view_arrays(views)
        if self.level != "L1" and depth is None:
            raise EvalError(f"level {self.level} needs rendered depth and target visibility")
        if self.level in ("L1", "L2"):
            down = None if depth is None else depth[:, r.DOWN]
            h = self._per_group(r.reference_hint, positions, yaws, step, down)
            if self.level == "L2":
                dev = self._per_group(r.reference_deviation, positions)
                h = np.where(r.help_triggered(depth, visible, deviation_m=dev), h, r.NO_HINT)
        else:
            rel = self._targets - positions
            bearing = np.arctan2(rel[:, 1], rel[:, 0]) - yaws
            side = np.sign(np.sin(bearing))
            side = np.where(np.isfinite(side), side, 0.0)
            h = r.rule_hint(depth, visible, side)
            h = np.where(r.help_triggered(depth, visible), h, r.NO_HINT)
        h = np.asarray(h, dtype=np.int64).reshape(b)
        return np.where(active, h, -1)

    def _per_group(self, fn, positions, yaws=None, step=None, down=None) -> np.ndarray:
        """``fn`` of the reference rules evaluated group by group, back in row order."""
        out = None
        for rows, pts, lengths, index in self._groups:
            if yaws is None:
                v = fn(positions[rows], pts, lengths, index=index)
            else:
                dg = None if down is None else down[rows]
                v = fn(positions[rows], yaws[rows], step[rows], pts, lengths, dg, index=index)
            if out is None:
                out = np.empty(len(positions), dtype=np.asarray(v).dtype)
            out[rows] = v
        return out

    def replay_hints(
        self, batch: Any, scenes: Any, render_config: Any, targets: np.ndarray
    ) -> np.ndarray:
        """(B, T) hints of the level at the recorded (expert) poses of a dataset batch.

        Without scenes (L1 only) the views are unknown and the down-clearance rule is skipped.
        """
        from nkbench.sim.observations import RenderProvider

        meta = batch.meta
        provider = (
            None
            if scenes is None
            else RenderProvider(
                scenes,
                meta["scene_id"].astype(str).to_numpy(),
                meta["render_seed"].to_numpy(np.int64),
                targets,
                render_config,
                view_names=self.view_names,
            )
        )
        b, t = batch.mask.shape
        out = np.full((b, t), -1, dtype=np.int64)
        for s in range(t):
            steps = np.full(b, s, dtype=np.int64)
            views = (
                None
                if provider is None
                else provider.observe(batch.positions[:, s], batch.yaw[:, s], steps)
            )
            out[:, s] = self.hints(
                steps, batch.positions[:, s], batch.yaw[:, s], views, batch.mask[:, s]
            )
        return out
