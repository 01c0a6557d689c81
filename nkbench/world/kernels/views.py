"""The renderer's object, landmark and target channels: candidates near each row,
their view assignment, line-of-sight tests over the height grid (numba; see
:mod:`nkbench.world.kernels`)."""

from __future__ import annotations

import math

import numpy as np

from nkbench.world.jit_cache import configure
from nkbench.world.kernels.numpy_scalars import _clip, _maximum

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def near_objects(
    pos: np.ndarray,
    si: np.ndarray,
    origin: np.ndarray,
    bucket_m: float,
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

    Row ``r`` sits in bucket ``floor((pos[r] - origin) / bucket_m)`` of its scene's
    ``gx`` x ``gy`` grid; ``bx``/``by`` hold the buckets' object coordinates (NaN: empty
    slot). Pairs are written to ``cb`` (row) and ``oi`` (object) in row, bucket (y then x
    offset), slot order, at most ``len(cb)`` of them; returns how many there are (call
    again with room when larger).
    """
    n = 0
    cap = bx.shape[1]
    room = len(cb)
    for r in range(len(si)):
        k = si[r]
        px = pos[r, 0]
        py = pos[r, 1]
        bi = np.int64(math.floor((px - origin[k, 0]) / bucket_m))
        bj = np.int64(math.floor((py - origin[k, 1]) / bucket_m))
        for dj in range(-1, 2):
            cj = bj + dj
            if cj < 0 or cj >= gy[k]:
                continue
            for di in range(-1, 2):
                ci = bi + di
                if ci < 0 or ci >= gx[k]:
                    continue
                bucket = bucket_offset[k] + cj * gx[k] + ci
                for s in range(cap):
                    if buckets[bucket, s] < 0:
                        break  # a bucket's objects fill its first slots
                    dx = bx[bucket, s] - px
                    dy = by[bucket, s] - py
                    if dx * dx + dy * dy <= r2:
                        if n < room:
                            cb[n] = r
                            oi[n] = buckets[bucket, s]
                        n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _clear(p0, p1, p2, dq0, dq1, dq2, fmax, fk, cell, flat, probe, p_flat):
    """Every float32 sample ``p + dq * fk[k] * fmax`` lies above the height grid: ``cell``
    holds the scene's float32 origin, inverse resolution, border and largest padded
    indices; ``probe`` its pyramid probe level's offset, width and level (indices clipped
    into the padded grid). A sample above the max over its probe block (small enough to
    stay in cache) is above its cell too."""
    ox, oy, inv, pad, nx_max, ny_max, nx, off = cell
    p_off, p_nx, p_shift = probe
    zero = np.float32(0.0)
    for s in range(len(fk)):
        f = fk[s] * fmax
        x = dq0 * f + p0
        y = dq1 * f + p1
        z = dq2 * f + p2
        fi = (x - ox) * inv + pad
        fj = (y - oy) * inv + pad
        i = np.int32(min(max(fi, zero), nx_max))
        j = np.int32(min(max(fj, zero), ny_max))
        if z > p_flat[p_off + (j >> p_shift) * p_nx + (i >> p_shift)]:
            continue
        if z <= flat[(i + j * nx) + off]:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _segment_clear(px, py, pz, q0, q1, q2, keep_out, fk, cell, flat, probe, p_flat):
    """Clear line of sight from ``(px, py, pz)`` to ``(q0, q1, q2)`` (see :func:`_clear`),
    ignoring the last ``keep_out`` metres: float32 samples, the segment's float32 length
    ``sqrt((dx^2 + dy^2) + dz^2)`` and ``fmax = clip(1 - keep_out / max(length, 1e-6), 0,
    1)`` in float64 rounded to float32 (numpy's formulation)."""
    p0, p1, p2 = np.float32(px), np.float32(py), np.float32(pz)
    dq0 = np.float32(q0) - p0
    dq1 = np.float32(q1) - p1
    dq2 = np.float32(q2) - p2
    d = np.sqrt((dq0 * dq0 + dq1 * dq1) + dq2 * dq2)
    fmax = np.float32(_clip(1.0 - keep_out / np.float64(_maximum(d, np.float32(1e-6))), 0.0, 1.0))
    return _clear(p0, p1, p2, dq0, dq1, dq2, fmax, fk, cell, flat, probe, p_flat)


@njit(cache=True, nogil=True, inline="always")
def _cell(k, ox, oy, inv, pad, nx_max, ny_max, nx, off):
    """Scene ``k``'s grid constants for :func:`_clear`."""
    return (ox[k], oy[k], inv[k], pad, nx_max[k], ny_max[k], nx[k], off[k])


@njit(cache=True, nogil=True, inline="always")
def _salience(radius: np.float32, d3: float) -> float:
    """``clip(2 radius / max(d3, 1), 0, 1)`` (float32 radius, float64 range)."""
    return min(max(np.float64(np.float32(2.0) * radius) / max(d3, 1.0), 0.0), 1.0)


@njit(cache=True, nogil=True, inline="always")
def _wrap(a: float) -> float:
    """``(a + pi) % (2 pi) - pi`` as numpy computes it (float64). Within two turns of the
    range the remainder is exact (``x``, ``x - m`` by Sterbenz) or one rounded sum
    (``x + m``, numpy's correction of fmod's negative result); ``%`` takes the rest."""
    m = 2 * math.pi
    x = a + math.pi
    if 0.0 < x < m:
        r = x
    elif m < x < 2 * m:
        r = x - m
    elif -m < x < 0.0:
        r = x + m
    else:
        r = x % m
    return r - math.pi


@njit(cache=True, nogil=True, inline="always")
def _quadrant(bearing: float, half_fov: float) -> int:
    """The horizontal view (front, rear, left, right) whose cone holds ``bearing``."""
    ab = abs(bearing)
    if ab <= half_fov:
        return 0
    if ab > 3 * half_fov:
        return 1
    return 2 if bearing > 0 else 3


# Elevation classes of a relative vector: within 45 deg of the horizon, below, above, or too
# close to the cones' boundary (or degenerate) to tell without numpy's arctan2.
ELEV_LEVEL, ELEV_DOWN, ELEV_UP, ELEV_EXACT = 0, 1, 2, 3


@njit(cache=True, nogil=True, inline="always")
def _elevation_class(r0: float, r1: float, r2: float) -> int:
    """Which side of the 45 degree cone boundary ``arctan2(r2, hypot(r0, r1))`` lies on,
    decided from squares with a 1e-9 relative margin: that is 2e-10 rad, far beyond the
    few-ulp errors of the squares, of hypot and of numpy's arctan2, so numpy's comparison
    with +-pi/4 comes out the same. Tiny, huge, zero or NaN components: ``ELEV_EXACT``."""
    s2 = r0 * r0 + r1 * r1
    t = r2 * r2
    if not (1e-150 < s2 < 1e150 and t < 1e150):
        return ELEV_EXACT
    if t < s2 * (1.0 - 1e-9):
        return ELEV_LEVEL
    if t > s2 * (1.0 + 1e-9):
        return ELEV_DOWN if r2 < 0 else ELEV_UP
    return ELEV_EXACT


@njit(cache=True, nogil=True)
def view_inputs(
    cb: np.ndarray,
    oi: np.ndarray,
    si: np.ndarray,
    pos: np.ndarray,
    ppos: np.ndarray,
    tg: np.ndarray,
    obj_pos: np.ndarray,
    obj_height: np.ndarray,
    lm_pos: np.ndarray,
    rel: np.ndarray,
    d3: np.ndarray,
    ldxy: np.ndarray,
    tdist: np.ndarray,
    elev: np.ndarray,
    y: np.ndarray,
    x: np.ndarray,
) -> None:
    """Relative vectors, ranges, objects' elevation classes (:func:`_elevation_class`) and
    the ``arctan2(y, x)`` arguments (float64) of the view
    assignment, laid out as: candidate objects' elevation (n), their azimuth (n), landmarks'
    azimuth (B * L, from ``ppos``), targets' elevation (B) and azimuth (B) when ``tg`` has
    rows (an object's elevation only when its class is ``ELEV_EXACT``). Objects are seen at
    their top (centre + height / 2); landmarks at the horizon."""
    n = len(cb)
    for q in range(n):
        r = cb[q]
        k = si[r]
        o = oi[q]
        r0 = obj_pos[k, o, 0] - pos[r, 0]
        r1 = obj_pos[k, o, 1] - pos[r, 1]
        r2 = (obj_pos[k, o, 2] + np.float64(obj_height[k, o] / np.float32(2.0))) - pos[r, 2]
        rel[q, 0] = r0
        rel[q, 1] = r1
        rel[q, 2] = r2
        d3[q] = math.sqrt((r0 * r0 + r1 * r1) + r2 * r2)
        elev[q] = _elevation_class(r0, r1, r2)
        if elev[q] == ELEV_EXACT:
            y[q] = r2
            x[q] = math.hypot(r0, r1)
        else:
            y[q] = 0.0
            x[q] = 1.0
        y[n + q] = r1
        x[n + q] = r0
    b, nl = ldxy.shape
    base = 2 * n
    for r in range(b):
        k = si[r]
        for ll in range(nl):
            lx = lm_pos[k, ll, 0] - ppos[r, 0]
            ly = lm_pos[k, ll, 1] - ppos[r, 1]
            ldxy[r, ll] = math.hypot(lx, ly)
            y[base + r * nl + ll] = ly
            x[base + r * nl + ll] = lx
    base += b * nl
    for r in range(len(tg)):
        t0 = tg[r, 0] - pos[r, 0]
        t1 = tg[r, 1] - pos[r, 1]
        t2 = tg[r, 2] - pos[r, 2]
        tdist[r] = math.sqrt((t0 * t0 + t1 * t1) + t2 * t2)
        y[base + r] = t2
        x[base + r] = math.hypot(t0, t1)
        y[base + b + r] = t1
        x[base + b + r] = t0


@njit(cache=True, nogil=True)
def _object_channels(
    cb: np.ndarray,
    oi: np.ndarray,
    si: np.ndarray,
    pos: np.ndarray,
    yaw: np.ndarray,
    rel: np.ndarray,
    d3: np.ndarray,
    elev_class: np.ndarray,
    atan: np.ndarray,
    view_az: np.ndarray,
    half_fov: float,
    obj_pos: np.ndarray,
    obj_height: np.ndarray,
    obj_radius: np.ndarray,
    obj_emb: np.ndarray,
    obj_rgb: np.ndarray,
    res: np.ndarray,
    semantic_range: float,
    fk: np.ndarray,
    grid: tuple,
    ch: np.ndarray,
    feats: np.ndarray,
    wsum: np.ndarray,
    down_y: np.ndarray,
    down_x: np.ndarray,
    down_g: np.ndarray,
) -> int:
    """:func:`view_channels`' object pass: the semantic, colour and object channels, ``wsum``
    and the down-view ``arctan2`` arguments; returns how many of those."""
    ox, oy, inv, pad, nx_max, ny_max, nx, off, flat, p_off, p_nx, p_flat, p_shift = grid
    n = len(cb)
    b, nv = feats.shape[0], feats.shape[1]
    n_emb = obj_emb.shape[2]
    c_sem, c_col, c_obj = ch[0], ch[1], ch[2]
    # Per view of the current row: sums, first most salient candidate, its view and
    # horizontal bearing in view.
    wr = np.zeros(nv)
    semr = np.zeros((nv, n_emb))
    colr = np.zeros((nv, 3))
    best = np.full(nv, -1, np.int64)
    bview = np.zeros(nv, np.int64)
    binview = np.zeros(nv)
    n_down = 0
    q = 0
    for r in range(b):
        k = si[r]
        px, py, pz = pos[r, 0], pos[r, 1], pos[r, 2]
        cell = _cell(k, ox, oy, inv, pad, nx_max, ny_max, nx, off)
        probe = (p_off[k], p_nx[k], p_shift)
        # Candidates come in row order (near_objects).
        q_end = q
        while q_end < n and cb[q_end] == r:
            q_end += 1
        for v in range(nv):
            best[v] = -1
            wr[v] = 0.0
            for e in range(n_emb):
                semr[v, e] = 0.0
            for e in range(3):
                colr[v, e] = 0.0
        for qq in range(q, q_end):
            if not d3[qq] <= semantic_range or not d3[qq] > 0.5:
                continue
            ec = elev_class[qq]
            if ec == ELEV_EXACT:
                el = atan[qq]
                ec = ELEV_DOWN if el <= -half_fov else (ELEV_LEVEL if el <= half_fov else ELEV_UP)
            bearing = 0.0
            if ec == ELEV_DOWN:
                view = 4
            elif ec == ELEV_LEVEL:
                bearing = _wrap(atan[n + qq] - yaw[r])
                view = _quadrant(bearing, half_fov)
            else:
                continue
            o = oi[qq]
            radius = obj_radius[k, o]
            keep_out = np.float64(radius) + 2.0 * res[k]
            top = obj_pos[k, o, 2] + np.float64(obj_height[k, o] / np.float32(2.0))
            q0, q1 = obj_pos[k, o, 0], obj_pos[k, o, 1]
            if not _segment_clear(px, py, pz, q0, q1, top, keep_out, fk, cell, flat, probe, p_flat):
                continue
            w = _salience(radius, d3[qq])
            wr[view] += w
            for e in range(n_emb):
                semr[view, e] += w * np.float64(obj_emb[k, o, e])
            for e in range(3):
                colr[view, e] += w * np.float64(obj_rgb[k, o, e])
            j = best[view]
            if j < 0 or w > _salience(obj_radius[k, oi[j]], d3[j]):
                best[view] = qq
                bview[view] = view
                binview[view] = 0.0 if view == 4 else _wrap(bearing - view_az[view])
        q = q_end
        for v in range(nv):
            wsum[r * nv + v] = wr[v]
            for e in range(n_emb):
                feats[r, v, c_sem + e] = np.float32(semr[v, e])
            den = max(wr[v], 1e-9)
            for e in range(3):
                feats[r, v, c_col + e] = np.float32(colr[v, e] / den)
            j = best[v]
            if j < 0:
                feats[r, v, c_obj + 1] = 0.0
                feats[r, v, c_obj + 2] = 1.0
                continue
            feats[r, v, c_obj + 2] = np.float32(d3[j] / semantic_range)
            if bview[v] == 4:
                lateral = -math.sin(yaw[r]) * rel[j, 0] + math.cos(yaw[r]) * rel[j, 1]
                down_y[n_down] = lateral
                down_x[n_down] = max(-rel[j, 2], 1e-6)
                down_g[n_down] = r * nv + v
                n_down += 1
            else:
                feats[r, v, c_obj + 1] = np.float32(binview[v] / half_fov)
    return n_down


@njit(cache=True, nogil=True)
def _landmark_channels(
    si: np.ndarray,
    ppos: np.ndarray,
    yaw: np.ndarray,
    ldxy: np.ndarray,
    atan: np.ndarray,
    base: int,
    view_az: np.ndarray,
    half_fov: float,
    lm_valid: np.ndarray,
    lm_pos: np.ndarray,
    lm_height: np.ndarray,
    lm_radius: np.ndarray,
    lm_emb: np.ndarray,
    res: np.ndarray,
    landmark_range: float,
    landmark_occlusion: bool,
    fk: np.ndarray,
    grid: tuple,
    ch: np.ndarray,
    feats: np.ndarray,
) -> None:
    """:func:`view_channels`' landmark pass: the landmark and landmark_geom channels
    (``atan``'s landmark azimuths from ``base`` on)."""
    ox, oy, inv, pad, nx_max, ny_max, nx, off, flat, p_off, p_nx, p_flat, p_shift = grid
    b, nv = feats.shape[0], feats.shape[1]
    c_lm, c_geo = ch[3], ch[4]
    # Landmarks: per view the nearest in range (lowest index on ties) whose line of sight is
    # clear; lines of sight are tested nearest first, only until one is clear.
    nl = ldxy.shape[1]
    lv = np.empty(nl, np.int64)
    lin = np.empty(nl)
    lok = np.empty(nl, np.bool_)
    for r in range(b):
        k = si[r]
        cell = _cell(k, ox, oy, inv, pad, nx_max, ny_max, nx, off)
        probe = (p_off[k], p_nx[k], p_shift)
        for ll in range(nl):
            bearing = _wrap(atan[base + r * nl + ll] - yaw[r])
            hv = _quadrant(bearing, half_fov)
            d = ldxy[r, ll]
            if d <= lm_radius[k, ll]:
                lv[ll] = 4
                lin[ll] = 0.0
            else:
                lv[ll] = hv
                lin[ll] = _wrap(bearing - view_az[hv])
            lok[ll] = lm_valid[k, ll] and d <= landmark_range
        for v in range(nv):
            while True:
                near = -1
                nd = np.inf
                for ll in range(nl):
                    if lok[ll] and lv[ll] == v and ldxy[r, ll] < nd:
                        near = ll
                        nd = ldxy[r, ll]
                if near < 0 or not landmark_occlusion or v == 4:
                    break
                top = lm_pos[k, near, 2] + np.float64(np.float32(0.6) * lm_height[k, near])
                keep = np.float64(lm_radius[k, near]) + 2.0 * res[k]
                if _segment_clear(
                    ppos[r, 0], ppos[r, 1], ppos[r, 2], lm_pos[k, near, 0], lm_pos[k, near, 1],
                    top, keep, fk, cell, flat, probe, p_flat,
                ):  # fmt: skip
                    break
                lok[near] = False  # hidden: the next nearest may show
            if near < 0:
                for e in range(lm_emb.shape[2]):
                    feats[r, v, c_lm + e] = 0.0
                feats[r, v, c_geo] = 0.0
                feats[r, v, c_geo + 1] = 1.0
                continue
            for e in range(lm_emb.shape[2]):
                feats[r, v, c_lm + e] = lm_emb[k, near, e]
            feats[r, v, c_geo] = np.float32(min(max(lin[near] / half_fov, -1.0), 1.0))
            g1 = min(max(ldxy[r, near] / landmark_range, -1.0), 1.0)
            feats[r, v, c_geo + 1] = np.float32(g1)


@njit(cache=True, nogil=True)
def _target_channels(
    si: np.ndarray,
    pos: np.ndarray,
    yaw: np.ndarray,
    tg: np.ndarray,
    tdist: np.ndarray,
    atan: np.ndarray,
    base: int,
    b: int,
    half_fov: float,
    target_range: float,
    fk: np.ndarray,
    grid: tuple,
    tvis: np.ndarray,
) -> None:
    """:func:`view_channels`' target pass: ``tvis`` (``atan``'s target elevations from
    ``base`` on, their azimuths ``b`` further)."""
    ox, oy, inv, pad, nx_max, ny_max, nx, off, flat, p_off, p_nx, p_flat, p_shift = grid
    for r in range(len(tg)):
        elev = atan[base + r]
        if elev <= -half_fov:
            tv = 4
        elif elev <= half_fov:
            tv = _quadrant(_wrap(atan[base + b + r] - yaw[r]), half_fov)
        else:
            continue
        if not tdist[r] <= target_range:
            continue
        cell = _cell(si[r], ox, oy, inv, pad, nx_max, ny_max, nx, off)
        probe = (p_off[si[r]], p_nx[si[r]], p_shift)
        tvis[r, tv] = _segment_clear(
            pos[r, 0], pos[r, 1], pos[r, 2], tg[r, 0], tg[r, 1], tg[r, 2], 6.0, fk, cell, flat,
            probe, p_flat,
        )  # fmt: skip


@njit(cache=True, nogil=True)
def view_channels(
    cb: np.ndarray,
    oi: np.ndarray,
    si: np.ndarray,
    pos: np.ndarray,
    ppos: np.ndarray,
    yaw: np.ndarray,
    tg: np.ndarray,
    rel: np.ndarray,
    d3: np.ndarray,
    ldxy: np.ndarray,
    tdist: np.ndarray,
    elev_class: np.ndarray,
    atan: np.ndarray,
    view_az: np.ndarray,
    half_fov: float,
    obj_pos: np.ndarray,
    obj_height: np.ndarray,
    obj_radius: np.ndarray,
    obj_emb: np.ndarray,
    obj_rgb: np.ndarray,
    lm_valid: np.ndarray,
    lm_pos: np.ndarray,
    lm_height: np.ndarray,
    lm_radius: np.ndarray,
    lm_emb: np.ndarray,
    res: np.ndarray,
    semantic_range: float,
    landmark_range: float,
    landmark_occlusion: bool,
    target_range: float,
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
    p_off: np.ndarray,
    p_nx: np.ndarray,
    p_flat: np.ndarray,
    p_shift: int,
    ch: np.ndarray,
    feats: np.ndarray,
    wsum: np.ndarray,
    down_y: np.ndarray,
    down_x: np.ndarray,
    down_g: np.ndarray,
    tvis: np.ndarray,
) -> int:
    """The object, landmark and target views of B rows from :func:`view_inputs`'s vectors,
    objects' elevation classes and ``atan`` (numpy's ``arctan2`` of its arguments), in the
    numpy formulation's dtypes and order.

    Bearings are ``wrap(azimuth - yaw)``; the horizontal cones split them into quadrants
    (|elevation| <= 45 deg), the down cone holds everything more than 45 deg below the
    horizon. Objects in a view, in range and in line of sight (to the top, ignoring the
    radius plus two cells) add their salience ``w = clip(2 radius / max(d3, 1), 0, 1)``
    (``wsum``), ``w`` times code and colour (semantic, colour channels: the salience-weighted
    mean colour); the first object of largest ``w`` gives the bearing in view and range of
    the object channels. Its down-view bearing needs numpy's ``arctan2(lateral,
    max(-dz, 1e-6))``: the arguments go to ``down_y``/``down_x`` and the (row * V + view)
    group to ``down_g``; returns how many. The tanh of ``wsum`` is left to the caller.

    Landmarks (nearest in each view's cone within ``landmark_range`` horizontally, seen at
    the horizon, or in the down view when overhead; hidden when the grid blocks the line of
    sight to 60% of their height) fill the landmark and landmark_geom channels; targets in a
    view within ``target_range`` with a clear line of sight (last 6 m ignored) set ``tvis``.
    ``ch`` holds the channel offsets: semantic, colour, object, landmark, landmark_geom.
    """
    grid = (ox, oy, inv, pad, nx_max, ny_max, nx, off, flat, p_off, p_nx, p_flat, p_shift)
    n_down = _object_channels(
        cb, oi, si, pos, yaw, rel, d3, elev_class, atan, view_az, half_fov, obj_pos,
        obj_height, obj_radius, obj_emb, obj_rgb, res, semantic_range, fk, grid, ch, feats,
        wsum, down_y, down_x, down_g,
    )  # fmt: skip
    n = len(cb)
    b = feats.shape[0]
    nl = ldxy.shape[1]
    _landmark_channels(
        si, ppos, yaw, ldxy, atan, 2 * n, view_az, half_fov, lm_valid, lm_pos, lm_height,
        lm_radius, lm_emb, res, landmark_range, landmark_occlusion, fk, grid, ch, feats,
    )  # fmt: skip
    _target_channels(
        si, pos, yaw, tg, tdist, atan, 2 * n + b * nl, b, half_fov, target_range, fk, grid, tvis
    )  # fmt: skip
    return n_down
