"""The renderer's compiled passes against whole-array numpy formulations of the same channels.

Each oracle is the numpy code the compiled loops replaced (same dtypes, same operation order),
without any of their shortcuts (bounds, pyramid probes, buckets): results must be identical
to the bit.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from nkbench.world import RenderConfig, Scene, SceneSet, render_views
from nkbench.world.counter_rng import (
    counter_hash,
    frame_noise_keys,
    gaussian_pair,
    splitmix64,
    uniform01,
)
from nkbench.world.render import (
    _CTR,
    _DOWN_RAYS,
    _LEVEL_RAYS,
    _NADIR,
    _OFF,
    FEATURE_DIM,
    HALF_FOV,
    N_RAYS,
    RAY_AZ,
    RAY_COS_EL,
    RAY_SIN_EL,
    VIEW_AZIMUTH,
)

from .conftest import random_scene, wall_scene

CLEAN = RenderConfig(noise_std=0.0, depth_noise_rel=0.0, glitch_rate=0.0, outlier_rate=0.0)
f32 = np.float32


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _poses(st, b: int, seed: int, z_choices=(-0.0, 0.0, 0.4, 2.0, 8.0, 20.0, 35.0, 80.0)):
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, len(st.ids), b)
    lo = st.origin[rows] - 60.0
    span = (st.nx[rows] - 2 * st.pad)[:, None] * st.res[rows][:, None] + 120.0
    pos = np.c_[lo + rng.uniform(0, 1, (b, 2)) * span, rng.choice(z_choices, b)]
    pos[:, 2] += rng.choice([0.0, 1.0], b) * rng.uniform(0, 3, b)
    yaw = rng.uniform(-np.pi, np.pi, b)
    yaw[: b // 6] = rng.integers(-8, 9, b // 6) * (np.pi / 4)
    keys = frame_noise_keys(rng.integers(0, 2**40, b), rng.integers(0, 50, b))
    return rows, pos, yaw, keys


# -- depth: brute-force march over every sample of every ray


def _depth_oracle(st, rows, pos, yaw, cfg):
    b = len(pos)
    ox, oy = st.origin[rows, 0].astype(f32), st.origin[rows, 1].astype(f32)
    inv = (1.0 / st.res[rows]).astype(f32)
    pad = f32(st.pad)
    fi0 = (pos[:, 0].astype(f32) - ox) * inv + pad
    fj0 = (pos[:, 1].astype(f32) - oy) * inv + pad
    pz = pos[:, 2].astype(f32)
    nx, ny = st.nx[rows][:, None], st.ny[rows][:, None]
    inside = (fi0 >= pad) & (fj0 >= pad) & (fi0 < st.nx[rows] - pad) & (fj0 < st.ny[rows] - pad)
    depth = np.empty((b, len(RAY_AZ)), f32)
    for rays, n in ((_LEVEL_RAYS, cfg.depth_samples), (_DOWN_RAYS, max(4, cfg.depth_samples // 2))):
        s = (0.5 * (cfg.max_depth_m / 0.5) ** (np.arange(n) / (n - 1))).astype(f32)
        # Each row's own map: index clipping where its rays outreach the border, and a
        # level-of-detail floor of one cell per metre of sample gap.
        out = ~inside | (float(s[-1]) * inv.astype(np.float64) + 1.0 >= float(pad))
        gap = np.diff(s, append=s[-1] * 2 - s[-2])[None, :] * np.maximum(inv, f32(1.0))[:, None]
        s_mid = np.concatenate([s[:1], (s[1:] + s[:-1]) / 2]).astype(f32)
        for ray in rays:
            sin_el, cos_el = f32(RAY_SIN_EL[ray]), f32(RAY_COS_EL[ray])
            level = bool(sin_el > -1e-6)
            scale = np.ones(b, f32)
            if not level:
                reach = np.maximum(pz, 0.0) / -np.minimum(sin_el, f32(-1e-6))
                scale = np.minimum(f32(1.0), (reach + 1.0) / f32(cfg.max_depth_m)).astype(f32)
            lvl = np.ceil(np.log2(np.maximum(gap * scale[:, None], 1.0))).astype(np.int32)
            lvl = np.minimum(lvl, st.mip_levels - 1)
            step = cos_el * inv * scale
            ray_yaw = (yaw + RAY_AZ[ray]).astype(f32)
            ii = ((np.cos(ray_yaw) * step)[:, None] * s + fi0[:, None]).astype(np.int32)
            jj = ((np.sin(ray_yaw) * step)[:, None] * s + fj0[:, None]).astype(np.int32)
            ii = np.where(out[:, None], np.clip(ii, 0, nx - 1), ii)
            jj = np.where(out[:, None], np.clip(jj, 0, ny - 1), jj)
            r2 = rows[:, None]
            cell = st.mip_off[r2, lvl] + (jj >> lvl) * st.mip_nx[r2, lvl] + (ii >> lvl)
            h = st.mip_flat[cell]
            z = pz[:, None] + sin_el * (scale[:, None] * s)
            hit = z <= h
            first = hit.argmax(axis=1)
            h_first = h[np.arange(b), first]
            d = s_mid[first] * scale
            if not level:
                t_top = (pz - h_first) / -sin_el
                s_prev = np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0) * scale
                d = np.where((t_top >= s_prev) & (t_top <= s[first] * scale), t_top, d)
            depth[:, ray] = np.where(hit.any(axis=1), d, f32(cfg.max_depth_m))
    i = np.clip(fi0, 0.0, (st.nx[rows] - 1).astype(f32)).astype(np.int32)
    j = np.clip(fj0, 0.0, (st.ny[rows] - 1).astype(f32)).astype(np.int32)
    under = st.flat_height[st.offset[rows] + j * st.nx[rows] + i]
    depth[:, _NADIR] = np.maximum(pos[:, 2] - under, 0.0)
    with np.errstate(divide="ignore"):
        ground = np.where(RAY_SIN_EL < 0, pos[:, 2:3] / -np.minimum(RAY_SIN_EL, -1e-9), np.inf)
    depth = np.clip(np.minimum(depth, ground).astype(f32), 0.0, cfg.max_depth_m)
    depth = depth.reshape(b, -1, N_RAYS)
    min_depth = depth[:, :, 0]
    for k in range(1, N_RAYS):
        min_depth = np.minimum(min_depth, depth[:, :, k])
    return depth / cfg.max_depth_m, min_depth


@pytest.mark.parametrize("max_depth", [100.0, 140.0])
@pytest.mark.parametrize("mixed", [False, True])
def test_depth_matches_brute_force_march(max_depth, mixed):
    # mixed: maps finer than 1 m per cell beside coarser ones (per-row level-of-detail
    # floors and clipping).
    ss = SceneSet([random_scene(f"r{k}", k) for k in range(3)] + [wall_scene()])
    if mixed:
        ss = SceneSet(
            [random_scene("f", 1, n=300, res=0.25), random_scene("h", 2, n=200, res=0.5)]
            + [random_scene("c", 3), wall_scene(res=1.0)]
        )
    st = ss.stack
    cfg = RenderConfig(
        noise_std=0.0, depth_noise_rel=0.0, glitch_rate=0.0, outlier_rate=0.0, max_depth_m=max_depth
    )
    rows, pos, yaw, keys = _poses(st, 700, seed=int(max_depth))
    got = render_views(ss, rows, pos, yaw, keys, None, cfg, workers=2)
    want, want_min = _depth_oracle(st, rows, pos, yaw, cfg)
    assert _bits_equal(got.features[:, :, _OFF["depth"]].copy(), want)
    assert _bits_equal(got.min_depth, want_min)


# -- object, landmark, target and place channels on a flat world (every line of sight clear)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _assign_view(rel, yaw):
    dxy = np.hypot(rel[..., 0], rel[..., 1])
    elev = np.arctan2(rel[..., 2], dxy)
    bearing = _wrap(np.arctan2(rel[..., 1], rel[..., 0]) - yaw)
    ab = np.abs(bearing)
    hv = np.where(ab <= HALF_FOV, 0, np.where(ab > 3 * HALF_FOV, 1, np.where(bearing > 0, 2, 3)))
    inview = _wrap(bearing - VIEW_AZIMUTH[hv])
    lateral = -np.sin(yaw) * rel[..., 0] + np.cos(yaw) * rel[..., 1]
    down_b = np.arctan2(lateral, np.maximum(-rel[..., 2], 1e-6))
    view = np.where(elev <= -HALF_FOV, 4, np.where(elev <= HALF_FOV, hv, -1))
    return view, np.where(view == 4, down_b, inview)


def _clear_oracle(st, k, p, q, keep, n):
    """Line of sight from p to q (P, 3) over scene k's grid, the last ``keep`` metres ignored."""
    p = np.asarray(p, np.float64).reshape(-1, 3).astype(f32)
    dq = np.asarray(q, np.float64).reshape(-1, 3).astype(f32) - p
    d = np.sqrt((dq * dq).sum(axis=1))
    fmax = np.clip(1.0 - keep / np.maximum(d, 1e-6), 0.0, 1.0).astype(f32)
    f = ((np.arange(n, dtype=f32) + 0.5) / n)[None, :] * fmax[:, None]
    x, y, z = (dq[:, a : a + 1] * f + p[:, a : a + 1] for a in range(3))
    inv, pad = f32(1.0 / st.res[k]), f32(st.pad)
    fi = (x - f32(st.origin[k, 0])) * inv + pad
    fj = (y - f32(st.origin[k, 1])) * inv + pad
    i = np.clip(fi, 0.0, f32(st.nx[k] - 1)).astype(np.int32)
    j = np.clip(fj, 0.0, f32(st.ny[k] - 1)).astype(np.int32)
    return (z > st.flat_height[st.offset[k] + j * st.nx[k] + i]).all(axis=1)


def _views_oracle(st, rows, pos, yaw, tg, cfg):
    b, nv = len(pos), 5
    feats = np.zeros((b, nv, FEATURE_DIM), f32)
    for r in range(b):
        k = rows[r]
        n_obj = int(st.obj_valid[k].sum())
        op = st.obj_pos[k, :n_obj]
        near = (op[:, 0] - pos[r, 0]) ** 2 + (op[:, 1] - pos[r, 1]) ** 2 <= cfg.semantic_range_m**2
        # Candidates in bucket order, then object order (the renderer's summation order).
        bi = np.floor((op[:, 0] - st.origin[k, 0]) / st.bucket_m).astype(np.int64)
        bj = np.floor((op[:, 1] - st.origin[k, 1]) / st.bucket_m).astype(np.int64)
        key = np.clip(bj, 0, st.gy[k] - 1) * st.gx[k] + np.clip(bi, 0, st.gx[k] - 1)
        cand = np.nonzero(near)[0]
        cand = cand[np.lexsort((cand, key[cand]))]
        top = op[cand].copy()
        top[:, 2] += st.obj_height[k, cand] / 2.0
        rel = top - pos[r]
        d3 = np.linalg.norm(rel, axis=1)
        view, inview = _assign_view(rel, yaw[r])
        keep = st.obj_radius[k, cand] + 2.0 * st.res[k]
        clear = _clear_oracle(st, k, np.broadcast_to(pos[r], top.shape), top, keep, cfg.los_samples)
        wsum, sem, col = np.zeros(nv), np.zeros((nv, 8)), np.zeros((nv, 3))
        best = np.full(nv, -1)
        bw = np.zeros(nv)
        for q in range(len(cand)):
            v = view[q]
            if v < 0 or not d3[q] <= cfg.semantic_range_m or not d3[q] > 0.5 or not clear[q]:
                continue
            radius = st.obj_radius[k, cand[q]]
            w = min(max(np.float64(f32(2.0) * radius) / max(d3[q], 1.0), 0.0), 1.0)
            wsum[v] += w
            sem[v] += w * st.obj_emb[k, cand[q]].astype(np.float64)
            col[v] += w * st.obj_rgb[k, cand[q]].astype(np.float64)
            if best[v] < 0 or w > bw[v]:
                best[v], bw[v] = q, w
        objc = np.zeros((nv, 3))
        objc[:, 0] = np.tanh(wsum)
        objc[:, 2] = 1.0
        has = best >= 0
        objc[has, 1] = inview[best[has]] / HALF_FOV
        objc[has, 2] = d3[best[has]] / cfg.semantic_range_m
        feats[r, :, _OFF["semantic"]] = sem
        feats[r, :, _OFF["colour"]] = col / np.maximum(wsum, 1e-9)[:, None]
        feats[r, :, _OFF["object"]] = objc
    # Landmarks and place (main's whole-array formulation).
    si = rows
    lrel = st.lm_pos[si] - pos[:, None, :]
    lrel[..., 2] = 0.0
    ldxy = np.hypot(lrel[..., 0], lrel[..., 1])
    lv, lin = _assign_view(lrel, yaw[:, None])
    lv = np.where(ldxy <= st.lm_radius[si], 4, lv)
    lin = np.where(lv == 4, 0.0, lin)
    lok = st.lm_valid[si] & (ldxy <= cfg.landmark_range_m) & (lv >= 0)
    for r, ll in zip(*np.nonzero(lok & (lv != 4) & cfg.landmark_occlusion), strict=True):
        k = si[r]
        top = st.lm_pos[k, ll].copy()
        top[2] += 0.6 * st.lm_height[k, ll]
        keep = st.lm_radius[k, ll] + 2.0 * st.res[k]
        lok[r, ll] = _clear_oracle(st, k, pos[r], top, np.array([keep]), cfg.los_samples)[0]
    ld = np.where((lv[..., None] == np.arange(nv)) & lok[..., None], ldxy[..., None], np.inf)
    near = np.argmin(ld, axis=1)
    has = np.isfinite(np.take_along_axis(ld, near[:, None, :], axis=1)[:, 0, :])
    code = np.take_along_axis(st.lm_emb[si], near[:, :, None], axis=1)
    feats[:, :, _OFF["landmark"]] = np.where(has[..., None], code, 0.0)
    nb = np.take_along_axis(lin, near, 1)
    nr = np.take_along_axis(ldxy, near, 1)
    lg = np.stack(
        [np.where(has, nb / HALF_FOV, 0.0), np.where(has, nr / cfg.landmark_range_m, 1.0)], -1
    )
    feats[:, :, _OFF["landmark_geom"]] = np.clip(lg, -1.0, 1.0)
    look = np.concatenate([yaw[:, None] + VIEW_AZIMUTH[None, :], yaw[:, None]], axis=1)
    dist = np.r_[[cfg.place_lookahead_m] * 4, 0.0]
    gx = pos[:, 0:1] + np.cos(look) * dist
    gy = pos[:, 1:2] + np.sin(look) * dist
    fr, ph = st.tex_freq[si], st.tex_phase[si]
    arg = 2 * np.pi * (gx[:, :, None] * fr[:, None, :, 0] + gy[:, :, None] * fr[:, None, :, 1])
    wave = np.sin(arg + ph[:, None, :])
    half = max(1, wave.shape[2] // 2)
    second = wave[..., half:].mean(-1) if wave.shape[2] > 1 else np.zeros_like(wave[..., 0])
    feats[:, :, _OFF["place"]] = np.stack([wave[..., :half].mean(-1), second], axis=-1)
    trel = tg - pos
    tv, _ = _assign_view(trel, yaw)
    tdist = np.linalg.norm(trel, axis=1)
    tvis = np.zeros((b, nv), bool)
    for r in np.nonzero((tv >= 0) & (tdist <= cfg.target_range_m))[0]:
        clear = _clear_oracle(st, si[r], pos[r], tg[r], np.array([6.0]), cfg.los_samples)[0]
        tvis[r, tv[r]] = clear
    return feats, tvis, tdist


def _flat_scene(sid: str, seed: int, n_freq: int) -> Scene:
    rng = np.random.default_rng(seed)
    m = 60
    xy = rng.uniform(0, 300, (m, 2))
    landmarks = [
        {
            "name": f"lm{q}",
            "category": ["clock tower", "radio mast", "water tower"][q % 3],
            "color": ["red", "white", "blue"][q % 3],
            "position": [float(x), float(y), 0.0],
            "radius_m": float(rng.uniform(2, 6)),
            "height_m": float(rng.uniform(20, 80)),
        }
        for q, (x, y) in enumerate(rng.uniform(0, 300, (7, 2)))
    ]
    return Scene(
        scene_id=sid,
        style="test",
        origin=np.array([-5.0 * seed, 3.0]),
        resolution_m=2.0,
        height=np.zeros((150, 150), np.float32),
        obj_position=np.c_[xy + np.array([-5.0 * seed, 3.0]), rng.uniform(0.5, 2, m)],
        obj_radius=rng.uniform(0.5, 3, m),
        obj_height=rng.uniform(0.5, 3, m),
        obj_category=[["car", "bench", "fire hydrant"][k % 3] for k in range(m)],
        obj_color=[["red", "green", "blue"][k % 3] for k in range(m)],
        obj_size=["small"] * m,
        obj_kind=["vehicle"] * m,
        landmarks=landmarks,
        texture={
            "freq": rng.normal(0, 0.01, (n_freq, 2)).tolist(),
            "phase": rng.uniform(0, 6, n_freq).tolist(),
        },
        seed=seed,
    )


@pytest.mark.parametrize("n_freq", [1, 6, 16])
def test_view_channels_match_numpy_on_a_flat_world(n_freq):
    # 16 texture frequencies: numpy sums the place means pairwise, so they stay in numpy.
    ss = SceneSet([_flat_scene(f"f{k}", k, max(1, n_freq - k)) for k in range(3)])
    st = ss.stack
    rows, pos, yaw, keys = _poses(st, 500, seed=n_freq, z_choices=(1.0, 3.0, 20.0, 60.0))
    rng = np.random.default_rng(n_freq)
    tg = pos + rng.normal(0, 40, pos.shape)
    tg[:, 2] = np.abs(tg[:, 2]) + 1.0
    tg[:40] = pos[:40] * np.array([1.0, 1.0, 2.0])  # straight above
    # Cameras exactly on (and a hair off) the 45 degree cone boundary of an object's top.
    for q in range(60):
        k = rows[q]
        o = st.obj_pos[k, q % 50]
        top = o + [0.0, 0.0, st.obj_height[k, q % 50] / 2.0]
        sx, sy = rng.choice([-1, 1], 2)
        pos[q] = top + np.array([3.0 * sx, 4.0 * sy, 5.0 + [0, 1e-12, -1e-12][q % 3]]) * (q % 7 + 1)
    got = render_views(ss, rows, pos, yaw, keys, tg, CLEAN, workers=2)
    feats, tvis, tdist = _views_oracle(st, rows, pos, yaw, tg, CLEAN)
    other = np.setdiff1d(np.arange(FEATURE_DIM), np.r_[_OFF["depth"]])
    assert _bits_equal(got.features[:, :, other].copy(), feats[:, :, other].copy())
    assert _bits_equal(got.target_visible, tvis)
    assert _bits_equal(got.target_distance, tdist)
    assert got.target_visible.any() and (got.features[:, :, _OFF["landmark"]] != 0).any()


def _city_scene(sid: str, seed: int) -> Scene:
    """Blocks up to 60 m tall among the objects and landmarks of a flat scene."""
    flat = _flat_scene(sid, seed, 6)
    rng = np.random.default_rng(seed + 100)
    h = np.zeros((150, 150), np.float32)
    for _ in range(30):
        i, j = rng.integers(0, 140, 2)
        w, d = rng.integers(2, 10, 2)
        h[j : j + d, i : i + w] = rng.uniform(4, 60)
    return Scene(**{**{f: getattr(flat, f) for f in flat.__dataclass_fields__}, "height": h})


def test_views_match_numpy_among_buildings():
    # Occluded objects, landmarks (the next nearest may show) and targets.
    ss = SceneSet([_city_scene(f"c{k}", k) for k in range(3)])
    st = ss.stack
    rows, pos, yaw, keys = _poses(st, 500, seed=11, z_choices=(1.0, 3.0, 10.0, 30.0, 70.0))
    rng = np.random.default_rng(11)
    tg = pos + rng.normal(0, 30, pos.shape)
    tg[:, 2] = np.abs(tg[:, 2]) + 0.5
    got = render_views(ss, rows, pos, yaw, keys, tg, CLEAN, workers=2)
    feats, tvis, tdist = _views_oracle(st, rows, pos, yaw, tg, CLEAN)
    other = np.setdiff1d(np.arange(FEATURE_DIM), np.r_[_OFF["depth"]])
    assert _bits_equal(got.features[:, :, other].copy(), feats[:, :, other].copy())
    assert _bits_equal(got.target_visible, tvis)
    assert _bits_equal(got.target_distance, tdist)
    unblocked = render_views(ss, rows, pos, yaw, keys, tg, replace(CLEAN, landmark_occlusion=False))
    assert (unblocked.features != got.features).any(axis=2).any()  # something was hidden


# -- noise, glitches and outlier frames


def test_noise_glitches_and_outliers_match_counter_rng():
    ss = SceneSet([random_scene(f"r{k}", k) for k in range(3)] + [wall_scene()])
    st = ss.stack
    rows, pos, yaw, keys = _poses(st, 600, seed=5)
    cfg = RenderConfig(glitch_rate=0.2, outlier_rate=0.3, noise_std=0.05, depth_noise_rel=0.04)
    got = render_views(ss, rows, pos, yaw, keys, None, cfg, workers=2)
    nv = 5
    u = uniform01(counter_hash(keys[:, None], nv + 1, np.arange(3)[None, :]))
    outlier = u[:, 0] < cfg.outlier_rate
    lo, hi = cfg.outlier_offset_m
    dist, ang = lo + (hi - lo) * u[:, 1], 2 * np.pi * u[:, 2]
    ppos = pos.copy()
    ppos[outlier, 0] += dist[outlier] * np.cos(ang[outlier])
    ppos[outlier, 1] += dist[outlier] * np.sin(ang[outlier])
    clean = render_views(ss, rows, pos, yaw, keys, None, CLEAN, workers=1).features
    moved = render_views(ss, rows, ppos, yaw, keys, None, CLEAN, workers=1).features
    place = np.r_[_OFF["landmark"], _OFF["landmark_geom"], _OFF["place"]]
    clean[:, :, place] = moved[:, :, place]
    h = splitmix64(splitmix64(keys.view(np.uint64))[:, None, None] ^ _CTR[None])
    g = gaussian_pair(h).reshape(len(pos), nv, -1)[:, :, :FEATURE_DIM]
    want = clean + g * np.full(FEATURE_DIM, cfg.noise_std, f32)
    dsl = _OFF["depth"]
    want[:, :, dsl] += g[:, :, dsl] * (cfg.depth_noise_rel * clean[:, :, dsl])
    ug = uniform01(counter_hash(keys[:, None], np.arange(nv)[None, :], FEATURE_DIM))
    glitched = ug < cfg.glitch_rate
    gb, gv = np.nonzero(glitched)
    codes = FEATURE_DIM + 1 + np.arange(FEATURE_DIM)
    vals = uniform01(counter_hash(keys[gb][:, None], gv[:, None], codes))
    want[gb, gv] = (vals * 2.0 - 1.0).astype(f32)
    assert outlier.any() and glitched.any()
    assert _bits_equal(got.outlier, outlier)
    assert _bits_equal(got.glitched, glitched)
    assert _bits_equal(got.features, want)


def test_compiled_wrap_and_min_max_match_numpy():
    from nkbench.world.kernels.numpy_scalars import _clip, _maximum, _minimum  # noqa: PLC0415
    from nkbench.world.kernels.views import _wrap  # noqa: PLC0415

    rng = np.random.default_rng(0)
    edges = [np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 5 * np.pi, 0.0, -0.0, 1e300, np.inf, np.nan]
    edges += [np.nextafter(e, d) for e in (np.pi, -np.pi, 3 * np.pi, -3 * np.pi) for d in (-9, 9)]
    a = np.r_[edges, rng.uniform(-7, 7, 3000), rng.normal(0, 40, 3000)]
    with np.errstate(invalid="ignore"):  # inf
        want = (a + np.pi) % (2 * np.pi) - np.pi
    got = np.array([_wrap(x) for x in a])
    assert _bits_equal(got, want)
    vals = np.array([-0.0, 0.0, np.nan, -1.0, 1.0, 1e-6])
    x, y = np.meshgrid(vals, vals)
    for fn, ref in ((_maximum, np.maximum), (_minimum, np.minimum)):
        assert _bits_equal(
            np.array([fn(p, q) for p, q in zip(x.flat, y.flat, strict=True)]), ref(x, y).ravel()
        )
    assert _bits_equal(np.array([_clip(p, 0.0, 1.0) for p in vals]), np.clip(vals, 0.0, 1.0))
