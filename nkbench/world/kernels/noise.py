"""Counter-keyed noise of the renderer: per-frame uniforms, outlier poses and the noise
applied to the features (numba; the same bits as :mod:`nkbench.world.counter_rng`)."""

from __future__ import annotations

import math

import numpy as np

from nkbench.world.jit_cache import configure

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, nogil=True, inline="always")
def _splitmix64(x: np.uint64) -> np.uint64:
    z = x + _GOLDEN
    z ^= z >> np.uint64(30)
    z *= _M1
    z ^= z >> np.uint64(27)
    z *= _M2
    z ^= z >> np.uint64(31)
    return z


@njit(cache=True, nogil=True)
def frame_uniforms(keys: np.ndarray, ctr: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> None:
    """The Box-Muller inputs of every (row, view, pair) of a frame's noise.

    ``h = splitmix64(splitmix64(key) ^ ctr[v, c])``; ``u1`` from its top 24 bits and ``u2``
    (times 2 pi) from bits 8-31, as float32: the compiled twin of ``counter_rng``'s
    ``splitmix64`` and ``gaussian_pair`` up to ``box_muller_pair``, which stays in numpy.
    """
    half = np.float32(0.5)
    s1 = np.float32(2.0**-24)
    s2 = np.float32(2.0 * np.pi * 2.0**-24)
    mask = np.uint64(0xFFFFFF)
    for r in range(len(keys)):
        kh = _splitmix64(keys[r])
        for v in range(ctr.shape[0]):
            for c in range(ctr.shape[1]):
                h = _splitmix64(kh ^ ctr[v, c])
                u1[r, v, c] = (np.float32(h >> np.uint64(40)) + half) * s1
                u2[r, v, c] = (np.float32((h >> np.uint64(8)) & mask) + half) * s2


_G1 = np.uint64(0x9E3779B97F4A7C15)
_G2 = np.uint64(0x3C6EF372FE94F82A)  # 2 * golden, wrapped


@njit(cache=True, nogil=True, inline="always")
def _uniform_of(key: np.uint64, c1: int, c2: int) -> float:
    """``uniform01(counter_hash(key, c1, c2))`` of counter_rng."""
    h = _splitmix64(_splitmix64(key) ^ (np.uint64(c1) + _G1))
    h = _splitmix64(h ^ (np.uint64(c2) + _G2))
    return (np.float64(h >> np.uint64(11)) + 0.5) / 9007199254740992.0


@njit(cache=True, nogil=True)
def outlier_poses(
    keys: np.ndarray,
    counter: int,
    rate: float,
    lo: float,
    hi: float,
    pos: np.ndarray,
    ppos: np.ndarray,
    outlier: np.ndarray,
) -> None:
    """Outlier frames (``u0 < rate``) and the displaced poses their place evidence comes
    from: ``lo + (hi - lo) u1`` metres towards ``2 pi u2``, with ``u_j = uniform01(
    counter_hash(key, counter, j))``."""
    two_pi = 2 * np.pi
    for r in range(len(keys)):
        ppos[r, 0] = pos[r, 0]
        ppos[r, 1] = pos[r, 1]
        ppos[r, 2] = pos[r, 2]
        outlier[r] = _uniform_of(keys[r], counter, 0) < rate
        if outlier[r]:
            dist = lo + (hi - lo) * _uniform_of(keys[r], counter, 1)
            a = two_pi * _uniform_of(keys[r], counter, 2)
            ppos[r, 0] += dist * math.cos(a)
            ppos[r, 1] += dist * math.sin(a)


@njit(cache=True, nogil=True)
def apply_noise(
    log_u1: np.ndarray,
    cos_u2: np.ndarray,
    sin_u2: np.ndarray,
    noise_std: np.float32,
    d_lo: int,
    d_hi: int,
    depth_rel: np.float32,
    keys: np.ndarray,
    glitch_rate: float,
    feats: np.ndarray,
    glitched: np.ndarray,
) -> None:
    """Noise on ``feats`` (B, V, D) in place: Box-Muller normals ``g`` (``sqrt(-2 log u1)``
    times the cosine, then the sine, of each pair), ``f + g noise_std`` and on the depth
    channels ``[d_lo, d_hi)`` also ``g (depth_rel f)``; glitched views
    (``uniform01(counter_hash(key, v, D)) < glitch_rate``) become uniform [-1, 1] vectors
    (counters ``D + 1 + channel``). float32 throughout, like the numpy formulation."""
    b, nv, nd = feats.shape
    m2 = np.float32(-2.0)
    g = np.empty(nd, np.float32)
    for r in range(b):
        for v in range(nv):
            if glitch_rate > 0 and _uniform_of(keys[r], v, nd) < glitch_rate:
                glitched[r, v] = True
                for c in range(nd):
                    u = _uniform_of(keys[r], v, nd + 1 + c)
                    feats[r, v, c] = np.float32(u * 2.0 - 1.0)
                continue
            glitched[r, v] = False
            # The normals first (one square root per pair), then one pass over the channels.
            for p in range(nd // 2):
                rad = np.sqrt(m2 * log_u1[r, v, p])
                g[2 * p] = rad * cos_u2[r, v, p]
                g[2 * p + 1] = rad * sin_u2[r, v, p]
            if nd % 2:
                g[nd - 1] = np.sqrt(m2 * log_u1[r, v, nd // 2]) * cos_u2[r, v, nd // 2]
            for c in range(nd):
                f = feats[r, v, c]
                x = f + g[c] * noise_std
                feats[r, v, c] = x + g[c] * (depth_rel * f) if d_lo <= c < d_hi else x
