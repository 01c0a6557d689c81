"""Batched rendering of view feature vectors from scenes at arbitrary poses.

One call renders B poses spread over any number of scenes. Each of the five views (front,
rear, left, right, down; 90 degree cones) yields a D = 34 vector:

==============  ====  ===========================================================
channel group   size  content
==============  ====  ===========================================================
depth           8     ray-marched depth along 8 rays of the view, clip(m, 0, 100)/100
semantic        8     sum over visible objects of salience x category code
colour          3     salience-weighted mean RGB of visible objects
object          3     tanh(total salience), bearing in view (-1..1), range/100 of the
                      most salient object
landmark        8     name code of the nearest landmark in the cone (zeros if none)
landmark_geom   2     bearing in view (-1..1) and range/600 of that landmark
place           2     scene ground-texture field at the point the view looks at
==============  ====  ===========================================================

Objects are visible when inside the view cone, within ``semantic_range_m`` and with a clear
line of sight to their top over the height grid. Noise and glitch (outlier) frames come from
a counter-based hash of (noise_key, view, channel), so a pose rendered again with the same
key is bit-identical. See data_specs/synth.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from nkbench.world.counter_rng import splitmix64
from nkbench.world.embedding import EMBED_DIM
from nkbench.world.scene_stack import SceneSet, SceneStack
from nkbench.world.threads import pool as thread_pool
from nkbench.world.threads import row_parts

VIEW_NAMES: tuple[str, ...] = ("front", "rear", "left", "right", "down")
# ENU heading offset of each horizontal view's axis (left is +90 deg, counter-clockwise).
VIEW_AZIMUTH = np.array([0.0, np.pi, np.pi / 2, -np.pi / 2])
N_RAYS = 8
CHANNELS: tuple[tuple[str, int, str], ...] = (
    ("depth", N_RAYS, "ray-marched depth along 8 rays of the view cone, clip(m, 0, max)/max"),
    ("semantic", EMBED_DIM, "sum of salience x hashed category code of visible objects"),
    ("colour", 3, "salience-weighted mean RGB of visible objects"),
    ("object", 3, "tanh(total salience), bearing in view and range of the most salient object"),
    ("landmark", EMBED_DIM, "hashed name code of the nearest landmark in the cone (0 if none)"),
    ("landmark_geom", 2, "bearing in view (-1..1) and range/600 of that landmark (1 if none)"),
    ("place", 2, "scene ground-texture field at the point the view looks at"),
)
FEATURE_DIM = sum(c[1] for c in CHANNELS)
_OFF = {}
_o = 0
for _name, _size, _ in CHANNELS:
    _OFF[_name] = slice(_o, _o + _size)
    _o += _size
HALF_FOV = np.pi / 4


@dataclass(frozen=True)
class RenderConfig:
    """Renderer knobs. The defaults define the synth benchmark's observations.

    Attributes:
        noise_std: Additive Gaussian noise on every channel.
        depth_noise_rel: Extra noise on depth channels, relative to the depth value.
        glitch_rate: Probability per (pose, view) of an outlier frame (uniform [-1, 1]).
        max_depth_m: Depth clip (TravelUAV depth images clip at 100 m).
        depth_samples: Geometric march samples per level ray, from 0.5 m to ``max_depth_m``
            (rays pointing down use half as many, ending where they meet the ground).
        semantic_range_m: Objects farther than this are not rendered.
        landmark_range_m: Horizontal range within which landmarks appear.
        target_range_m: Range within which ``target_visible`` can be true.
        los_samples: Line-of-sight samples between the camera and an object.
        place_lookahead_m: Horizontal views sample the ground texture this far ahead.
        landmark_occlusion: Landmarks hidden behind the height grid are not seen (line of
            sight to 60% of their height).
        outlier_rate: Probability per pose of an outlier frame: the place evidence (landmark,
            landmark_geom and place channels of every view) comes from a pose
            ``outlier_offset_m`` away in a random direction, as a mis-association would give.
        outlier_offset_m: Range (m) of that displacement.
    """

    noise_std: float = 0.02
    depth_noise_rel: float = 0.03
    glitch_rate: float = 0.02
    max_depth_m: float = 100.0
    depth_samples: int = 20
    semantic_range_m: float = 100.0
    landmark_range_m: float = 250.0
    target_range_m: float = 60.0
    los_samples: int = 12
    place_lookahead_m: float = 20.0
    landmark_occlusion: bool = True
    outlier_rate: float = 0.05
    outlier_offset_m: tuple[float, float] = (40.0, 120.0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class RenderOutput:
    """What :func:`render_views` returns for B poses.

    Attributes:
        features: (B, V, D) float32 noisy view features.
        min_depth: (B, V) noise-free minimum ray depth per view, metres.
        target_visible: (B, V) target inside the view cone, in range, line of sight clear.
        target_distance: (B,) 3-D distance to the target (NaN without targets).
        glitched: (B, V) glitched views (uniform noise vectors).
        outlier: (B,) outlier frames (place evidence of a displaced pose).
    """

    features: NDArray[np.float32]
    min_depth: NDArray[np.float32]
    target_visible: NDArray[np.bool_]
    target_distance: NDArray[np.float64]
    glitched: NDArray[np.bool_]
    outlier: NDArray[np.bool_] | None = None


def view_layout(config: RenderConfig | None = None) -> dict[str, Any]:
    """The ``views`` object of info.json for this renderer."""
    config = config or RenderConfig()
    return {
        "names": list(VIEW_NAMES),
        "feature_dim": FEATURE_DIM,
        "channels": [{"name": n, "size": s, "description": d} for n, s, d in CHANNELS],
        "renderer": {"name": "nkbench-heightgrid", "version": "3", **config.to_dict()},
    }


def render_config_of(info: dict[str, Any]) -> RenderConfig:
    """The renderer knobs a dataset was made with (its info.json ``views.renderer``).

    Keys that are not knobs (name, version) are ignored; knobs a dataset does not record
    keep their defaults.
    """
    rc = (info.get("views") or {}).get("renderer") or {}
    names = {f.name for f in dataclasses.fields(RenderConfig)}
    return RenderConfig(**{k: v for k, v in rc.items() if k in names})


def _ray_table() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Heading-frame ray azimuth (rad), cos and sin of elevation for V*N_RAYS rays."""
    az, el = [], []
    offs = np.radians([-33.75, -11.25, 11.25, 33.75])
    for a in VIEW_AZIMUTH:
        for e in (0.0, np.radians(-30.0)):
            for o in offs:
                az.append(a + o)
                el.append(e)
    # Down view: nadir plus a ring of 7 rays 35 degrees off nadir.
    az.append(0.0)
    el.append(-np.pi / 2)
    for k in range(7):
        az.append(2 * np.pi * k / 7)
        el.append(-np.pi / 2 + np.radians(35.0))
    az_a, el_a = np.array(az), np.array(el)
    return az_a, np.cos(el_a), np.sin(el_a)


RAY_AZ, RAY_COS_EL, RAY_SIN_EL = _ray_table()
_LEVEL_RAYS = np.nonzero(RAY_SIN_EL > -1e-9)[0]
_NADIR = int(np.argmin(RAY_SIN_EL))
# Rays pointing down end at the ground plane: -sin(elevation) (0 for the others).
_GROUND_DEN = np.where(RAY_SIN_EL < 0, -np.minimum(RAY_SIN_EL, -1e-9), 0.0)
_DOWN_RAYS = np.nonzero((RAY_SIN_EL <= -1e-9) & (np.arange(len(RAY_SIN_EL)) != _NADIR))[0]
# One hash gives two normals (Box-Muller), so (V, ceil(D/2)) counters per frame.
_HALF_D = (FEATURE_DIM + 1) // 2
_CTR = splitmix64(np.arange(len(VIEW_NAMES) * _HALF_D, dtype=np.uint64) + np.uint64(1))
_CTR = _CTR.reshape(len(VIEW_NAMES), _HALF_D)
# Channel offsets the compiled view loop writes: semantic, colour, object, landmark, geometry.
_CH = np.array(
    [_OFF[c].start for c in ("semantic", "colour", "object", "landmark", "landmark_geom")]
)
# Texture frequencies up to which the place means are sequential sums (numpy's order).
_SEQ_MEAN_MAX_F = 14


def _cached(st: SceneStack, key: tuple[Any, ...], build: Any) -> Any:
    """``build()`` cached on the stack under ``key`` (render threads may race here: the
    value is built whole, then published in one assignment)."""
    cache = st.__dict__.setdefault("_render_cache", {})
    if key not in cache:
        cache[key] = build()
    return cache[key]


def _grid(st: SceneStack) -> tuple[Any, ...]:
    """Per-scene grid constants of the compiled lookups: float32 origin, inverse resolution,
    border and largest padded index, the widths, offsets and heights of the grids, then the
    offsets, widths, heights and level of the pyramid level line-of-sight samples probe."""
    from nkbench.world.kernels.depth import PROBE_LEVEL  # noqa: PLC0415

    probe = min(PROBE_LEVEL, st.mip_levels - 1)
    return (
        st.origin[:, 0].astype(np.float32),
        st.origin[:, 1].astype(np.float32),
        (1.0 / st.res).astype(np.float32),
        np.float32(st.pad),
        (st.nx - 1).astype(np.float32),
        (st.ny - 1).astype(np.float32),
        st.nx,
        st.offset,
        st.flat_height,
        np.ascontiguousarray(st.mip_off[:, probe]),
        np.ascontiguousarray(st.mip_nx[:, probe]),
        st.mip_flat,
        probe,
    )


@dataclass(frozen=True)
class _MarchPlan:
    """What a march over some rays with samples ``s`` needs beyond the rows (see _march)."""

    # Per scene: whether its rows' rays need index clipping (rays longer than the border),
    # its sample gaps in cells and the log2 arguments of its level rays' pyramid levels.
    clip: NDArray[np.bool_]
    gap: NDArray[np.float32]
    level_arg: NDArray[np.float32]
    # Whether every scene has the same gaps (then row 0 of ``level_arg`` serves every row).
    shared: bool
    tier_level: NDArray[np.int64]
    tier_off: NDArray[np.int64]
    tier_flat: NDArray[np.float32]
    reach: NDArray[np.float64]
    inv_cells: np.float32
    # Per elevation: sin, cos, the rays' columns and the index among rays pointing down
    # (-1: level rays).
    groups: tuple[tuple[np.float32, np.float32, NDArray[np.int64], int], ...]
    down_sin: NDArray[np.float32]


def _march_plan(
    st: SceneStack, rays: NDArray[np.int64], s: NDArray[np.float32], inv: NDArray[np.float32]
) -> _MarchPlan:
    """The per-call constants of :func:`_march` (``inv``: each scene's float32 inverse
    resolution). Everything a row reads is its own scene's: a row never depends on its
    batch."""
    # The level of detail uses at least one cell per metre of sample gap (a floor that keeps
    # coarse-grid maps on conservative, coarser levels).
    floor = np.maximum(inv, np.float32(1.0))
    gap = np.diff(s, append=s[-1] * 2 - s[-2])[None, :] * floor[:, None]
    # Upper bounds on every height a sample can read, from max-filtered pyramid levels of
    # growing reach (+inf where rows need clipping): a sample above its bound cannot hit, so
    # it is not looked up. Tier t covers samples whose cells (and pyramid block) lie within
    # reach[t] grid cells of the camera cell.
    top = st.mip_levels - 1
    inv_cells = 1.0 / float(st.res.min())
    far = float(s[-1]) * inv_cells + 2.0**top + 1.0  # widest reach any sample needs
    tiers = tuple((g, 3) for g in range(2, top + 1)) + ((top, int(far // 2**top) + 2),)
    # The tiers' tables in one flat array: scene k's table of tier t at tier_off[k, t].
    tables = [st.window_max(g, r) for g, r in tiers]
    base = np.cumsum([0] + [len(f) for f, _ in tables[:-1]])
    tier_off = np.stack([o + b for (_, o), b in zip(tables, base, strict=True)], axis=1)
    tier_flat = np.concatenate([f for f, _ in tables])
    reach = np.array([r * 2.0**g for g, r in tiers])
    reach[-1] = np.inf
    sin_all = RAY_SIN_EL[rays].astype(np.float32)
    els = np.unique(sin_all)
    down = els[~(els > np.float32(-1e-6))]
    groups = []
    for el in els:
        cols = rays[sin_all == el]
        e = -1 if el > np.float32(-1e-6) else int(np.searchsorted(down, el))
        groups.append((el, np.float32(RAY_COS_EL[cols[0]]), cols, e))
    return _MarchPlan(
        clip=float(s[-1]) * inv.astype(np.float64) + 1.0 >= float(st.pad),
        gap=np.ascontiguousarray(gap),
        level_arg=np.log2(np.maximum(gap, np.float32(1.0))),
        shared=bool((floor == floor[0]).all()),
        tier_level=np.array([g for g, _ in tiers], np.int64),
        tier_off=tier_off.astype(np.int64),
        tier_flat=tier_flat,
        reach=reach,
        inv_cells=np.float32(inv_cells),
        groups=tuple(groups),
        down_sin=down,
    )


def _march(
    st: SceneStack,
    si: NDArray[np.int64],
    pos: NDArray[np.float64],
    grid: tuple[Any, ...],
    rays: NDArray[np.int64],
    s: NDArray[np.float32],
    max_depth: float,
    trig: tuple[NDArray[np.float32], NDArray[np.float32]],
    depth: NDArray[np.float32],
) -> None:
    """Depth (``depth[:, rays]``) of the first sample at or below the height grid along rays.

    Samples are ``s`` (a geometric sequence ending at ``max_depth``) scaled per ray so a ray
    pointing down ends where it meets the ground plane; ``trig`` holds the float32 cosine
    and sine of every ray's world azimuth (B, len(RAY_AZ)). Works in float32 grid-index
    units; grids carry a zero border wider than ``max_depth``, so only rows outside their
    map (or on maps whose rays outreach the border) need index clipping. Rays of equal
    elevation share their sample distances, heights above ground and pyramid levels; samples
    above every height they can read (bounds from the stack's
    :meth:`~nkbench.world.scene_stack.SceneStack.window_max` tables) cannot hit and are
    skipped.
    """
    from nkbench.world.kernels.depth import (  # noqa: PLC0415
        march_group,
        march_scales,
        march_start,
    )

    b = len(pos)
    ox, oy, inv, pad = grid[:4]
    plan = _cached(
        st, ("march", rays.tobytes(), s.tobytes()), lambda: _march_plan(st, rays, s, inv)
    )
    pz, fi0, fj0 = (np.empty(b, np.float32) for _ in range(3))
    out = np.empty(b, bool)
    bounds = np.empty((b, len(plan.tier_level)), np.float32)
    march_start(
        pos, si, ox, oy, inv, pad, st.nx, st.ny, plan.clip, plan.tier_level, plan.tier_off,
        plan.tier_flat, st.mip_nx, pz, fi0, fj0, out, bounds,
    )  # fmt: skip
    # Rays pointing down: per-row sample scales, and the log2 arguments of their levels.
    scale = np.empty((len(plan.down_sin), b), np.float32)
    lvl_arg = np.empty((len(plan.down_sin), b, len(s)), np.float32)
    march_scales(pz, si, plan.down_sin, plan.gap, np.float32(max_depth), scale, lvl_arg)
    log2_down = np.log2(lvl_arg)
    level_arg = plan.level_arg[:1] if plan.shared else plan.level_arg[si]
    ones = np.ones(b, np.float32)
    for el, cos_el, cols, e in plan.groups:
        sc, log2_arg = (ones, level_arg) if e < 0 else (scale[e], log2_down[e])
        march_group(
            si, pz, fi0, fj0, out, sc, el, cos_el, s, log2_arg, st.mip_levels - 1,
            plan.inv_cells, bounds, plan.reach, trig[0], trig[1], cols, inv, st.nx, st.ny,
            st.mip_nx, st.mip_off, st.mip_flat, np.float32(max_depth), depth,
        )  # fmt: skip


def render_views(
    scenes: SceneSet,
    scene_ids: ArrayLike,
    positions: ArrayLike,
    yaws: ArrayLike,
    noise_keys: ArrayLike,
    targets: ArrayLike | None = None,
    config: RenderConfig | None = None,
    workers: int | None = None,
) -> RenderOutput:
    """Render the five view feature vectors of B poses.

    Rows are independent and all randomness is keyed per row, so the result does not depend
    on batch composition, order or ``workers`` (threads splitting the rows).

    Args:
        scenes: The scenes the rows refer to.
        scene_ids: (B,) scene ids (str) or stack row indices (int).
        positions: (B, 3) world ENU positions.
        yaws: (B,) ENU headings (views are level; roll and pitch are ignored).
        noise_keys: (B,) int64 counter keys (see :func:`nkbench.world.counter_rng.frame_noise_keys`).
        targets: Optional (B, 3) target positions for ``target_visible``/``target_distance``.
        config: Renderer knobs.
        workers: Threads to split large batches over (default
            :func:`nkbench.world.threads.default_workers`).

    Returns:
        A :class:`RenderOutput`.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    b = len(pos)
    nv = len(VIEW_NAMES)
    out = RenderOutput(
        np.empty((b, nv, FEATURE_DIM), np.float32),
        np.empty((b, nv), np.float32),
        np.empty((b, nv), bool),
        np.empty(b),
        np.empty((b, nv), bool),
        np.empty(b, bool),
    )
    if b == 0:
        return out
    ids = np.asarray(scene_ids).reshape(b)
    yw = np.asarray(yaws, dtype=np.float64).reshape(b)
    ky = np.asarray(noise_keys, dtype=np.int64).reshape(b)
    tg = None if targets is None else np.asarray(targets, dtype=np.float64).reshape(b, 3)
    # Each part writes its rows of ``out``; the calling thread renders the last part (the
    # compiled passes release the GIL, so the parts run in parallel).
    cuts = row_parts(b, workers)
    jobs = [
        (scenes, ids[lo:hi], pos[lo:hi], yw[lo:hi], ky[lo:hi], None if tg is None else tg[lo:hi])
        + (config, _rows_of(out, lo, hi))
        for lo, hi in cuts
    ]
    pending = [thread_pool(len(cuts) - 1).submit(_render, *j) for j in jobs[:-1]]
    _render(*jobs[-1])
    for p in pending:
        p.result()
    return out


def _rows_of(out: RenderOutput, lo: int, hi: int) -> RenderOutput:
    """Rows ``lo:hi`` of every field of ``out`` (views, contiguous)."""
    return RenderOutput(*(getattr(out, f.name)[lo:hi] for f in dataclasses.fields(out)))


def _render(
    scenes: SceneSet,
    scene_ids: ArrayLike,
    positions: ArrayLike,
    yaws: ArrayLike,
    noise_keys: ArrayLike,
    targets: ArrayLike | None,
    config: RenderConfig | None,
    out: RenderOutput,
) -> None:
    """Render rows into ``out`` (arrays of their shapes, contiguous)."""
    # The compiled loops import numba (half a second): on first use, not with the package.
    # Between them numpy computes the functions whose bits libm does not reproduce (see
    # nkbench.world.kernels), each in one call over a flat array.
    from nkbench.world.kernels.depth import finish_depths  # noqa: PLC0415
    from nkbench.world.kernels.noise import (  # noqa: PLC0415
        apply_noise,
        frame_uniforms,
        outlier_poses,
    )
    from nkbench.world.kernels.place import place_channels  # noqa: PLC0415
    from nkbench.world.kernels.views import (  # noqa: PLC0415
        near_objects,
        view_channels,
        view_inputs,
    )

    cfg = config or RenderConfig()
    st = scenes.stack
    pos = np.ascontiguousarray(np.asarray(positions, dtype=np.float64).reshape(-1, 3))
    b = len(pos)
    yaw = np.ascontiguousarray(np.asarray(yaws, dtype=np.float64).reshape(b))
    si = np.ascontiguousarray(st.index_of(np.asarray(scene_ids).reshape(b)))
    keys = np.ascontiguousarray(np.asarray(noise_keys, dtype=np.int64).reshape(b)).view(np.uint64)
    nv, dd = len(VIEW_NAMES), FEATURE_DIM
    grid = _cached(st, ("grid",), lambda: _grid(st))
    # Every channel is written below (depth, view and place passes), then noised in place.
    feats = out.features

    # -- depth: geometric ray march over the height grid (level rays need more samples)
    ray_yaw = (yaw[:, None] + RAY_AZ[None, :]).astype(np.float32)
    trig = (np.cos(ray_yaw), np.sin(ray_yaw))
    depth = np.empty((b, len(RAY_AZ)), np.float32)
    for rays, n in ((_LEVEL_RAYS, cfg.depth_samples), (_DOWN_RAYS, max(4, cfg.depth_samples // 2))):
        s = (0.5 * (cfg.max_depth_m / 0.5) ** (np.arange(n) / (n - 1))).astype(np.float32)
        _march(st, si, pos, grid, rays, s, cfg.max_depth_m, trig, depth)
    # Nadir: in a 2.5-D world the first hit straight down is the cell under the camera.
    min_depth = out.min_depth
    finish_depths(
        pos, si, *grid[:9], _GROUND_DEN, _NADIR, np.float32(cfg.max_depth_m), N_RAYS, depth, feats,
        min_depth,
    )  # fmt: skip

    # -- objects near each row (bucketed candidates): range test on the buckets' coordinate
    # tables (NaN marks empty slots), then the objects in range only
    bx, by = st.bucket_xy()
    near_args = (pos, si, st.origin, st.bucket_m, st.gx, st.gy, st.bucket_offset, bx, by)
    near_args += (st.buckets, float(cfg.semantic_range_m**2))
    cb, oi = np.empty(16 * b, np.int64), np.empty(16 * b, np.int64)
    n_near = near_objects(*near_args, cb, oi)
    if n_near > len(cb):
        cb, oi = np.empty(n_near, np.int64), np.empty(n_near, np.int64)
        near_objects(*near_args, cb, oi)
    cb, oi = cb[:n_near], oi[:n_near]

    # -- place evidence (landmark fixes, ground texture) comes from a displaced pose in
    # outlier frames
    outlier = out.outlier
    outlier[:] = False
    ppos = pos
    if cfg.outlier_rate > 0:
        ppos = np.empty_like(pos)
        lo, hi = cfg.outlier_offset_m
        outlier_poses(
            keys, nv + 1, float(cfg.outlier_rate), float(lo), float(hi), pos, ppos, outlier
        )

    # -- views of objects, landmarks and targets: relative vectors, one arctan2 over all
    tg = np.zeros((0, 3))
    tdist = out.target_distance
    tdist[:] = np.nan
    if targets is not None:
        tg = np.ascontiguousarray(np.asarray(targets, dtype=np.float64).reshape(b, 3))
    nl = st.lm_pos.shape[1]
    rel, d3, ldxy = np.empty((n_near, 3)), np.empty(n_near), np.empty((b, nl))
    elev = np.empty(n_near, np.int64)
    ya, xa = np.empty((2, 2 * n_near + b * nl + 2 * len(tg)))
    view_inputs(cb, oi, si, pos, ppos, tg, st.obj_pos, st.obj_height, st.lm_pos, rel, d3, ldxy,
                tdist, elev, ya, xa)  # fmt: skip
    atan = np.arctan2(ya, xa)
    ng = b * nv
    wsum, down_y, down_x = np.empty((3, ng))
    down_g = np.empty(ng, np.int64)
    tvis = out.target_visible
    tvis[:] = False
    fk = (np.arange(cfg.los_samples, dtype=np.float32) + 0.5) / cfg.los_samples
    n_down = view_channels(
        cb, oi, si, pos, ppos, yaw, tg, rel, d3, ldxy, tdist, elev, atan, VIEW_AZIMUTH, HALF_FOV,
        st.obj_pos, st.obj_height, st.obj_radius, st.obj_emb, st.obj_rgb, st.lm_valid,
        st.lm_pos, st.lm_height, st.lm_radius, st.lm_emb, st.res, float(cfg.semantic_range_m),
        float(cfg.landmark_range_m), bool(cfg.landmark_occlusion), float(cfg.target_range_m),
        fk, *grid, _CH, feats, wsum, down_y, down_x, down_g, tvis,
    )  # fmt: skip
    o = _OFF["object"].start
    feats[:, :, o] = np.tanh(wsum).reshape(b, nv)
    if n_down:
        # The most salient object's down-view bearing: the lateral angle from nadir.
        nadir_b = np.arctan2(down_y[:n_down], down_x[:n_down]) / HALF_FOV
        feats.reshape(ng, dd)[down_g[:n_down], o + 1] = nadir_b

    # -- place: the scene's ground-texture field where each view looks
    nf = st.tex_freq.shape[1]
    # numpy sums 8 or more terms pairwise: those means stay in numpy.
    wave = np.empty((b, nv, nf) if nf > _SEQ_MEAN_MAX_F else (0, 0, 0))
    p = _OFF["place"].start
    place_channels(ppos, yaw, si, VIEW_AZIMUTH, float(cfg.place_lookahead_m), st.tex_freq,
                   st.tex_phase, p, feats, wave)  # fmt: skip
    if len(wave):
        feats[:, :, p] = wave[..., : nf // 2].mean(-1)
        feats[:, :, p + 1] = wave[..., nf // 2 :].mean(-1)

    # -- noise and glitches (counter-based: identical for the same key)
    u1 = np.empty((b,) + _CTR.shape, np.float32)
    u2 = np.empty_like(u1)
    frame_uniforms(keys, _CTR, u1, u2)
    glitched = out.glitched
    dsl = _OFF["depth"]
    apply_noise(
        np.log(u1), np.cos(u2), np.sin(u2), np.float32(cfg.noise_std), dsl.start, dsl.stop,
        np.float32(cfg.depth_noise_rel), keys, float(cfg.glitch_rate), feats, glitched,
    )  # fmt: skip
