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

from nkbench.world.counter_rng import box_muller_pair, counter_hash, splitmix64, uniform01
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
        "renderer": {"name": "nkbench-heightgrid", "version": "2", **config.to_dict()},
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
_DOWN_RAYS = np.nonzero((RAY_SIN_EL <= -1e-9) & (np.arange(len(RAY_SIN_EL)) != _NADIR))[0]
# One hash gives two normals (Box-Muller), so (V, ceil(D/2)) counters per frame.
_HALF_D = (FEATURE_DIM + 1) // 2
_CTR = splitmix64(np.arange(len(VIEW_NAMES) * _HALF_D, dtype=np.uint64) + np.uint64(1))
_CTR = _CTR.reshape(len(VIEW_NAMES), _HALF_D)


def _wrap(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Rows:
    """Per-row scene constants gathered once per call."""

    def __init__(self, st: SceneStack, si: NDArray[np.int64]) -> None:
        self.si = si
        self.ox = st.origin[si, 0].astype(np.float32)
        self.oy = st.origin[si, 1].astype(np.float32)
        self.inv = (1.0 / st.res[si]).astype(np.float32)
        self.nx = st.nx[si]
        self.ny = st.ny[si]
        self.off = st.offset[si]
        self.nx_min = float(st.nx.min())
        self.ny_min = float(st.ny.min())
        self.nx32 = self.nx.astype(np.int32)
        self.off32 = self.off.astype(np.int32)
        self.pad = np.float32(st.pad)
        self.flat = st.flat_height
        self.mip_flat = st.mip_flat
        self.mip_levels = st.mip_levels
        # (B * L,) per-row level offsets and widths, indexed by row * L + level.
        self.mip_off = st.mip_off[si].astype(np.int32).reshape(-1)
        self.mip_nx = st.mip_nx[si].astype(np.int32).reshape(-1)
        self.mip_nx_at = st.mip_nx[si].astype(np.int32)  # (B, L)
        self.stack = st
        self.inv_stack = 1.0 / float(st.res.min())

    def grid_args(self) -> tuple[Any, ...]:
        """The per-row grid constants the compiled line-of-sight loops take."""
        return (
            self.ox,
            self.oy,
            self.inv,
            self.pad,
            (self.nx - 1).astype(np.float32),
            (self.ny - 1).astype(np.float32),
            self.nx32,
            self.off32,
            self.flat,
        )

    def inside(self, fi: NDArray, fj: NDArray) -> NDArray[np.bool_]:
        """Rows whose padded-grid index (fi, fj) lies inside their map (no clipping needed)."""
        return (
            (fi >= self.pad)
            & (fj >= self.pad)
            & (fi < self.nx - self.pad)
            & (fj < self.ny - self.pad)
        )

    def heights(self, rows: NDArray[np.int64], x: NDArray, y: NDArray) -> NDArray[np.float32]:
        """Heights at world x, y (P, n) of rows ``rows`` (P,) (clipped into the padded grid)."""
        inv = self.inv[rows][:, None]
        # In place, the same float32 operations as (x - ox) * inv + pad.
        fi = np.subtract(x, self.ox[rows][:, None])
        fi *= inv
        fi += self.pad
        fj = np.subtract(y, self.oy[rows][:, None])
        fj *= inv
        fj += self.pad
        # astype truncates toward zero; anything left of the grid lands in the zero border.
        # Points inside every grid (the usual case) need no clipping.
        if fi.size and fi.min() >= 0 and fi.max() <= self.nx_min - 1:
            i = fi.astype(np.int32)
        else:
            i = np.clip(fi, 0.0, (self.nx[rows] - 1).astype(np.float32)[:, None]).astype(np.int32)
        if fj.size and fj.min() >= 0 and fj.max() <= self.ny_min - 1:
            j = fj.astype(np.int32)
        else:
            j = np.clip(fj, 0.0, (self.ny[rows] - 1).astype(np.float32)[:, None]).astype(np.int32)
        j *= self.nx32[rows][:, None]
        i += j
        i += self.off32[rows][:, None]
        return np.take(self.flat, i)


def _march(
    rows: _Rows,
    pos: NDArray,
    yaw: NDArray,
    rays: NDArray[np.int64],
    s: NDArray[np.float32],
    max_depth: float,
) -> NDArray[np.float32]:
    """Depth (B, len(rays)) of the first sample at or below the height grid along rays.

    Samples are ``s`` (a geometric sequence ending at ``max_depth``) scaled per ray so a ray
    pointing down ends where it meets the ground plane. Works in float32 grid-index units;
    grids carry a zero border wider than ``max_depth``, so only rows outside their map need
    index clipping. Rays of equal elevation share their sample distances, heights above
    ground and pyramid levels, so those are computed per (row, sample) and broadcast over
    the rays; samples above every height they can read (bounds from the stack's
    :meth:`~nkbench.world.scene_stack.SceneStack.window_max` tables) cannot hit and are skipped.
    """
    b = len(pos)
    pz = pos[:, 2].astype(np.float32)
    fi0 = (pos[:, 0].astype(np.float32) - rows.ox) * rows.inv + rows.pad
    fj0 = (pos[:, 1].astype(np.float32) - rows.oy) * rows.inv + rows.pad
    out = ~rows.inside(fi0, fj0)
    inv_max = float(rows.inv.max(initial=0.0))
    if float(s[-1]) * inv_max + 1.0 >= float(rows.pad):
        out[:] = True  # rays longer than the zero border: clip every row
    # The level of detail uses at least one cell per metre of sample gap (a floor that keeps
    # coarse-grid maps on conservative, coarser levels).
    gap = np.diff(s, append=s[-1] * 2 - s[-2]) * max(inv_max, 1.0)
    # Upper bounds on every height a sample can read, from max-filtered pyramid levels of
    # growing reach (+inf where rows need clipping): a sample above its bound cannot hit, so
    # it is not looked up. Tier t covers samples whose cells (and pyramid block) lie within
    # reach[t] grid cells of the camera cell.
    top = rows.mip_levels - 1
    inv_cells = float(rows.inv_stack)
    far = float(s[-1]) * inv_cells + 2.0**top + 1.0  # widest reach any sample needs
    tiers = [(g, 3) for g in range(2, top + 1)]
    tiers.append((top, int(far // 2**top) + 2))
    ii0 = np.where(out, 0, fi0).astype(np.int32)
    jj0 = np.where(out, 0, fj0).astype(np.int32)
    bounds = np.empty((b, len(tiers)), np.float32)
    for t, (g, r) in enumerate(tiers):
        flat, off = rows.stack.window_max(g, r)
        cell = off[rows.si] + (jj0 >> g) * rows.mip_nx_at[:, g] + (ii0 >> g)
        bounds[:, t] = flat[cell]
    bounds[out] = np.inf
    reach = np.array([r * 2.0**g for g, r in tiers])
    reach[-1] = np.inf
    result = np.empty((b, len(rays)), np.float32)
    sin_all = RAY_SIN_EL[rays].astype(np.float32)
    for el in np.unique(sin_all):
        cols = np.nonzero(sin_all == el)[0]
        result[:, cols] = _march_group(
            rows, fi0, fj0, pz, yaw, rays[cols], s, gap, (bounds, reach), out, max_depth
        )
    return result


def _march_group(
    rows: _Rows,
    fi0: NDArray[np.float32],
    fj0: NDArray[np.float32],
    pz: NDArray[np.float32],
    yaw: NDArray,
    rays: NDArray[np.int64],
    s: NDArray[np.float32],
    gap: NDArray[np.float32],
    bounds: tuple[NDArray[np.float32], NDArray[np.float64]],
    out: NDArray[np.bool_],
    max_depth: float,
) -> NDArray[np.float32]:
    """:func:`_march` for rays of one elevation: (B, R) depths."""
    b, nr, ns = len(pz), len(rays), len(s)
    sin_el = np.float32(RAY_SIN_EL[rays[0]])
    cos_el = np.float32(RAY_COS_EL[rays[0]])
    level = bool(sin_el > -1e-6)
    if level:
        scale = np.ones(b, np.float32)
    else:
        reach_r = np.maximum(pz, 0.0) / -np.minimum(sin_el, np.float32(-1e-6))
        scale = np.minimum(np.float32(1.0), (reach_r + 1.0) / np.float32(max_depth))
        scale = scale.astype(np.float32)
    lvl_all = np.ceil(np.log2(np.maximum(gap[None, :] * scale[:, None], 1.0))).astype(np.int32)
    lvl_all = np.minimum(lvl_all, rows.mip_levels - 1)
    # Each sample's bound: the tier reaching past its cell and pyramid block (+0.5 for
    # float32 rounding of the index), made non-decreasing along the ray (see
    # march_first_hits).
    bnd, reach = bounds
    ray_yaw = (yaw[:, None] + RAY_AZ[rays][None, :]).astype(np.float32)
    step = cos_el * rows.inv * scale  # (B,)
    cx = np.cos(ray_yaw) * step[:, None]
    cy = np.sin(ray_yaw) * step[:, None]
    first = np.empty((b, nr), np.int64)
    h_first = np.empty((b, nr), np.float32)
    from nkbench.world.kernels import march_first_hits  # noqa: PLC0415 (numba: lazy)

    march_first_hits(
        pz,
        scale,
        sin_el,
        s,
        lvl_all,
        np.float32(rows.inv_stack),
        bnd,
        reach,
        cx,
        cy,
        fi0,
        fj0,
        out,
        (rows.nx - 1).astype(np.int32),
        (rows.ny - 1).astype(np.int32),
        rows.mip_nx,
        rows.mip_off,
        rows.mip_flat,
        rows.mip_levels,
        first,
        h_first,
    )
    any_hit = first < ns
    first = np.where(any_hit, first, 0)
    # The surface lies between the last free sample and the first hit: report the midpoint.
    s_mid = np.concatenate([s[:1], (s[1:] + s[:-1]) / 2]).astype(np.float32)
    d = s_mid[first] * scale[:, None]
    if not level:
        # Descending onto a flat top (ground, roof): the crossing of that plane is exact.
        t_top = (pz[:, None] - h_first) / -sin_el
        sc = scale[:, None]
        s_prev = np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0) * sc
        on_top = (t_top >= s_prev) & (t_top <= s[first] * sc)
        d = np.where(on_top, t_top, d)
    return np.where(any_hit, d, np.float32(max_depth))


def _line_of_sight(
    rows: _Rows, b: NDArray[np.int64], p: NDArray, q: NDArray, keep_out: NDArray, n: int
) -> NDArray[np.bool_]:
    """Clear line of sight from p to q (P, 3), ignoring the last ``keep_out`` metres."""
    if len(b) == 0:
        return np.zeros(0, bool)
    p = p.astype(np.float32)
    dq = q.astype(np.float32) - p
    d = np.sqrt((dq * dq).sum(axis=1))
    fmax = np.clip(1.0 - keep_out / np.maximum(d, 1e-6), 0.0, 1.0).astype(np.float32)
    fk = (np.arange(n, dtype=np.float32) + 0.5) / n
    clear = np.empty(len(b), bool)
    from nkbench.world.kernels import line_of_sight_clear  # noqa: PLC0415 (numba: lazy)

    line_of_sight_clear(p, dq, fmax, fk, b, *rows.grid_args(), clear)
    return clear


def _assign_view(rel: NDArray, yaw: NDArray) -> tuple[NDArray[np.int64], NDArray]:
    """View index (-1 none) and in-view bearing (rad) of relative vectors (..., 3).

    The four horizontal cones split the azimuth into quadrants (|elevation| <= 45 deg); the
    down cone holds everything more than 45 deg below the horizon; above 45 deg is unseen.
    In the down view the bearing is the lateral angle from nadir (positive to the left).
    """
    dxy = np.hypot(rel[..., 0], rel[..., 1])
    elev = np.arctan2(rel[..., 2], dxy)
    bearing = _wrap(np.arctan2(rel[..., 1], rel[..., 0]) - yaw)
    ab = np.abs(bearing)
    hv = np.where(ab <= HALF_FOV, 0, np.where(ab > 3 * HALF_FOV, 1, np.where(bearing > 0, 2, 3)))
    inview = _wrap(bearing - VIEW_AZIMUTH[hv])
    lateral = -np.sin(yaw) * rel[..., 0] + np.cos(yaw) * rel[..., 1]
    down_b = np.arctan2(lateral, np.maximum(-rel[..., 2], 1e-6))
    view = np.where(elev <= -HALF_FOV, 4, np.where(elev <= HALF_FOV, hv, -1))
    return view.astype(np.int64), np.where(view == 4, down_b, inview)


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
    cuts = row_parts(b, workers)
    if len(cuts) > 1:
        ids = np.asarray(scene_ids).reshape(b)
        yw = np.asarray(yaws, dtype=np.float64).reshape(b)
        ky = np.asarray(noise_keys, dtype=np.int64).reshape(b)
        tg = None if targets is None else np.asarray(targets, dtype=np.float64).reshape(b, 3)
        parts = [
            thread_pool(len(cuts)).submit(
                _render,
                scenes,
                ids[lo:hi],
                pos[lo:hi],
                yw[lo:hi],
                ky[lo:hi],
                None if tg is None else tg[lo:hi],
                config,
            )
            for lo, hi in cuts
        ]
        outs = [p.result() for p in parts]
        return RenderOutput(
            *(
                np.concatenate([getattr(o, f) for o in outs])
                for f in (
                    "features",
                    "min_depth",
                    "target_visible",
                    "target_distance",
                    "glitched",
                    "outlier",
                )
            )
        )
    if b == 0:
        nv = len(VIEW_NAMES)
        return RenderOutput(
            np.zeros((0, nv, FEATURE_DIM), np.float32),
            np.zeros((0, nv), np.float32),
            np.zeros((0, nv), bool),
            np.zeros(0),
            np.zeros((0, nv), bool),
            np.zeros(0, bool),
        )
    return _render(scenes, scene_ids, pos, yaws, noise_keys, targets, config)


def _render(
    scenes: SceneSet,
    scene_ids: ArrayLike,
    positions: ArrayLike,
    yaws: ArrayLike,
    noise_keys: ArrayLike,
    targets: ArrayLike | None,
    config: RenderConfig | None,
) -> RenderOutput:
    # The compiled loops import numba (half a second): on first use, not with the package.
    from nkbench.world.kernels import (  # noqa: PLC0415
        frame_uniforms,
        near_objects,
        visible_object_channels,
    )

    cfg = config or RenderConfig()
    st = scenes.stack
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    b = len(pos)
    yaw = np.asarray(yaws, dtype=np.float64).reshape(b)
    si = st.index_of(np.asarray(scene_ids).reshape(b))
    keys = np.asarray(noise_keys, dtype=np.int64).reshape(b)
    nv, dd = len(VIEW_NAMES), FEATURE_DIM
    rows = _Rows(st, si)
    feats = np.zeros((b, nv, dd), dtype=np.float32)

    # -- depth: geometric ray march over the height grid (level rays need more samples)
    depth = np.empty((b, len(RAY_AZ)), np.float32)
    for rays, n in ((_LEVEL_RAYS, cfg.depth_samples), (_DOWN_RAYS, max(4, cfg.depth_samples // 2))):
        s = (0.5 * (cfg.max_depth_m / 0.5) ** (np.arange(n) / (n - 1))).astype(np.float32)
        depth[:, rays] = _march(rows, pos, yaw, rays, s, cfg.max_depth_m)
    # Nadir: in a 2.5-D world the first hit straight down is the cell under the camera.
    under = rows.heights(
        np.arange(b), pos[:, 0:1].astype(np.float32), pos[:, 1:2].astype(np.float32)
    )[:, 0]
    depth[:, _NADIR] = np.maximum(pos[:, 2] - under, 0.0)
    # Exact depth to the ground plane for rays that point down.
    with np.errstate(divide="ignore"):
        ground = np.where(RAY_SIN_EL < 0, pos[:, 2:3] / -np.minimum(RAY_SIN_EL, -1e-9), np.inf)
    depth = np.minimum(depth, ground).astype(np.float32)
    depth = np.clip(depth, 0.0, cfg.max_depth_m).reshape(b, nv, N_RAYS)
    # The minimum over each view's rays as pairwise minima (a reduction along a short last
    # axis costs numpy far more per element; the minimum is exact either way).
    min_depth = depth[:, :, 0]
    for k in range(1, N_RAYS):
        min_depth = np.minimum(min_depth, depth[:, :, k])
    feats[:, :, _OFF["depth"]] = depth / cfg.max_depth_m

    # -- objects near each row (bucketed candidates)
    bi = np.floor((pos[:, 0] - st.origin[si, 0]) / st.bucket_m).astype(np.int64)
    bj = np.floor((pos[:, 1] - st.origin[si, 1]) / st.bucket_m).astype(np.int64)
    # Range test on the buckets' coordinate tables (NaN marks empty slots), then gather the
    # objects in range only.
    bx, by = st.bucket_xy()
    near_args = (
        pos[:, 0].copy(),
        pos[:, 1].copy(),
        bi,
        bj,
        st.gx[si],
        st.gy[si],
        st.bucket_offset[si],
        bx,
        by,
        st.buckets,
        float(cfg.semantic_range_m**2),
    )
    cb, oi = np.empty(16 * b, np.int64), np.empty(16 * b, np.int64)
    n_near = near_objects(*near_args, cb, oi)
    if n_near > len(cb):
        cb, oi = np.empty(n_near, np.int64), np.empty(n_near, np.int64)
        near_objects(*near_args, cb, oi)
    cb, oi = cb[:n_near], oi[:n_near]
    osi = si[cb]
    centre = st.obj_pos[osi, oi]
    top = centre.copy()
    top[:, 2] += st.obj_height[osi, oi] / 2.0
    rel = top - pos[cb]
    d3 = np.linalg.norm(rel, axis=1)
    view, inview = _assign_view(rel, yaw[cb])
    ng = b * nv
    wsum = np.zeros(ng)
    sem = np.zeros((ng, EMBED_DIM))
    col = np.zeros((ng, 3))
    best = np.full(ng, -1, np.int64)
    visible_object_channels(
        cb,
        oi,
        osi,
        top,
        d3,
        view,
        pos,
        st.obj_radius,
        st.res,
        st.obj_emb,
        st.obj_rgb,
        float(cfg.semantic_range_m),
        nv,
        (np.arange(cfg.los_samples, dtype=np.float32) + 0.5) / cfg.los_samples,
        *rows.grid_args(),
        wsum,
        sem,
        col,
        best,
    )
    col = col / np.maximum(wsum, 1e-9)[:, None]
    objc = np.zeros((ng, 3))
    objc[:, 2] = 1.0
    # The most salient object of each (row, view): its bearing and range.
    has_obj = np.nonzero(best >= 0)[0]
    first = best[has_obj]
    objc[has_obj, 1] = inview[first] / HALF_FOV
    objc[has_obj, 2] = d3[first] / cfg.semantic_range_m
    objc[:, 0] = np.tanh(wsum)
    feats[:, :, _OFF["semantic"]] = sem.reshape(b, nv, -1)
    feats[:, :, _OFF["colour"]] = col.reshape(b, nv, 3)
    feats[:, :, _OFF["object"]] = objc.reshape(b, nv, 3)

    # -- place evidence: landmark fixes and ground texture (from a displaced pose in
    # outlier frames)
    outlier = np.zeros(b, bool)
    ppos, pyaw = pos, yaw
    if cfg.outlier_rate > 0:
        u = uniform01(counter_hash(keys[:, None], nv + 1, np.arange(3)[None, :]))  # (B, 3)
        outlier = u[:, 0] < cfg.outlier_rate
        if outlier.any():
            lo, hi = cfg.outlier_offset_m
            r = lo + (hi - lo) * u[:, 1]
            a = 2 * np.pi * u[:, 2]
            ppos = pos.copy()
            ppos[outlier, 0] += r[outlier] * np.cos(a[outlier])
            ppos[outlier, 1] += r[outlier] * np.sin(a[outlier])
    _place_evidence(feats, rows, st, si, ppos, pyaw, cfg)

    # -- targets
    tvis = np.zeros((b, nv), bool)
    tdist = np.full(b, np.nan)
    if targets is not None:
        tg = np.asarray(targets, dtype=np.float64).reshape(b, 3)
        trel = tg - pos
        tdist = np.linalg.norm(trel, axis=1)
        tv, _ = _assign_view(trel, yaw)
        cand_t = np.nonzero((tv >= 0) & (tdist <= cfg.target_range_m))[0]
        clear = _line_of_sight(
            rows, cand_t, pos[cand_t], tg[cand_t], np.full(len(cand_t), 6.0), cfg.los_samples
        )
        tvis[cand_t[clear], tv[cand_t[clear]]] = True

    # -- noise and glitches (counter-based: identical for the same key)
    u1 = np.empty((b,) + _CTR.shape, np.float32)
    u2 = np.empty_like(u1)
    frame_uniforms(keys.view(np.uint64), _CTR, u1, u2)
    g = box_muller_pair(u1, u2).reshape(b, nv, 2 * _HALF_D)[:, :, :dd]
    scale = np.full(dd, cfg.noise_std, np.float32)
    noisy = feats + g * scale
    dsl = _OFF["depth"]
    noisy[:, :, dsl] += g[:, :, dsl] * (cfg.depth_noise_rel * feats[:, :, dsl])
    glitched = np.zeros((b, nv), bool)
    if cfg.glitch_rate > 0:
        ug = uniform01(counter_hash(keys[:, None], np.arange(nv)[None, :], dd))
        glitched = ug < cfg.glitch_rate
        gb, gv = np.nonzero(glitched)
        if len(gb):
            vals = uniform01(counter_hash(keys[gb][:, None], gv[:, None], dd + 1 + np.arange(dd)))
            noisy[gb, gv] = (vals * 2.0 - 1.0).astype(np.float32)
    return RenderOutput(
        features=noisy.astype(np.float32, copy=False),
        min_depth=min_depth.astype(np.float32),
        target_visible=tvis,
        target_distance=tdist,
        glitched=glitched,
        outlier=outlier,
    )


def _place_evidence(
    feats: NDArray[np.float32],
    rows: _Rows,
    st: SceneStack,
    si: NDArray[np.int64],
    pos: NDArray[np.float64],
    yaw: NDArray[np.float64],
    cfg: RenderConfig,
) -> None:
    """Fill the landmark, landmark_geom and place channels of ``feats`` for poses ``pos``.

    Landmarks are tall structures seen within ``landmark_range_m`` (horizontal), hidden when
    the height grid blocks the line of sight to 60% of their height (``landmark_occlusion``).
    """
    nv = len(VIEW_NAMES)
    lrel = st.lm_pos[si] - pos[:, None, :]  # (B, L, 3) landmark base centre
    lrel[..., 2] = 0.0  # tall structures: seen at the horizon whatever the altitude
    ldxy = np.hypot(lrel[..., 0], lrel[..., 1])
    lv, lin = _assign_view(lrel, yaw[:, None])
    # Directly above a landmark it fills the down view instead.
    lv = np.where(ldxy <= st.lm_radius[si], 4, lv)
    lin = np.where(lv == 4, 0.0, lin)
    lok = st.lm_valid[si] & (ldxy <= cfg.landmark_range_m) & (lv >= 0)
    if cfg.landmark_occlusion:
        ob, ol = np.nonzero(lok & (lv != 4))
        if len(ob):
            top = st.lm_pos[si[ob], ol].copy()
            top[:, 2] += 0.6 * st.lm_height[si[ob], ol]
            keep = st.lm_radius[si[ob], ol] + 2.0 * st.res[si[ob]]
            clear = _line_of_sight(rows, ob, pos[ob], top, keep, cfg.los_samples)
            lok[ob[~clear], ol[~clear]] = False
    onehot = (lv[..., None] == np.arange(nv)) & lok[..., None]  # (B, L, V)
    ld = np.where(onehot, ldxy[..., None], np.inf)  # (B, L, V)
    near = np.argmin(ld, axis=1)  # (B, V)
    has = np.isfinite(np.take_along_axis(ld, near[:, None, :], axis=1)[:, 0, :])
    # The nearest landmark of each view: its identity code, bearing and range form a fix
    # that pins the position down once the landmark is known (re-localisation).
    code = np.take_along_axis(st.lm_emb[si], near[:, :, None], axis=1)  # (B, V, E)
    feats[:, :, _OFF["landmark"]] = np.where(has[..., None], code, 0.0)
    nb = np.take_along_axis(lin[..., None].repeat(nv, -1), near[:, None, :], 1)[:, 0, :]
    nr = np.take_along_axis(ldxy[..., None].repeat(nv, -1), near[:, None, :], 1)[:, 0, :]
    lg = np.stack(
        [np.where(has, nb / HALF_FOV, 0.0), np.where(has, nr / cfg.landmark_range_m, 1.0)], axis=-1
    )
    feats[:, :, _OFF["landmark_geom"]] = np.clip(lg, -1.0, 1.0)

    # -- place: the scene's ground-texture field where each view looks
    look = np.concatenate([yaw[:, None] + VIEW_AZIMUTH[None, :], yaw[:, None]], axis=1)
    dist = np.r_[[cfg.place_lookahead_m] * 4, 0.0]
    gx_ = pos[:, 0:1] + np.cos(look) * dist
    gy_ = pos[:, 1:2] + np.sin(look) * dist
    fr, ph = st.tex_freq[si], st.tex_phase[si]  # (B, F, 2), (B, F)
    arg = 2 * np.pi * (gx_[:, :, None] * fr[:, None, :, 0] + gy_[:, :, None] * fr[:, None, :, 1])
    wave = np.sin(arg + ph[:, None, :])  # (B, V, F)
    half = max(1, wave.shape[2] // 2)
    second = wave[..., half:].mean(-1) if wave.shape[2] > 1 else np.zeros_like(wave[..., 0])
    feats[:, :, _OFF["place"]] = np.stack([wave[..., :half].mean(-1), second], axis=-1)
