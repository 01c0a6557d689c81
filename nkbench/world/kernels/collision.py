"""The point collision test of :class:`nkbench.world.scene_stack.SceneStack` over a batch
(numba; see :mod:`nkbench.world.kernels`)."""

from __future__ import annotations

import math

import numpy as np

from nkbench.world.jit_cache import configure

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def stack_point_hits(
    points: np.ndarray,
    scene: np.ndarray,
    top: np.ndarray,
    origin: np.ndarray,
    res: np.ndarray,
    pad: int,
    nx: np.ndarray,
    ny: np.ndarray,
    offset: np.ndarray,
    flat: np.ndarray,
    out: np.ndarray,
) -> None:
    """``SceneStack.collides`` of points (N, 3) in scenes ``scene`` (N,): at or below the
    ground, or at or below the height grid (looked up only at or below ``top``, the
    scene's highest obstacle). The cell is ``SceneStack.flat_index``'s, in float64."""
    for q in range(len(scene)):
        z = points[q, 2]
        if z <= 0.0:
            out[q] = True
            continue
        if not z <= top[q]:
            out[q] = False
            continue
        k = scene[q]
        inv = 1.0 / res[k]
        i = np.int64(math.floor((points[q, 0] - origin[k, 0]) * inv)) + pad
        j = np.int64(math.floor((points[q, 1] - origin[k, 1]) * inv)) + pad
        i = min(max(i, 0), nx[k] - 1)
        j = min(max(j, 0), ny[k] - 1)
        out[q] = z <= flat[offset[k] + j * nx[k] + i]
