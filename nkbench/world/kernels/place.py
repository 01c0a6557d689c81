"""The renderer's place channels: the scene's ground-texture waves at the point each view
looks at (numba; see :mod:`nkbench.world.kernels`)."""

from __future__ import annotations

import math

import numpy as np

from nkbench.world.jit_cache import configure

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def place_channels(
    ppos: np.ndarray,
    yaw: np.ndarray,
    si: np.ndarray,
    view_az: np.ndarray,
    lookahead: float,
    tex_freq: np.ndarray,
    tex_phase: np.ndarray,
    c_place: int,
    feats: np.ndarray,
    wave: np.ndarray,
) -> None:
    """The place channels: the means of the scene's ground-texture waves ``sin(2 pi (x fx
    + y fy) + phase)`` over the first half and over the rest of its frequencies, at the
    point each view looks at (``lookahead`` ahead for horizontal views, under the camera
    for the down view). With a ``wave`` of shape (B, V, F) the waves go there and the means
    are left to the caller (numpy sums 8 or more terms pairwise)."""
    nf = tex_freq.shape[1]
    half = max(1, nf // 2)
    two_pi = 2 * np.pi
    keep = wave.shape[0] > 0
    for r in range(len(si)):
        k = si[r]
        for v in range(feats.shape[1]):
            if v < len(view_az):
                look = yaw[r] + view_az[v]
                dist = lookahead
            else:
                look = yaw[r]
                dist = 0.0
            gx = ppos[r, 0] + math.cos(look) * dist
            gy = ppos[r, 1] + math.sin(look) * dist
            s0 = 0.0
            s1 = 0.0
            for f in range(nf):
                w = math.sin(
                    two_pi * (gx * tex_freq[k, f, 0] + gy * tex_freq[k, f, 1]) + tex_phase[k, f]
                )
                if keep:
                    wave[r, v, f] = w
                elif f == 0:
                    s0 = w
                elif f < half:
                    s0 += w
                elif f == half:
                    s1 = w
                else:
                    s1 += w
            if not keep:
                feats[r, v, c_place] = np.float32(s0 / half)
                feats[r, v, c_place + 1] = np.float32(s1 / (nf - half) if nf > 1 else 0.0)
