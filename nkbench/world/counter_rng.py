"""Counter-based random numbers (splitmix64 on numpy uint64).

Every random value the renderer adds is a pure function of (noise_key, view, channel), so
rendering the same pose with the same key again gives identical bytes, in any batch order
and any batch size. Dataset step t of an episode uses ``frame_noise_keys(render_seed, t)``;
a closed-loop sim at decision t reuses it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S32 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(32)
_TWO32 = float(2**32)


def mix64(x: ArrayLike) -> NDArray[np.uint64]:
    """The splitmix64 mixing function (no increment), elementwise with wrapping uint64."""
    z = np.asarray(x).astype(np.uint64, copy=True)
    with np.errstate(over="ignore"):
        z ^= z >> _S30
        z *= _M1
        z ^= z >> _S27
        z *= _M2
        z ^= z >> _S31
    return z


def splitmix64(x: ArrayLike) -> NDArray[np.uint64]:
    """The splitmix64 finaliser applied elementwise (wrapping uint64 arithmetic)."""
    with np.errstate(over="ignore"):
        return mix64(np.asarray(x).astype(np.uint64) + _GOLDEN)


def uniform01(h: ArrayLike) -> NDArray[np.float64]:
    """Uniform (0, 1) from the top 53 bits of uint64 hashes."""
    h = np.asarray(h, dtype=np.uint64)
    return ((h >> np.uint64(11)).astype(np.float64) + 0.5) / float(2**53)


def gaussian(h: ArrayLike) -> NDArray[np.float32]:
    """Standard normals (float32) from uint64 hashes: Box-Muller on the two 32-bit halves."""
    h = np.asarray(h, dtype=np.uint64)
    # 24-bit uniforms are exact in float32; the +0.5 keeps log() finite.
    u1 = ((h >> np.uint64(40)).astype(np.float32) + np.float32(0.5)) * np.float32(2.0**-24)
    u2 = ((h >> np.uint64(8)) & np.uint64(0xFFFFFF)).astype(np.float32) + np.float32(0.5)
    u2 *= np.float32(2.0 * np.pi * 2.0**-24)
    return np.sqrt(np.float32(-2.0) * np.log(u1)) * np.cos(u2)


def gaussian_pair(h: ArrayLike) -> NDArray[np.float32]:
    """Two standard normals (..., 2) per uint64 hash (Box-Muller cosine and sine branch)."""
    h = np.asarray(h, dtype=np.uint64)
    u1 = ((h >> np.uint64(40)).astype(np.float32) + np.float32(0.5)) * np.float32(2.0**-24)
    u2 = ((h >> np.uint64(8)) & np.uint64(0xFFFFFF)).astype(np.float32) + np.float32(0.5)
    u2 *= np.float32(2.0 * np.pi * 2.0**-24)
    return box_muller_pair(u1, u2)


def box_muller_pair(u1: NDArray[np.float32], u2: NDArray[np.float32]) -> NDArray[np.float32]:
    """The (..., 2) normals of :func:`gaussian_pair` from its float32 uniforms ``u1`` (0, 1)
    and angles ``u2`` (0, 2 pi)."""
    r = np.sqrt(np.float32(-2.0) * np.log(u1))
    return np.stack([r * np.cos(u2), r * np.sin(u2)], axis=-1)


def to_int64(h: ArrayLike) -> NDArray[np.int64]:
    """Reinterpret uint64 hashes as int64 (the parquet/torch friendly type)."""
    return np.asarray(h, dtype=np.uint64).view(np.int64)


def frame_noise_keys(render_seeds: ArrayLike, steps: ArrayLike) -> NDArray[np.int64]:
    """Noise key of decision ``step`` of an episode with ``render_seed`` (broadcasting).

    The dataset's step t and a closed-loop render at decision t use the same key.
    """
    seeds = np.asarray(render_seeds, dtype=np.int64).astype(np.uint64)
    st = np.asarray(steps, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        return to_int64(splitmix64(splitmix64(seeds) + st))


def counter_hash(keys: ArrayLike, *counters: ArrayLike) -> NDArray[np.uint64]:
    """Hash of a key and small integer counters (broadcasting), e.g. (key, view, channel)."""
    h = splitmix64(np.asarray(keys, dtype=np.int64).view(np.uint64))
    with np.errstate(over="ignore"):
        for k, c in enumerate(counters):
            c64 = np.asarray(c, dtype=np.int64).astype(np.uint64)
            h = splitmix64(h ^ (c64 + np.uint64(k + 1) * _GOLDEN))
    return h
