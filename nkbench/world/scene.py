"""The scene model: a 2.5-D height grid plus placed objects and landmarks (data_specs/scenes.json).

A scene is everything a closed-loop sim needs to collide with and render a map without the
generator: ``height`` holds the obstacle-top height above the ground plane z = 0 of every
cell (terrain, buildings, trees, objects). Because the world is 2.5-D, a point is inside
geometry exactly when ``z <= height_at(x, y)`` (or below the ground plane); a free cell is
free all the way up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import ArrayLike, NDArray

from nkbench.errors import DatasetError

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
