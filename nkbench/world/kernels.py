"""Compiled inner loops of the renderer and the assistant's reference queries (numba).

Only exact arithmetic runs here (float32 products and sums in the numpy formulation's order,
integer index arithmetic, comparisons, table lookups): the trigonometry stays in numpy, whose
vectorised functions differ from libm's in the last bit, so a compiled loop returns the same
bits as the whole-array numpy code it replaced.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Pyramid level (8 x 8 cells) a ray sample is checked against before its own finer level.
PROBE_LEVEL = 3


@njit(cache=True, nogil=True)
def march_first_hits(
    pz: np.ndarray,
    scale: np.ndarray,
    sin_el: np.float32,
    s: np.ndarray,
    lvl: np.ndarray,
    inv_stack: np.float32,
    bnd: np.ndarray,
    reach: np.ndarray,
    cx: np.ndarray,
    cy: np.ndarray,
    fi0: np.ndarray,
    fj0: np.ndarray,
    out: np.ndarray,
    nx_max: np.ndarray,
    ny_max: np.ndarray,
    mip_nx: np.ndarray,
    mip_off: np.ndarray,
    mip_flat: np.ndarray,
    n_levels: int,
    first: np.ndarray,
    h_first: np.ndarray,
) -> None:
    """First sample at or below the height grid along each ray of one elevation.

    Row ``r``'s sample ``k`` lies ``scale[r] * s[k]`` along the ray, at height ``pz[r] +
    sin_el * dist`` and grid index ``cx[r, j] * s[k] + fi0[r]`` (likewise ``cy``, ``fj0``),
    and reads pyramid level ``lvl[r, k]`` (indices clipped into the grid for rows ``out``).
    A sample is looked up only when its height is at most its bound: the largest height
    within its reach (``bnd[r, t]`` for the first tier ``t`` whose ``reach`` exceeds the
    sample's extent in cells), made non-decreasing along the ray. Writes the first hit's
    sample index to ``first[r, j]`` (``len(s)`` if none) and the height read there to
    ``h_first[r, j]``.
    """
    b, ns = lvl.shape
    nr = cx.shape[1]
    n_tiers = len(reach)
    probe = min(PROBE_LEVEL, n_levels - 1)
    for r in range(b):
        for j in range(nr):
            first[r, j] = ns
            h_first[r, j] = 0.0
        left = nr
        bound = -np.inf
        for k in range(ns):
            lv = lvl[r, k]
            dist = scale[r] * s[k]
            z = pz[r] + sin_el * dist
            extent = np.float64(dist * inv_stack) + np.float64(1 << lv) + 1.5
            t = 0
            while t < n_tiers and reach[t] <= extent:
                t += 1
            bound = max(bound, bnd[r, t])
            if not z <= bound:
                continue
            key = lv + r * n_levels
            nxl = mip_nx[key]
            offl = mip_off[key]
            nxp = mip_nx[probe + r * n_levels]
            offp = mip_off[probe + r * n_levels]
            sk = s[k]
            for j in range(nr):
                if first[r, j] < ns:
                    continue
                ii = np.int32(cx[r, j] * sk + fi0[r])
                jj = np.int32(cy[r, j] * sk + fj0[r])
                if out[r]:
                    ii = min(max(ii, 0), nx_max[r])
                    jj = min(max(jj, 0), ny_max[r])
                if lv < probe:
                    # The coarse level is the max over its blocks and small enough to stay
                    # in cache: a sample above it cannot hit the finer level either.
                    hc = mip_flat[((jj >> probe) * nxp + (ii >> probe)) + offp]
                    if z > hc:
                        continue
                h = mip_flat[((jj >> lv) * nxl + (ii >> lv)) + offl]
                if z <= h:
                    first[r, j] = k
                    h_first[r, j] = h
                    left -= 1
            if left == 0:
                break


@njit(cache=True, nogil=True, inline="always")
def _clear(p0, p1, p2, dq0, dq1, dq2, fmax, fk, ox, oy, inv, pad, nx_max, ny_max, nx, off, flat):
    """Every float32 sample ``p + dq * fk[k] * fmax`` lies above the height grid (indices
    clipped into the padded grid)."""
    zero = np.float32(0.0)
    for k in range(len(fk)):
        f = fk[k] * fmax
        x = dq0 * f + p0
        y = dq1 * f + p1
        z = dq2 * f + p2
        fi = (x - ox) * inv + pad
        fj = (y - oy) * inv + pad
        i = np.int32(min(max(fi, zero), nx_max))
        j = np.int32(min(max(fj, zero), ny_max))
        if z <= flat[(i + j * nx) + off]:
            return False
    return True


@njit(cache=True, nogil=True)
def line_of_sight_clear(
    p: np.ndarray,
    dq: np.ndarray,
    fmax: np.ndarray,
    fk: np.ndarray,
    rows: np.ndarray,
    ox: np.ndarray,
    oy: np.ndarray,
    inv: np.ndarray,
    pad: np.float32,
    nx_max: np.ndarray,
    ny_max: np.ndarray,
    nx: np.ndarray,
    off: np.ndarray,
    flat: np.ndarray,
    clear: np.ndarray,
) -> None:
    """Whether every sample ``p + dq * fk[k] * fmax`` (float32) of each segment lies above
    the height grid of its row (``rows``); grid indices are clipped into the padded grid."""
    for q in range(len(rows)):
        r = rows[q]
        clear[q] = _clear(
            p[q, 0],
            p[q, 1],
            p[q, 2],
            dq[q, 0],
            dq[q, 1],
            dq[q, 2],
            fmax[q],
            fk,
            ox[r],
            oy[r],
            inv[r],
            pad,
            nx_max[r],
            ny_max[r],
            nx[r],
            off[r],
            flat,
        )


@njit(cache=True, nogil=True, inline="always")
def _salience(radius: np.float32, d3: float) -> float:
    """``clip(2 radius / max(d3, 1), 0, 1)`` (float32 radius, float64 range)."""
    return min(max(np.float64(np.float32(2.0) * radius) / max(d3, 1.0), 0.0), 1.0)


@njit(cache=True, nogil=True)
def visible_object_channels(
    cb: np.ndarray,
    oi: np.ndarray,
    osi: np.ndarray,
    top: np.ndarray,
    d3: np.ndarray,
    view: np.ndarray,
    pos: np.ndarray,
    obj_radius: np.ndarray,
    res: np.ndarray,
    obj_emb: np.ndarray,
    obj_rgb: np.ndarray,
    range_m: float,
    n_views: int,
    fk: np.ndarray,
    ox: np.ndarray,
    oy: np.ndarray,
    inv: np.ndarray,
    pad: np.float32,
    nx_max: np.ndarray,
    ny_max: np.ndarray,
    nx: np.ndarray,
    off: np.ndarray,
    flat: np.ndarray,
    wsum: np.ndarray,
    sem: np.ndarray,
    col: np.ndarray,
    best: np.ndarray,
) -> None:
    """The object channels' sums over the candidates (row ``cb``, object ``oi`` of scene
    ``osi``, top point ``top``, range ``d3``, ``view``) that are in a view, in range and in
    line of sight (to the top, ignoring the object's radius plus two cells).

    Per (row, view) group ``g``: ``wsum[g]``, ``sem[g]`` and ``col[g]`` are the sums of the
    salience ``w = clip(2 radius / max(d3, 1), 0, 1)`` and of ``w`` times the object's code
    and colour (float64, in candidate order); ``best[g]`` is the first candidate of largest
    ``w`` (-1: none). The arithmetic is the numpy formulation's, dtype for dtype.
    """
    one32 = np.float32(1e-6)
    for q in range(len(cb)):
        v = view[q]
        if v < 0 or not d3[q] <= range_m or not d3[q] > 0.5:
            continue
        r = cb[q]
        k = osi[q]
        o = oi[q]
        radius = obj_radius[k, o]
        p0, p1, p2 = np.float32(pos[r, 0]), np.float32(pos[r, 1]), np.float32(pos[r, 2])
        dq0 = np.float32(top[q, 0]) - p0
        dq1 = np.float32(top[q, 1]) - p1
        dq2 = np.float32(top[q, 2]) - p2
        d = np.sqrt((dq0 * dq0 + dq1 * dq1) + dq2 * dq2)
        keep_out = np.float64(radius) + 2.0 * res[k]
        fmax = np.float32(min(max(1.0 - keep_out / np.float64(max(d, one32)), 0.0), 1.0))
        if not _clear(
            p0,
            p1,
            p2,
            dq0,
            dq1,
            dq2,
            fmax,
            fk,
            ox[r],
            oy[r],
            inv[r],
            pad,
            nx_max[r],
            ny_max[r],
            nx[r],
            off[r],
            flat,
        ):
            continue
        w = _salience(radius, d3[q])
        g = r * n_views + v
        wsum[g] += w
        for e in range(obj_emb.shape[2]):
            sem[g, e] += w * np.float64(obj_emb[k, o, e])
        for e in range(obj_rgb.shape[2]):
            col[g, e] += w * np.float64(obj_rgb[k, o, e])
        j = best[g]
        if j < 0 or w > _salience(obj_radius[osi[j], oi[j]], d3[j]):
            best[g] = q


@njit(cache=True, nogil=True)
def near_objects(
    px: np.ndarray,
    py: np.ndarray,
    bi: np.ndarray,
    bj: np.ndarray,
    gx: np.ndarray,
    gy: np.ndarray,
    bucket_offset: np.ndarray,
    bx: np.ndarray,
    by: np.ndarray,
    buckets: np.ndarray,
    r2: float,
    cb: np.ndarray,
    oi: np.ndarray,
) -> int:
    """Objects within horizontal range sqrt(r2) in the 3 x 3 buckets around each row.

    Row ``r`` sits in bucket ``(bi[r], bj[r])`` of a ``gx[r]`` x ``gy[r]`` grid; ``bx``/``by``
    hold the buckets' object coordinates (NaN: empty slot). Pairs are written to ``cb``
    (row) and ``oi`` (object) in row, bucket (y then x offset), slot order, at most
    ``len(cb)`` of them; returns how many there are (call again with room when larger).
    """
    n = 0
    cap = bx.shape[1]
    room = len(cb)
    for r in range(len(px)):
        for dj in range(-1, 2):
            cj = bj[r] + dj
            if cj < 0 or cj >= gy[r]:
                continue
            for di in range(-1, 2):
                ci = bi[r] + di
                if ci < 0 or ci >= gx[r]:
                    continue
                bucket = bucket_offset[r] + cj * gx[r] + ci
                for k in range(cap):
                    dx = bx[bucket, k] - px[r]
                    dy = by[bucket, k] - py[r]
                    if dx * dx + dy * dy <= r2:
                        if n < room:
                            cb[n] = r
                            oi[n] = buckets[bucket, k]
                        n += 1
    return n


@njit(cache=True, nogil=True)
def look_ahead_rows(
    px: np.ndarray,
    py: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    width: int,
    lengths: np.ndarray,
    chunk: int,
    ccx: np.ndarray,
    ccy: np.ndarray,
    rad: np.ndarray,
    chunk_valid: np.ndarray,
    look_m: float,
    out: np.ndarray,
) -> None:
    """Per row: the first reference point at or after the nearest (xy, lowest index on ties)
    farther than ``look_m`` (xy), else the last point.

    Points of row ``r`` are ``x/y[r * width + j]`` for ``j < lengths[r]``; chunks of ``chunk``
    points have bounding circles (``ccx``, ``ccy``, ``rad``) that lower-bound the distance
    to their points, so only chunks that can hold the nearest point are measured: the
    result is the full scan's. Distances are ``hypot`` of the coordinate differences.
    """
    nc = ccx.shape[1]
    lb = np.empty(nc)
    for r in range(len(px)):
        base = r * width
        n = lengths[r]
        c0 = 0
        for c in range(nc):
            if chunk_valid[r, c]:
                dx = ccx[r, c] - px[r]
                dy = ccy[r, c] - py[r]
                lb[c] = math.sqrt(dx * dx + dy * dy) - rad[r, c]
            else:
                lb[c] = np.inf
            if lb[c] < lb[c0]:
                c0 = c
        best = np.inf
        idx = n
        for i in range(nc + 1):
            c = c0 if i == 0 else i - 1
            if i > 0 and (c == c0 or not lb[c] <= best):
                continue
            for j in range(c * chunk, min((c + 1) * chunk, n)):
                d = math.hypot(x[base + j] - px[r], y[base + j] - py[r])
                if d < best or (d == best and j < idx):
                    best = d
                    idx = j
        tgt = n - 1
        for j in range(idx, n):
            if math.hypot(x[base + j] - px[r], y[base + j] - py[r]) > look_m:
                tgt = j
                break
        out[r] = tgt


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
