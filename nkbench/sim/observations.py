"""Observation providers: what the views show at the sim's poses.

- :class:`RenderProvider` evaluates the scene renderer (``nkbench.world.render``) at the
  sim poses, with the dataset's noise key of (render_seed, decision step), so a closed-loop
  render at an expert pose equals the dataset's features there.
- :class:`LogReplayProvider` serves converted logs without scenes: the recorded frame
  nearest in position and heading. It cannot know what unrecorded poses would show, so runs
  using it are marked approximate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from nkbench.errors import EvalError

DETECTOR_RANGE_M = 18.0  # TravelUAV: a detected box centre closer than 18 m stops the UAV.


@dataclass
class Views:
    """Per-decision view outputs for B rows.

    Attributes:
        features: (B, V, D) float32 view features (None when the dataset has none).
        min_depth: (B, V) metres, None when unknown (log replay).
        target_visible: (B, V) bool, None when unknown.
        target_distance: (B,) metres to the target (NaN when unknown).
    """

    features: np.ndarray | None
    min_depth: np.ndarray | None
    target_visible: np.ndarray | None
    target_distance: np.ndarray


class ObservationProvider(Protocol):
    """Anything that turns (B poses, decision steps) into :class:`Views`."""

    approximate: bool
    view_names: list[str]

    def observe(self, positions: np.ndarray, yaws: np.ndarray, steps: np.ndarray) -> Views: ...


class RenderProvider:
    """The synth renderer at sim poses.

    Args:
        scenes: A ``nkbench.world.SceneSet`` holding every row's scene.
        scene_ids: (B,) scene id per row.
        render_seeds: (B,) the episodes' ``render_seed``.
        targets: (B, 3) target positions (NaN rows allowed).
        config: ``nkbench.world.RenderConfig`` (the dataset's renderer settings).
        view_names: The dataset's view names.
        workers: Renderer threads (None: the renderer's default).
    """

    approximate = False

    def __init__(
        self,
        scenes: Any,
        scene_ids: np.ndarray,
        render_seeds: np.ndarray,
        targets: np.ndarray,
        config: Any = None,
        view_names: list[str] | None = None,
        workers: int | None = None,
    ) -> None:
        from nkbench.world import render as _render
        from nkbench.world.counter_rng import frame_noise_keys

        self._render = _render.render_views
        self._keys = frame_noise_keys
        self.scenes = scenes
        self.scene_rows = scenes.index_of(np.asarray(scene_ids))
        self.render_seeds = np.asarray(render_seeds, dtype=np.int64)
        self.targets = np.asarray(targets, dtype=np.float64)
        self.config = config
        self.view_names = list(view_names or _render.VIEW_NAMES)
        self.workers = workers  # renderer threads (None: the renderer's default)

    def keep_rows(self, rows: np.ndarray) -> None:
        """Serve rows ``rows`` (indices) only from now on (rendering is per row)."""
        self.scene_rows = self.scene_rows[rows]
        self.render_seeds = self.render_seeds[rows]
        self.targets = self.targets[rows]

    def observe(self, positions: np.ndarray, yaws: np.ndarray, steps: np.ndarray) -> Views:
        keys = self._keys(self.render_seeds, steps)
        kw = {} if self.workers is None else {"workers": self.workers}
        out = self._render(
            self.scenes, self.scene_rows, positions, yaws, keys, self.targets, self.config, **kw
        )
        return Views(out.features, out.min_depth, out.target_visible, out.target_distance)


class LogReplayProvider:
    """Nearest recorded frame by position and heading (no scene, no collisions).

    Args:
        positions: (B, T, 3) recorded positions (padded).
        yaws: (B, T) recorded yaws.
        mask: (B, T) real frames.
        features: (B, T, V, D) recorded view features or None.
        targets: (B, 3) target positions (NaN rows allowed) for the distance output.
        heading_weight_m: Metres one radian of heading difference costs in the match.
    """

    approximate = True

    def __init__(
        self,
        positions: np.ndarray,
        yaws: np.ndarray,
        mask: np.ndarray,
        features: np.ndarray | None,
        targets: np.ndarray,
        view_names: list[str],
        heading_weight_m: float = 5.0,
    ) -> None:
        self.positions = np.asarray(positions, dtype=np.float64)
        self.yaws = np.asarray(yaws, dtype=np.float64)
        self.mask = np.asarray(mask, dtype=bool)
        self.features = features
        self.targets = np.asarray(targets, dtype=np.float64)
        self.view_names = list(view_names)
        self.heading_weight_m = float(heading_weight_m)
        self.last_index: np.ndarray | None = None

    def keep_rows(self, rows: np.ndarray) -> None:
        """Serve rows ``rows`` (indices) only from now on (each row matches its own log)."""
        self.positions = self.positions[rows]
        self.yaws = self.yaws[rows]
        self.mask = self.mask[rows]
        self.features = None if self.features is None else self.features[rows]
        self.targets = self.targets[rows]
        self.last_index = None

    def observe(self, positions: np.ndarray, yaws: np.ndarray, steps: np.ndarray) -> Views:
        d = np.linalg.norm(self.positions - positions[:, None, :], axis=2)
        dyaw = np.abs((self.yaws - yaws[:, None] + np.pi) % (2 * np.pi) - np.pi)
        cost = np.where(self.mask, d + self.heading_weight_m * dyaw, np.inf)
        idx = np.argmin(cost, axis=1)
        self.last_index = idx
        rows = np.arange(len(idx))
        feats = None if self.features is None else self.features[rows, idx]
        dist = np.linalg.norm(positions - self.targets, axis=1)
        return Views(feats, None, None, dist)


def detector_stop(
    views: Views,
    view_names: list[str],
    positions: np.ndarray,
    targets: np.ndarray,
    range_m: float = DETECTOR_RANGE_M,
) -> np.ndarray:
    """TravelUAV's detector rule: the target is seen in the front or down view within 18 m.

    Without visibility (log replay) the rule falls back to the distance alone.
    """
    dist = np.linalg.norm(np.asarray(positions) - np.asarray(targets), axis=1)
    near = np.isfinite(dist) & (dist <= range_m)
    if views.target_visible is None:
        return near
    cols = [view_names.index(v) for v in ("front", "down") if v in view_names]
    if not cols:
        raise EvalError("the detector stop needs a 'front' or 'down' view")
    return near & views.target_visible[:, cols].any(axis=1)
