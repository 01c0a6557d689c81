"""The scene model: a 2.5-D height grid plus placed objects and landmarks (data_specs/scenes.json).

A scene is everything a closed-loop sim needs to collide with and render a map without the
generator: ``height`` holds the obstacle-top height above the ground plane z = 0 of every
cell (terrain, buildings, trees, objects). Because the world is 2.5-D, a point is inside
geometry exactly when ``z <= height_at(x, y)`` (or below the ground plane); a free cell is
free all the way up.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import ArrayLike, NDArray

from nkbench.errors import DatasetError

SCENE_FORMAT = "scenes/<scene_id>/{scene.json,height.npy,objects.parquet}"
SIZES = ("small", "medium", "large")


@dataclass
class Scene:
    """One map: height grid, objects and landmarks.

    Attributes:
        scene_id: Key of the scene in ``scenes/`` and in the episodes table.
        style: Generator style (city, park, suburb, industrial, open_terrain, ...).
        origin: (2,) world x, y of the grid's lower-left corner, metres ENU.
        resolution_m: Cell size in metres; cell (j, i) covers
            x in [x0 + i*res, x0 + (i+1)*res) and y likewise with j.
        height: (ny, nx) float32 obstacle-top height above z = 0 (0 = open ground).
        obj_position: (M, 3) object centres, world ENU.
        obj_radius: (M,) horizontal extent in metres.
        obj_height: (M,) object height in metres (from its ground to its top).
        obj_category, obj_color, obj_size, obj_kind: (M,) attribute strings.
        landmarks: list of ``{name, category, color, position: [x, y, z], radius_m,
            height_m}``; tall, distinctive structures visible from far away.
        texture: ground-appearance field parameters ``{freq: [[fx, fy], ...], phase: [...]}``
            (cycles per metre, radians) that the renderer samples as place channels.
        seed: Generator seed (provenance only).
    """

    scene_id: str
    style: str
    origin: NDArray[np.float64]
    resolution_m: float
    height: NDArray[np.float32]
    obj_position: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    obj_radius: NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    obj_height: NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    obj_category: list[str] = field(default_factory=list)
    obj_color: list[str] = field(default_factory=list)
    obj_size: list[str] = field(default_factory=list)
    obj_kind: list[str] = field(default_factory=list)
    landmarks: list[dict[str, Any]] = field(default_factory=list)
    texture: dict[str, Any] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(2)
        self.resolution_m = float(self.resolution_m)
        self.height = np.ascontiguousarray(self.height, dtype=np.float32)
        if self.height.ndim != 2:
            raise DatasetError(f"scene {self.scene_id!r}: height grid must be 2-D")
        self.obj_position = np.asarray(self.obj_position, dtype=np.float64).reshape(-1, 3)
        self.obj_radius = np.asarray(self.obj_radius, dtype=np.float32).reshape(-1)
        self.obj_height = np.asarray(self.obj_height, dtype=np.float32).reshape(-1)
        m = len(self.obj_position)
        for name in (
            "obj_radius",
            "obj_height",
            "obj_category",
            "obj_color",
            "obj_size",
            "obj_kind",
        ):
            if len(getattr(self, name)) != m:
                raise DatasetError(f"scene {self.scene_id!r}: {name} has the wrong length")

    # -- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the height grid."""
        return self.height.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the grid in world metres."""
        ny, nx = self.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + nx * self.resolution_m, y0 + ny * self.resolution_m)

    @property
    def n_objects(self) -> int:
        return len(self.obj_position)

    def cell_of(
        self, xy: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """(j, i, inside) grid indices of world points (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        ny, nx = self.shape
        i = np.floor((xy[..., 0] - self.origin[0]) / self.resolution_m).astype(np.int64)
        j = np.floor((xy[..., 1] - self.origin[1]) / self.resolution_m).astype(np.int64)
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        return np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1), inside

    def height_at(self, xy: ArrayLike) -> NDArray[np.float32]:
        """Obstacle-top height at world points (..., 2); 0 outside the map."""
        j, i, inside = self.cell_of(xy)
        return np.where(inside, self.height[j, i], np.float32(0.0))

    def collides(self, points: ArrayLike) -> NDArray[np.bool_]:
        """True where points (..., 3) are inside geometry or at/below the ground plane."""
        p = np.asarray(points, dtype=np.float64)
        return (p[..., 2] <= self.height_at(p[..., :2])) | (p[..., 2] <= 0.0)

    def segment_hits(
        self, p0: ArrayLike, p1: ArrayLike, step_m: float | None = None
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """First contact of straight segments p0 -> p1 (B, 3) with the geometry.

        Samples every ``step_m`` (default half a cell) so a one-cell wall cannot be jumped.

        Returns:
            ``hit`` (B,) and ``frac`` (B,): the fraction along the segment of the first
            colliding sample (0 if p0 itself collides), 1.0 where nothing is hit.
        """
        return segment_hits(self.collides, p0, p1, step_m or self.resolution_m / 2.0)

    def object_table(self) -> pa.Table:
        """The objects as the objects.parquet table."""
        m = self.n_objects
        pos = pa.FixedSizeListArray.from_arrays(
            pa.array(self.obj_position.reshape(-1), pa.float64()), 3
        )
        return pa.table(
            {
                "object_id": pa.array(np.arange(m, dtype=np.int32)),
                "category": pa.array(self.obj_category, pa.string()),
                "color": pa.array(self.obj_color, pa.string()),
                "size": pa.array(self.obj_size, pa.string()),
                "kind": pa.array(self.obj_kind, pa.string()),
                "position": pos,
                "radius_m": pa.array(self.obj_radius, pa.float32()),
                "height_m": pa.array(self.obj_height, pa.float32()),
            }
        )

    def object_description(self, index: int) -> str:
        """'<size> <color> <category>' of one object."""
        return f"{self.obj_size[index]} {self.obj_color[index]} {self.obj_category[index]}"


def segment_hits(
    collides, p0: ArrayLike, p1: ArrayLike, step_m: float
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Shared sampler behind :meth:`Scene.segment_hits` (``collides``: points -> bool)."""
    p0 = np.asarray(p0, dtype=np.float64).reshape(-1, 3)
    p1 = np.asarray(p1, dtype=np.float64).reshape(-1, 3)
    b = len(p0)
    if b == 0:
        return np.zeros(0, bool), np.ones(0)
    length = np.linalg.norm(p1 - p0, axis=1)
    n = int(np.ceil(float(length.max()) / step_m)) + 1
    n = max(n, 2)
    # Every row uses the same fractions; rows shorter than the longest are oversampled.
    f = np.linspace(0.0, 1.0, n)
    pts = p0[:, None, :] + (p1 - p0)[:, None, :] * f[None, :, None]
    c = collides(pts)
    hit = c.any(axis=1)
    frac = np.where(hit, f[np.argmax(c, axis=1)], 1.0)
    return hit, frac


# -- on-disk layout -------------------------------------------------------------------------


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def save_scene(scene: Scene, directory: str | Path) -> Path:
    """Write ``scene.json``, ``height.npy`` and ``objects.parquet`` into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    ny, nx = scene.shape
    meta = {
        "scene_id": scene.scene_id,
        "style": scene.style,
        "origin": [float(v) for v in scene.origin],
        "resolution_m": scene.resolution_m,
        "size": [int(nx), int(ny)],
        "ground_z": 0.0,
        "landmarks": scene.landmarks,
        "texture": scene.texture,
        "seed": int(scene.seed),
    }
    _atomic_write_bytes(d / "scene.json", (json.dumps(meta, indent=1) + "\n").encode())
    tmp = d / f".height.npy.tmp-{os.getpid()}.npy"
    np.save(tmp, scene.height, allow_pickle=False)
    os.replace(tmp, d / "height.npy")
    tmp = d / f".objects.parquet.tmp-{os.getpid()}"
    # No statistics/timestamps that vary between runs: the bytes are part of the fingerprint.
    pq.write_table(scene.object_table(), tmp, compression="zstd")
    os.replace(tmp, d / "objects.parquet")
    return d


def load_scene(directory: str | Path) -> Scene:
    """Read a scene written by :func:`save_scene` (numpy and pyarrow only)."""
    d = Path(directory)
    try:
        meta = json.loads((d / "scene.json").read_text())
        height = np.load(d / "height.npy", allow_pickle=False)
        objs = pq.read_table(d / "objects.parquet")
    except (OSError, ValueError, pa.ArrowInvalid) as e:
        raise DatasetError(f"{d}: unreadable scene ({e})") from None
    try:
        pos = objs.column("position").combine_chunks().flatten().to_numpy(zero_copy_only=False)
        return Scene(
            scene_id=str(meta["scene_id"]),
            style=str(meta.get("style", "")),
            origin=np.asarray(meta["origin"], dtype=np.float64),
            resolution_m=float(meta["resolution_m"]),
            height=height,
            obj_position=pos.reshape(-1, 3),
            obj_radius=objs.column("radius_m").to_numpy(),
            obj_height=objs.column("height_m").to_numpy(),
            obj_category=objs.column("category").to_pylist(),
            obj_color=objs.column("color").to_pylist(),
            obj_size=objs.column("size").to_pylist(),
            obj_kind=objs.column("kind").to_pylist(),
            landmarks=list(meta.get("landmarks", [])),
            texture=dict(meta.get("texture", {})),
            seed=int(meta.get("seed", 0)),
        )
    except KeyError as e:
        raise DatasetError(f"{d}: scene file lacks {e}") from None


# -- many scenes ----------------------------------------------------------------------------


class SceneSet(Mapping[str, Scene]):
    """Scenes by id, with a lazily built :class:`SceneStack` for batched queries."""

    def __init__(self, scenes: Mapping[str, Scene] | list[Scene] | None = None) -> None:
        if scenes is None:
            scenes = {}
        if not isinstance(scenes, Mapping):
            scenes = {s.scene_id: s for s in scenes}
        self._scenes: dict[str, Scene] = dict(scenes)
        self._stack: SceneStack | None = None

    @classmethod
    def from_dataset(cls, dataset: Any, ids: list[str] | None = None) -> SceneSet:
        """Load the scenes of a :class:`nkbench.dataset.Dataset` (all, or ``ids``)."""
        info = dataset.info.get("scenes") or {}
        wanted = list(info.get("ids", [])) if ids is None else list(ids)
        if not wanted:
            raise DatasetError(f"{dataset.root}: the dataset has no scenes/")
        return cls({sid: load_scene(dataset.scene_dir(sid)) for sid in wanted})

    @classmethod
    def from_dir(cls, scenes_dir: str | Path) -> SceneSet:
        """Load every scene under a ``scenes/`` directory."""
        root = Path(scenes_dir)
        return cls([load_scene(p) for p in sorted(root.iterdir()) if (p / "scene.json").is_file()])

    def __getitem__(self, key: str) -> Scene:
        try:
            return self._scenes[key]
        except KeyError:
            raise DatasetError(
                f"unknown scene {key!r}; known: {', '.join(sorted(self._scenes))}"
            ) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._scenes)

    def __len__(self) -> int:
        return len(self._scenes)

    def add(self, scene: Scene) -> None:
        """Add or replace a scene (drops the cached stack)."""
        self._scenes[scene.scene_id] = scene
        self._stack = None

    @property
    def stack(self) -> SceneStack:
        """All scenes packed for vectorised queries across scenes (built once)."""
        if self._stack is None:
            self._stack = SceneStack(list(self._scenes.values()))
        return self._stack

    def index_of(self, scene_ids: ArrayLike) -> NDArray[np.int64]:
        """Row index into :attr:`stack` of each scene id (B,)."""
        return self.stack.index_of(scene_ids)


class SceneStack:
    """Scenes packed into flat arrays so one call can query rows of many scenes.

    Height grids are padded with a border of zeros at least ``border_m`` wide (the renderer's
    ray length) and concatenated; a point's cell index is clipped into the padded grid, so
    anything outside a map reads 0, and rays cast from inside a map need no clipping.
    Objects and landmarks are padded per scene; objects are also bucketed on a coarse grid
    (``bucket_m``) so the renderer only looks at nearby candidates.
    """

    def __init__(
        self, scenes: list[Scene], bucket_m: float = 100.0, border_m: float = 104.0
    ) -> None:
        if not scenes:
            raise DatasetError("no scenes to stack")
        self.scenes = scenes
        self.ids = [s.scene_id for s in scenes]
        self._index = {sid: k for k, sid in enumerate(self.ids)}
        n = len(scenes)
        self.origin = np.array([s.origin for s in scenes], dtype=np.float64)
        self.res = np.array([s.resolution_m for s in scenes], dtype=np.float64)
        # One border width (in cells) for all scenes keeps the index arithmetic uniform.
        self.pad = int(np.ceil(border_m / float(self.res.min()))) + 1
        pad = self.pad
        self.nx = np.array([s.shape[1] + 2 * pad for s in scenes], dtype=np.int64)
        self.ny = np.array([s.shape[0] + 2 * pad for s in scenes], dtype=np.int64)
        sizes = self.nx * self.ny
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        flat = np.zeros(int(sizes.sum()), dtype=np.float32)
        for k, s in enumerate(scenes):
            g = np.zeros((self.ny[k], self.nx[k]), dtype=np.float32)
            g[pad:-pad, pad:-pad] = s.height
            flat[self.offset[k] : self.offset[k] + sizes[k]] = g.reshape(-1)
        self.flat_height = flat
        self.max_height = np.array([float(s.height.max(initial=0.0)) for s in scenes])
        mip = self._build_mip(scenes, levels=6)
        # All levels in one flat array: level l of scene k starts at mip_off[k, l].
        base = np.concatenate([[0], np.cumsum([len(m[0]) for m in mip])[:-1]])
        self.mip_flat = np.concatenate([m[0] for m in mip])
        self.mip_off = np.stack([m[1] + base[lv] for lv, m in enumerate(mip)], axis=1)
        self.mip_nx = np.stack([m[2] for m in mip], axis=1)
        self.mip_levels = len(mip)

        # Objects, padded (S, Mmax); radius 0 marks padding.
        from nkbench.world.embedding import category_embedding, color_rgb  # noqa: PLC0415

        m = max(1, max(s.n_objects for s in scenes))
        self.obj_pos = np.zeros((n, m, 3))
        self.obj_radius = np.zeros((n, m), np.float32)
        self.obj_height = np.zeros((n, m), np.float32)
        self.obj_valid = np.zeros((n, m), bool)
        dim = category_embedding("x").shape[0]
        self.obj_emb = np.zeros((n, m, dim), np.float32)
        self.obj_rgb = np.zeros((n, m, 3), np.float32)
        for k, s in enumerate(scenes):
            c = s.n_objects
            self.obj_pos[k, :c] = s.obj_position
            self.obj_radius[k, :c] = s.obj_radius
            self.obj_height[k, :c] = s.obj_height
            self.obj_valid[k, :c] = True
            if c:
                self.obj_emb[k, :c] = np.stack([category_embedding(x) for x in s.obj_category])
                self.obj_rgb[k, :c] = np.stack([color_rgb(x) for x in s.obj_color])

        # Buckets: (S, GY, GX, cap) object indices, -1 padding.
        self.bucket_m = float(bucket_m)
        gx = [int(np.ceil(s.shape[1] * s.resolution_m / bucket_m)) + 1 for s in scenes]
        gy = [int(np.ceil(s.shape[0] * s.resolution_m / bucket_m)) + 1 for s in scenes]
        self.gx = np.array(gx, dtype=np.int64)
        self.gy = np.array(gy, dtype=np.int64)
        keys = []
        for k, s in enumerate(scenes):
            bi = np.floor((s.obj_position[:, 0] - s.origin[0]) / bucket_m).astype(np.int64)
            bj = np.floor((s.obj_position[:, 1] - s.origin[1]) / bucket_m).astype(np.int64)
            keys.append(np.clip(bj, 0, gy[k] - 1) * gx[k] + np.clip(bi, 0, gx[k] - 1))
        cap = 1
        for kk in keys:
            if len(kk):
                cap = max(cap, int(np.bincount(kk).max()))
        self.bucket_cap = cap
        self.bucket_offset = np.concatenate([[0], np.cumsum(self.gx * self.gy)[:-1]])
        self.buckets = np.full((int((self.gx * self.gy).sum()), cap), -1, dtype=np.int64)
        for k, kk in enumerate(keys):
            order = np.argsort(kk, kind="stable")
            sk = kk[order]
            rank = np.arange(len(sk)) - np.searchsorted(sk, sk, side="left")
            self.buckets[self.bucket_offset[k] + sk, rank] = order

        # Landmarks, padded (S, Lmax).
        lm = max(1, max(len(s.landmarks) for s in scenes))
        self.lm_pos = np.zeros((n, lm, 3))
        self.lm_height = np.zeros((n, lm), np.float32)
        self.lm_radius = np.zeros((n, lm), np.float32)
        self.lm_valid = np.zeros((n, lm), bool)
        self.lm_emb = np.zeros((n, lm, dim), np.float32)
        for k, s in enumerate(scenes):
            for q, lmk in enumerate(s.landmarks):
                self.lm_pos[k, q] = lmk["position"]
                self.lm_height[k, q] = lmk["height_m"]
                self.lm_radius[k, q] = lmk["radius_m"]
                self.lm_valid[k, q] = True
                self.lm_emb[k, q] = category_embedding(f"{lmk['color']} {lmk['category']}")

        # Ground texture: (S, F, 2) frequencies in cycles/m and (S, F) phases.
        nf = max(1, max(len(s.texture.get("phase", [])) for s in scenes))
        self.tex_freq = np.zeros((n, nf, 2))
        self.tex_phase = np.zeros((n, nf))
        for k, s in enumerate(scenes):
            ph = np.asarray(s.texture.get("phase", []), dtype=np.float64)
            if len(ph):
                self.tex_freq[k, : len(ph)] = np.asarray(s.texture["freq"], dtype=np.float64)
                self.tex_phase[k, : len(ph)] = ph

    def bucket_xy(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """x and y (total buckets, cap) of the objects in :attr:`buckets` (NaN: empty slot)."""
        cache = self.__dict__.get("_bucket_xy")
        if cache is None:
            # Built whole, then published in one assignment: render threads may race here.
            scene = np.repeat(np.arange(len(self.scenes)), self.gx * self.gy)[:, None]
            obj = np.maximum(self.buckets, 0)
            empty = self.buckets < 0
            cache = tuple(np.where(empty, np.nan, self.obj_pos[scene, obj, a]) for a in (0, 1))
            self.__dict__["_bucket_xy"] = cache
        return cache[0], cache[1]

    def window_max(self, level: int, radius: int) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Pyramid ``level`` max-filtered over (2 radius + 1)^2 windows of its cells (cached).

        Returns ``(flat, offset (S,))``, laid out like that level (width ``mip_nx[:, level]``):
        cell ``(i, j)`` bounds every padded-grid cell whose level cell is within ``radius``
        of ``(i, j)`` in both axes. The renderer uses it to skip samples that cannot hit.
        """
        key = (int(level), int(radius))
        cache = self.__dict__.setdefault("_window_max", {})
        if key in cache:
            return cache[key]
        lv, r = key
        flats, offs, o = [], [], 0
        for k in range(len(self.scenes)):
            nx = int(self.mip_nx[k, lv])
            nxt = self.mip_off[k + 1, lv] if k + 1 < len(self.scenes) else None
            if nxt is None:
                nxt = self.mip_off[0, lv + 1] if lv + 1 < self.mip_levels else len(self.mip_flat)
            g = self.mip_flat[self.mip_off[k, lv] : nxt].reshape(-1, nx)
            e = np.zeros((g.shape[0] + 2 * r, g.shape[1] + 2 * r), np.float32)
            e[r : e.shape[0] - r, r : e.shape[1] - r] = g
            # Separable sliding max over (2r + 1) x (2r + 1) windows.
            rowmax = e[:, : g.shape[1]].copy()
            for d in range(1, 2 * r + 1):
                np.maximum(rowmax, e[:, d : d + g.shape[1]], out=rowmax)
            win = rowmax[: g.shape[0]].copy()
            for d in range(1, 2 * r + 1):
                np.maximum(win, rowmax[d : d + g.shape[0]], out=win)
            flats.append(win.reshape(-1))
            offs.append(o)
            o += win.size
        out = (np.concatenate(flats).astype(np.float32), np.array(offs, dtype=np.int64))
        cache[key] = out
        return out

    def _build_mip(
        self, scenes: list[Scene], levels: int
    ) -> list[tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.int64]]]:
        """Max-pooled copies of the padded grids: level l has cells 2**l times larger.

        Returns per level ``(flat, offset (S,), nx (S,))``; level 0 is :attr:`flat_height`.
        A ray sample looked up at level l stands for every cell of its 2**l x 2**l block, so
        coarse steps far from the camera cannot jump over thin walls (cone tracing).
        """
        out = [(self.flat_height, self.offset, self.nx)]
        grids = [
            self.flat_height[self.offset[k] : self.offset[k] + self.nx[k] * self.ny[k]].reshape(
                self.ny[k], self.nx[k]
            )
            for k in range(len(scenes))
        ]
        for _ in range(1, levels):
            nxt = []
            for g in grids:
                ny, nx = g.shape
                e = np.zeros((ny + ny % 2, nx + nx % 2), np.float32)
                e[:ny, :nx] = g
                nxt.append(e.reshape(e.shape[0] // 2, 2, e.shape[1] // 2, 2).max(axis=(1, 3)))
            grids = nxt
            nx_l = np.array([g.shape[1] for g in grids], dtype=np.int64)
            sizes = np.array([g.size for g in grids], dtype=np.int64)
            off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            out.append((np.concatenate([g.reshape(-1) for g in grids]), off, nx_l))
        return out

    def index_of(self, scene_ids: ArrayLike) -> NDArray[np.int64]:
        """Stack row of each scene id."""
        ids = np.asarray(scene_ids)
        if ids.dtype.kind in "iu":
            return ids.astype(np.int64)
        uniq, inv = np.unique(ids.astype(str), return_inverse=True)
        try:
            rows = np.array([self._index[str(u)] for u in uniq], dtype=np.int64)
        except KeyError as e:
            raise DatasetError(
                f"unknown scene {e.args[0]!r}; known: {', '.join(self.ids)}"
            ) from None
        return rows[inv.reshape(-1)].reshape(ids.shape)

    def flat_index(
        self, scene_idx: NDArray[np.int64], x: ArrayLike, y: ArrayLike
    ) -> NDArray[np.int64]:
        """Index into :attr:`flat_height` of world points; ``scene_idx`` broadcasts with x, y."""
        si = np.asarray(scene_idx)
        inv = 1.0 / self.res[si]
        i = np.floor((np.asarray(x) - self.origin[si, 0]) * inv).astype(np.int64) + self.pad
        j = np.floor((np.asarray(y) - self.origin[si, 1]) * inv).astype(np.int64) + self.pad
        nx = self.nx[si]
        i = np.clip(i, 0, nx - 1)
        j = np.clip(j, 0, self.ny[si] - 1)
        return self.offset[si] + j * nx + i

    def height_at(self, scene_idx: ArrayLike, xy: ArrayLike) -> NDArray[np.float32]:
        """Height at points (..., 2) of the scenes ``scene_idx`` (broadcast over ...)."""
        xy = np.asarray(xy, dtype=np.float64)
        si = np.broadcast_to(np.asarray(scene_idx, dtype=np.int64), xy.shape[:-1])
        return self.flat_height[self.flat_index(si, xy[..., 0], xy[..., 1])]

    def collides(self, scene_idx: ArrayLike, points: ArrayLike) -> NDArray[np.bool_]:
        """``z <= height`` or ``z <= 0`` for points (..., 3) in scenes ``scene_idx``."""
        p = np.asarray(points, dtype=np.float64)
        return (p[..., 2] <= self.height_at(scene_idx, p[..., :2])) | (p[..., 2] <= 0.0)

    def segment_hits(
        self, scene_idx: ArrayLike, p0: ArrayLike, p1: ArrayLike, step_m: float | None = None
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """Batched :meth:`Scene.segment_hits` for rows of different scenes (B,)."""
        si = np.asarray(scene_idx, dtype=np.int64).reshape(-1)
        step = step_m if step_m is not None else float(self.res[si].min(initial=1.0)) / 2.0
        return segment_hits(lambda pts: self.collides(si[:, None], pts), p0, p1, step)
