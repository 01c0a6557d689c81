"""Expert planner: shortest collision-free flights on the height grid at a cruise altitude.

A flight is: take off vertically from open ground to the cruise altitude, fly the shortest
8-connected path on a 4 m planning grid (no corner cutting) around everything taller than the
altitude minus a vertical margin, inflated by a horizontal margin, shortened by string
pulling (any-angle, like theta*), then glide down to an end point a few metres beside and
above the target (or descend vertically there when the glide would come too close to
anything). Distances to the goal come from one vectorised wavefront (Dijkstra by repeated
relaxation) per (target, altitude), which also tells every start cell its path length, so
starts for easy and hard episodes are picked directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nkbench.synth.scenes import SceneBundle

H_MARGIN_M = 4.0  # horizontal clearance kept from every obstacle
V_MARGIN_M = 3.0  # vertical clearance over obstacle tops
COARSE = 2  # planning cells are COARSE x COARSE scene cells
START_Z_M = 1.5  # start height above the ground
_DIRS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _max_filter(a: NDArray, r: int) -> NDArray:
    """Max over a disc of radius r cells (borders extend the edge values)."""
    out = a.copy()
    p = np.pad(a, r, mode="edge")
    n0, n1 = a.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dx * dx + dy * dy <= r * r and (dx or dy):
                np.maximum(out, p[r + dy : r + dy + n0, r + dx : r + dx + n1], out=out)
    return out


def _pool_max(a: NDArray, f: int) -> NDArray:
    n0, n1 = a.shape
    e = np.full((n0 + (-n0) % f, n1 + (-n1) % f), np.inf, dtype=a.dtype)
    e[:n0, :n1] = a
    return e.reshape(e.shape[0] // f, f, e.shape[1] // f, f).max(axis=(1, 3))


@dataclass
class PlanningMaps:
    """Per-scene grids the planner reuses for every episode."""

    res: float  # scene cell size
    inflated: NDArray[np.float32]  # (ny, nx) max height within H_MARGIN_M
    coarse: NDArray[np.float32]  # (cy, cx) max of ``inflated`` per planning cell
    start_ok: NDArray[np.bool_]  # (cy, cx) open, flat ground: a take-off spot
    terrain: NDArray[np.float32]

    @property
    def cell(self) -> float:
        return self.res * COARSE

    @classmethod
    def build(cls, bundle: SceneBundle) -> PlanningMaps:
        s = bundle.scene
        r = int(np.ceil(H_MARGIN_M / s.resolution_m))
        inflated = _max_filter(s.height, r)
        clear = _max_filter(bundle.clearance, r)
        coarse = _pool_max(inflated, COARSE)
        start_ok = _pool_max(clear, COARSE) <= 0.05
        # Keep starts and paths off the map border.
        start_ok[:3, :] = start_ok[-3:, :] = False
        start_ok[:, :3] = start_ok[:, -3:] = False
        return cls(s.resolution_m, inflated, coarse, start_ok, bundle.terrain)

    def to_cell(self, xy: NDArray) -> tuple[int, int]:
        return int(xy[1] // self.cell), int(xy[0] // self.cell)

    def centre(self, j: NDArray | int, i: NDArray | int) -> NDArray:
        return np.stack([(np.asarray(i) + 0.5) * self.cell, (np.asarray(j) + 0.5) * self.cell], -1)

    def inflated_at(self, xy: NDArray) -> NDArray:
        ny, nx = self.inflated.shape
        i = np.clip((xy[..., 0] / self.res).astype(np.int64), 0, nx - 1)
        j = np.clip((xy[..., 1] / self.res).astype(np.int64), 0, ny - 1)
        return self.inflated[j, i]

    def terrain_at(self, xy: NDArray) -> float:
        ny, nx = self.terrain.shape
        i = int(np.clip(xy[0] / self.res, 0, nx - 1))
        j = int(np.clip(xy[1] / self.res, 0, ny - 1))
        return float(self.terrain[j, i])


@dataclass
class DistanceField:
    """Shortest 8-connected distances (m) to a goal cell within a window of the planning grid."""

    maps: PlanningMaps
    z: float
    j0: int
    i0: int
    dist: NDArray[np.float32]  # (h, w), inf where unreachable
    goal: tuple[int, int]  # window cell

    def path_cells(self, j: int, i: int) -> list[tuple[int, int]]:
        """Window cells from (j, i) down the distance gradient to the goal."""
        d = self.dist
        h, w = d.shape
        pad = np.pad(d, 1, constant_values=np.inf)
        cand = np.stack(
            [
                pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
                + np.float32(np.hypot(dy, dx) * self.maps.cell)
                for dy, dx in _DIRS
            ]
        )
        # Forbid corner cutting exactly as the wavefront did.
        free = np.isfinite(pad)
        for k, (dy, dx) in enumerate(_DIRS):
            if dy and dx:
                ok = free[1 + dy : 1 + dy + h, 1 : 1 + w] & free[1 : 1 + h, 1 + dx : 1 + dx + w]
                cand[k][~ok] = np.inf
        nxt = np.argmin(cand, axis=0).ravel().tolist()
        out = [(j, i)]
        seen = {(j, i)}
        while (j, i) != self.goal:
            dy, dx = _DIRS[nxt[j * w + i]]
            j, i = j + dy, i + dx
            if (j, i) in seen or not (0 <= j < h and 0 <= i < w):
                raise RuntimeError("distance field has no descent to the goal")
            seen.add((j, i))
            out.append((j, i))
        return out


def distance_field(
    maps: PlanningMaps, goal_xy: NDArray, z: float, radius_m: float
) -> DistanceField | None:
    """Wavefront from ``goal_xy`` at cruise altitude ``z`` over a square window."""
    free_all = maps.coarse < z - V_MARGIN_M
    gj, gi = maps.to_cell(goal_xy)
    cy, cx = free_all.shape
    if not (0 <= gj < cy and 0 <= gi < cx) or not free_all[gj, gi]:
        return None
    r = int(np.ceil(radius_m / maps.cell))
    j0, j1 = max(0, gj - r), min(cy, gj + r + 1)
    i0, i1 = max(0, gi - r), min(cx, gi + r + 1)
    free = free_all[j0:j1, i0:i1]
    h, w = free.shape
    d = np.full((h, w), np.inf, dtype=np.float32)
    goal = (gj - j0, gi - i0)
    d[goal] = 0.0
    moves = []
    for dy, dx in _DIRS:
        dst = (slice(max(0, dy), h + min(0, dy)), slice(max(0, dx), w + min(0, dx)))
        src = (slice(max(0, -dy), h + min(0, -dy)), slice(max(0, -dx), w + min(0, -dx)))
        ok = free[dst] & free[src]
        if dy and dx:  # no corner cutting
            ok &= free[dst[0], src[1]] & free[src[0], dst[1]]
        cost = np.where(ok, np.float32(np.hypot(dy, dx) * maps.cell), np.float32(np.inf))
        moves.append((dst, src, cost.astype(np.float32)))
    prev = -1.0
    for it in range(4 * (h + w)):
        for dst, src, cost in moves:
            np.minimum(d[dst], d[src] + cost, out=d[dst])
        if it % 8 == 7:
            fin = np.isfinite(d)
            total = float(d[fin].sum()) + fin.sum() * 1e6
            if total == prev:
                break
            prev = total
    return DistanceField(maps, z, j0, i0, d, goal)


def _segments_clear(maps: PlanningMaps, p: NDArray, q: NDArray, z: float) -> NDArray[np.bool_]:
    """Whether each xy segment p -> q (N, 2) stays clear at altitude z (inflated, margin)."""
    length = np.linalg.norm(q - p, axis=1)
    n = max(2, int(np.ceil(length.max() / (maps.res / 2))) + 1)
    f = np.linspace(0, 1, n)
    pts = p[:, None, :] + (q - p)[:, None, :] * f[None, :, None]
    return (maps.inflated_at(pts) < z - V_MARGIN_M).all(axis=1)


def string_pull(maps: PlanningMaps, pts: NDArray, z: float, lookahead: int = 48) -> NDArray:
    """Drop path vertices while the straight shortcut stays clear (greedy, any-angle)."""
    out = [pts[0]]
    i, last = 0, len(pts) - 1
    while i < last:
        js = np.arange(i + 1, min(last, i + lookahead) + 1)
        ok = _segments_clear(maps, np.repeat(pts[i][None], len(js), 0), pts[js], z)
        good = js[ok]
        i = int(good.max()) if len(good) else i + 1
        out.append(pts[i])
    return np.asarray(out)


def flight_path(
    field: DistanceField,
    start_cell: tuple[int, int],
    start_xy: NDArray,
    end: NDArray,
    glide_ratio: float = 2.5,
) -> NDArray | None:
    """The 3-D waypoints of one expert flight (take off, cruise, approach), or None."""
    maps, z = field.maps, field.z
    cells = field.path_cells(*start_cell)
    jj = np.array([c[0] for c in cells]) + field.j0
    ii = np.array([c[1] for c in cells]) + field.i0
    xy = maps.centre(jj, ii)
    xy[0] = start_xy
    xy[-1] = end[:2]
    xy = string_pull(maps, xy, z)
    g0 = maps.terrain_at(start_xy)
    start = np.array([start_xy[0], start_xy[1], g0 + START_Z_M])
    climb = np.array([start_xy[0], start_xy[1], z])
    # Glide from cruise to the end point over the last part of the horizontal path.
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    u = np.concatenate([[0], np.cumsum(seg)])
    drop = z - end[2]
    glide = float(np.clip(glide_ratio * drop, 15.0, 0.8 * u[-1])) if u[-1] > 0 else 0.0
    u0 = u[-1] - glide
    cut = np.searchsorted(u, u0)
    head = [np.r_[p, z] for p in xy[1:cut]] if cut > 1 else []
    if glide > 0 and 0 < cut <= len(xy) - 1:
        a = xy[cut - 1] + (xy[cut] - xy[cut - 1]) * ((u0 - u[cut - 1]) / max(seg[cut - 1], 1e-9))
        tail_xy = np.vstack([a, xy[cut:]])
        tail_u = np.concatenate([[u0], u[cut:]])
        tail_z = z - drop * (tail_u - u0) / glide
        tail = np.c_[tail_xy, tail_z]
        # Check the glide with the margin; fall back to a vertical descent at the end.
        dense_u = np.linspace(u0, u[-1], max(2, int(glide / (maps.res / 2))))
        dxy = np.stack([np.interp(dense_u, tail_u, tail_xy[:, k]) for k in range(2)], -1)
        dz = z - drop * (dense_u - u0) / glide
        if (maps.inflated_at(dxy) < dz - V_MARGIN_M).all():
            pts = [start, climb, *head, *tail]
        else:
            pts = [start, climb, *[np.r_[p, z] for p in xy[1:]], end]
    else:
        pts = [start, climb, *[np.r_[p, z] for p in xy[1:]], end]
    path = np.asarray(pts, dtype=np.float64)
    keep = np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-6]
    return path[keep]
