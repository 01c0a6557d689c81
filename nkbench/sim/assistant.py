"""Run-time assistant: which hint (if any) the model gets at each decision, per level.

The hint rules themselves live in ``nkbench.world.assistant`` (shared with the generator,
which stores the L1 hint of every expert step). This module only decides WHEN and WHICH:

- L1: the reference hint every step (TravelUAV ``always_help`` with the reference).
- L2: the reference hint only on steps where help is triggered (deviation from the
  reference, or danger: obstacle proximity, target detected); no hint otherwise.
- L3: rule hints (views only, never the reference) only on triggered steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nkbench.errors import EvalError

LEVELS = ("L1", "L2", "L3")


def level_support(level: str, *, has_scenes: bool, has_hints: bool, mode: str) -> str | None:
    """None when ``level`` can run on a dataset like this, else the reason (one line)."""
    if level not in LEVELS:
        return f"unsupported level {level!r}; use one of {', '.join(LEVELS)}"
    if level == "L1":
        if mode == "teacher-forced" and not has_hints and not has_scenes:
            return "level L1 teacher-forced needs the steps' hint column or scenes to compute it"
        return None
    if not has_scenes:
        return (
            f"level {level} needs scene geometry (depth and target visibility decide when help "
            "is triggered) and this dataset has none; use --level L1"
        )
    return None


class RunTimeAssistant:
    """Hints for B episodes at run time.

    Args:
        level: "L1", "L2" or "L3".
        reference_paths: B dense reference paths (N_b, 3).
        view_names: The dataset's view names (for depth/visibility columns).
        reference_hint, rule_hint, help_triggered: The hint rules (default: the shared ones in
            ``nkbench.world.assistant``); injectable so tests can pin them.
    """

    def __init__(
        self,
        level: str,
        reference_paths: list[np.ndarray],
        view_names: list[str],
        reference_hint: Callable[..., np.ndarray] | None = None,
        rule_hint: Callable[..., np.ndarray] | None = None,
        help_triggered: Callable[..., np.ndarray] | None = None,
    ) -> None:
        if level not in LEVELS:
            raise EvalError(f"unsupported level {level!r}; use one of {', '.join(LEVELS)}")
        self.level = level
        self.view_names = list(view_names)
        if reference_hint is None or rule_hint is None or help_triggered is None:
            from nkbench.world import assistant as rules

            reference_hint = reference_hint or rules.reference_hint
            rule_hint = rule_hint or rules.rule_hint
            help_triggered = help_triggered or rules.help_triggered
        self._reference_hint = reference_hint
        self._rule_hint = rule_hint
        self._help_triggered = help_triggered
        self._paths = _pad_paths(reference_paths)

    def hints(
        self,
        step: np.ndarray,
        positions: np.ndarray,
        yaws: np.ndarray,
        views: Any,
        active: np.ndarray,
    ) -> np.ndarray:
        """(B,) hint indices into HINT_WORDS for this decision, -1 where no hint is given."""
        b = len(positions)
        if self.level == "L1":
            h = self._reference_hint(positions, yaws, self._paths, step, views, self.view_names)
        else:
            trig = np.asarray(
                self._help_triggered(
                    positions,
                    yaws,
                    self._paths,
                    step,
                    views,
                    self.view_names,
                    use_reference=self.level == "L2",
                ),
                dtype=bool,
            )
            if self.level == "L2":
                h = self._reference_hint(positions, yaws, self._paths, step, views, self.view_names)
            else:
                h = self._rule_hint(positions, yaws, step, views, self.view_names)
            h = np.where(trig, h, -1)
        h = np.asarray(h, dtype=np.int64).reshape(b)
        return np.where(active, h, -1)

    def replay_hints(
        self, batch: Any, scenes: Any, render_config: Any, targets: np.ndarray
    ) -> np.ndarray:
        """(B, T) hints of the level at the recorded (expert) poses of a dataset batch."""
        from nkbench.sim.observations import RenderProvider

        meta = batch.meta
        provider = RenderProvider(
            scenes,
            meta["scene_id"].astype(str).to_numpy(),
            meta["render_seed"].to_numpy(np.int64),
            targets,
            render_config,
            view_names=self.view_names,
        )
        b, t = batch.mask.shape
        out = np.full((b, t), -1, dtype=np.int64)
        for s in range(t):
            steps = np.full(b, s, dtype=np.int64)
            views = provider.observe(batch.positions[:, s], batch.yaw[:, s], steps)
            out[:, s] = self.hints(
                steps, batch.positions[:, s], batch.yaw[:, s], views, batch.mask[:, s]
            )
        return out


def _pad_paths(paths: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Reference paths padded with their last point, plus lengths: {'points', 'lengths'}."""
    n = max(max((len(p) for p in paths), default=1), 1)
    pts = np.zeros((len(paths), n, 3))
    lengths = np.zeros(len(paths), dtype=np.int64)
    for i, p in enumerate(paths):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        pts[i, : len(p)] = p
        pts[i, len(p) :] = p[-1]
        lengths[i] = len(p)
    return {"points": pts, "lengths": lengths}
