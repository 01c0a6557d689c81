"""Collision tests of flown sub-step segments against scene geometry and the ground.

:class:`SceneCollider` wraps a ``nkbench.world.SceneStack`` (many scenes, one call) for the
sim. Two cheap exact shortcuts keep it fast without letting anything tunnel:

- points higher than every obstacle of their scene (and above the ground) cannot collide,
  so only the others are looked up in the height grid (a compiled loop,
  ``nkbench.world.kernels.collision.stack_point_hits``);
- when every segment is at most half a cell long, sampling both ends of each segment is
  what ``Scene.segment_hits`` does, and consecutive sub-steps share their ends, so each
  flown point is tested once. Longer segments go through ``segment_hits`` itself.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Collider(Protocol):
    """What the sim needs from the world: segment and point tests per episode row.

    A collider may also offer ``keep_rows(rows)`` (keep those episode rows only); closed-loop
    replay then drops finished episodes from the batch it steps.
    """

    max_step_m: float

    def point_hits(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray: ...

    def segment_hits(
        self, p0: np.ndarray, p1: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]: ...


class SceneCollider:
    """Collisions for B episodes, each in one scene of a stack.

    Args:
        stack: ``SceneSet.stack`` holding every episode's scene.
        scene_rows: (B,) stack row of each episode's scene.
    """

    def __init__(self, stack: Any, scene_rows: np.ndarray) -> None:
        self.stack = stack
        self.scene_rows = np.asarray(scene_rows, dtype=np.int64)
        used = np.unique(self.scene_rows)
        self.max_step_m = float(stack.res[used].min()) / 2.0 if len(used) else 0.5
        self._top = stack.max_height[self.scene_rows]  # (B,) highest obstacle per row

    def keep_rows(self, rows: np.ndarray) -> None:
        """Keep episode rows ``rows`` only (``max_step_m`` stays: the tests' shortcut choice
        does not change the hits, and keeping it keeps the path each call takes)."""
        self.scene_rows = self.scene_rows[rows]
        self._top = self._top[rows]

    def point_hits(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(N,) True where points (N, 3) of episode ``rows`` (N,) are inside geometry."""
        from nkbench.world.kernels.collision import stack_point_hits  # noqa: PLC0415 (numba: lazy)

        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        st = self.stack
        out = np.empty(len(p), dtype=bool)
        stack_point_hits(
            p,
            self.scene_rows[rows],
            self._top[rows],
            st.origin,
            st.res,
            int(st.pad),
            st.nx,
            st.ny,
            st.offset,
            st.flat_height,
            out,
        )
        return out

    def segment_hits(
        self, p0: np.ndarray, p1: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``Scene.segment_hits`` per row, skipping segments wholly above their scene."""
        n = len(p0)
        hit = np.zeros(n, dtype=bool)
        frac = np.ones(n)
        zmin = np.minimum(p0[:, 2], p1[:, 2])
        low = np.nonzero(zmin <= np.maximum(self._top[rows], 0.0))[0]
        if len(low):
            h, f = self.stack.segment_hits(self.scene_rows[rows[low]], p0[low], p1[low])
            hit[low], frac[low] = h, f
        return hit, frac
