"""The depth pass of the renderer: rays marched over the height-grid pyramid, then the
views' depth channels (numba; see :mod:`nkbench.world.kernels`)."""

from __future__ import annotations

import numpy as np

from nkbench.world.jit_cache import configure
from nkbench.world.kernels.numpy_scalars import _clip, _maximum, _minimum

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402

# Pyramid level (8 x 8 cells) a ray or line-of-sight sample is checked against before its
# own finer level.
PROBE_LEVEL = 3


@njit(cache=True, nogil=True)
def march_start(
    pos: np.ndarray,
    si: np.ndarray,
    ox: np.ndarray,
    oy: np.ndarray,
    inv: np.ndarray,
    pad: np.float32,
    nx: np.ndarray,
    ny: np.ndarray,
    clip: np.ndarray,
    tier_level: np.ndarray,
    tier_off: np.ndarray,
    tier_flat: np.ndarray,
    mip_nx: np.ndarray,
    pz: np.ndarray,
    fi0: np.ndarray,
    fj0: np.ndarray,
    out: np.ndarray,
    bounds: np.ndarray,
) -> None:
    """Per row: float32 camera height and padded-grid index, whether its rays need index
    clipping (outside its map, or on a map in ``clip``), and the bound tiers' largest
    heights around the camera cell (``bounds[r, t]``, +inf for rows that need clipping)."""
    pad64 = np.float64(pad)
    for r in range(len(si)):
        k = si[r]
        pz[r] = np.float32(pos[r, 2])
        fi = (np.float32(pos[r, 0]) - ox[k]) * inv[k] + pad
        fj = (np.float32(pos[r, 1]) - oy[k]) * inv[k] + pad
        fi0[r] = fi
        fj0[r] = fj
        inside = (
            fi >= pad
            and fj >= pad
            and fi < np.float64(nx[k]) - pad64
            and fj < np.float64(ny[k]) - pad64
        )
        out[r] = clip[k] or not inside
        if out[r]:
            for t in range(len(tier_level)):
                bounds[r, t] = np.inf
            continue
        ii = np.int32(fi)
        jj = np.int32(fj)
        for t in range(len(tier_level)):
            g = tier_level[t]
            bounds[r, t] = tier_flat[tier_off[k, t] + (jj >> g) * mip_nx[k, g] + (ii >> g)]


@njit(cache=True, nogil=True)
def march_scales(
    pz: np.ndarray,
    si: np.ndarray,
    sin_el: np.ndarray,
    gap: np.ndarray,
    max_depth: np.float32,
    scale: np.ndarray,
    lvl_arg: np.ndarray,
) -> None:
    """Per elevation ``e`` of rays pointing down and row ``r``: the sample scale
    ``min(1, (max(pz, 0) / -sin_el + 1) / max_depth)`` (the ray ends where it meets the
    ground) and ``max(gap[si[r]] * scale, 1)`` (``gap``: per scene, each sample's gap in
    cells), whose log2 (numpy's) picks each sample's level."""
    one = np.float32(1.0)
    for e in range(len(sin_el)):
        neg = -_minimum(sin_el[e], np.float32(-1e-6))
        for r in range(len(pz)):
            reach = _maximum(pz[r], np.float32(0.0)) / neg
            sc = _minimum(one, (reach + one) / max_depth)
            scale[e, r] = sc
            g = si[r]
            for k in range(gap.shape[1]):
                lvl_arg[e, r, k] = _maximum(gap[g, k] * sc, one)


@njit(cache=True, nogil=True)
def march_group(
    si: np.ndarray,
    pz: np.ndarray,
    fi0: np.ndarray,
    fj0: np.ndarray,
    out: np.ndarray,
    scale: np.ndarray,
    sin_el: np.float32,
    cos_el: np.float32,
    s: np.ndarray,
    log2_arg: np.ndarray,
    top_level: int,
    inv_stack: np.float32,
    bnd: np.ndarray,
    reach: np.ndarray,
    cos_yaw: np.ndarray,
    sin_yaw: np.ndarray,
    cols: np.ndarray,
    inv: np.ndarray,
    nx: np.ndarray,
    ny: np.ndarray,
    mip_nx: np.ndarray,
    mip_off: np.ndarray,
    mip_flat: np.ndarray,
    max_depth: np.float32,
    depth: np.ndarray,
) -> None:
    """Depth of the rays ``cols`` of one elevation (``depth[r, cols[j]]``): the first sample
    at or below the height grid.

    Row ``r``'s sample ``k`` lies ``scale[r] * s[k]`` along the ray, at height ``pz[r] +
    sin_el * dist`` and grid index ``cx * s[k] + fi0[r]`` with ``cx = cos_yaw[r, cols[j]] *
    (cos_el * inv * scale[r])`` (likewise ``cy``, ``fj0``), and reads pyramid level
    ``min(ceil(log2_arg[r, k]), top_level)`` (row 0 of ``log2_arg`` for every row when it
    has one row; indices clipped into the grid for rows ``out``). A sample is looked up only
    when its height is at most its bound: the largest height within its reach (``bnd[r, t]``
    for the first tier ``t`` whose ``reach`` exceeds the sample's extent in cells), made
    non-decreasing along the ray (the samples it lets through are shared by the rays, each
    then marched to its first hit). The depth is the midpoint between the last free sample
    and the first hit; on rays pointing down, the exact crossing of a flat top (ground,
    roof) when it lies between the two; ``max_depth`` without a hit.
    """
    b, ns, nr = len(pz), len(s), len(cols)
    n_tiers = len(reach)
    n_levels = mip_nx.shape[1]
    probe = min(PROBE_LEVEL, n_levels - 1)
    level = sin_el > np.float32(-1e-6)
    neg_sin = -sin_el
    two = np.float32(2.0)
    lvl = np.empty(ns, np.int64)
    zs = np.empty(ns, np.float32)
    live = np.empty(ns, np.int64)
    per_row = log2_arg.shape[0] > 1
    for r in range(b):
        k_s = si[r]
        sc = scale[r]
        step = (cos_el * inv[k_s]) * sc
        lr = r if per_row else 0
        # The samples the bounds let through (shared by the rays), in order.
        n_live = 0
        bound = -np.inf
        for k in range(ns):
            lv = min(np.int64(np.ceil(log2_arg[lr, k])), top_level)
            lvl[k] = lv
            dist = sc * s[k]
            z = pz[r] + sin_el * dist
            zs[k] = z
            extent = np.float64(dist * inv_stack) + np.float64(1 << lv) + 1.5
            t = 0
            while t < n_tiers and reach[t] <= extent:
                t += 1
            bound = max(bound, bnd[r, t])
            if z <= bound:
                live[n_live] = k
                n_live += 1
        nx_max = np.int32(nx[k_s] - 1)
        ny_max = np.int32(ny[k_s] - 1)
        nxp = mip_nx[k_s, probe]
        offp = mip_off[k_s, probe]
        clip = out[r]
        f0 = fi0[r]
        g0 = fj0[r]
        for j in range(nr):
            cxj = cos_yaw[r, cols[j]] * step
            cyj = sin_yaw[r, cols[j]] * step
            k = ns
            h_hit = np.float32(0.0)
            for q in range(n_live):
                kk = live[q]
                sk = s[kk]
                ii = np.int32(cxj * sk + f0)
                jj = np.int32(cyj * sk + g0)
                if clip:
                    ii = min(max(ii, 0), nx_max)
                    jj = min(max(jj, 0), ny_max)
                lv = lvl[kk]
                z = zs[kk]
                # The coarse level is the max over its blocks and small enough to stay in
                # cache: a sample above it cannot hit the finer level either.
                if lv < probe and z > mip_flat[((jj >> probe) * nxp + (ii >> probe)) + offp]:
                    continue
                h = mip_flat[((jj >> lv) * mip_nx[k_s, lv] + (ii >> lv)) + mip_off[k_s, lv]]
                if z <= h:
                    k = kk
                    h_hit = h
                    break
            if k >= ns:
                depth[r, cols[j]] = max_depth
                continue
            d = (s[0] if k == 0 else (s[k] + s[k - 1]) / two) * sc
            if not level:
                t_top = (pz[r] - h_hit) / neg_sin
                s_prev = (s[k - 1] if k > 0 else np.float32(0.0)) * sc
                if t_top >= s_prev and t_top <= s[k] * sc:
                    d = t_top
            depth[r, cols[j]] = d


@njit(cache=True, nogil=True, inline="always")
def _height_at(x, y, ox, oy, inv, pad, nx_max, ny_max, nx, off, flat):
    """Height grid value at float32 world x, y (index clipped into the padded grid)."""
    zero = np.float32(0.0)
    fi = (x - ox) * inv + pad
    fj = (y - oy) * inv + pad
    i = np.int64(np.int32(min(max(fi, zero), nx_max)))
    j = np.int64(np.int32(min(max(fj, zero), ny_max)))
    return flat[(i + j * nx) + off]


@njit(cache=True, nogil=True)
def finish_depths(
    pos: np.ndarray,
    si: np.ndarray,
    ox: np.ndarray,
    oy: np.ndarray,
    inv: np.ndarray,
    pad: np.float32,
    nx_max: np.ndarray,
    ny_max: np.ndarray,
    nx: np.ndarray,
    off: np.ndarray,
    flat: np.ndarray,
    ground_den: np.ndarray,
    nadir: int,
    max_depth: np.float32,
    n_rays: int,
    depth: np.ndarray,
    feats: np.ndarray,
    min_depth: np.ndarray,
) -> None:
    """The depth channels (``depth / max_depth``) and each view's minimum depth from the
    marched rays ``depth`` (B, V * n_rays): the nadir ray is the height over the cell under
    the camera, rays pointing down (``ground_den`` > 0: ``-sin(elevation)``) end at the
    ground plane, all clipped to [0, max_depth]."""
    zero = np.float32(0.0)
    nv = depth.shape[1] // n_rays
    for r in range(len(si)):
        k = si[r]
        pz = pos[r, 2]
        under = _height_at(
            np.float32(pos[r, 0]),
            np.float32(pos[r, 1]),
            ox[k],
            oy[k],
            inv[k],
            pad,
            nx_max[k],
            ny_max[k],
            nx[k],
            off[k],
            flat,
        )
        depth[r, nadir] = np.float32(_maximum(pz - np.float64(under), 0.0))
        # Branch-free passes (they vectorise): ground plane and clip, channels, minima.
        for c in range(depth.shape[1]):
            d = depth[r, c]
            den = ground_den[c]
            dg = np.float32(_minimum(np.float64(d), pz / (den if den > 0 else 1.0)))
            depth[r, c] = _clip(dg if den > 0 else d, zero, max_depth)
        for v in range(nv):
            for j in range(n_rays):
                feats[r, v, j] = depth[r, v * n_rays + j] / max_depth
            m = depth[r, v * n_rays]
            for j in range(1, n_rays):
                m = _minimum(m, depth[r, v * n_rays + j])
            min_depth[r, v] = m
