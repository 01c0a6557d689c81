"""Procedural outdoor scenes: terrain, buildings, trees, landmarks and placed objects.

Every scene is a pure function of its :class:`SceneSpec` (style, seed, size). Styles:

* ``city``: a street grid of blocks with lots of mid- and high-rise buildings, plazas.
* ``suburb``: smaller blocks of low houses and garden trees.
* ``park``: clustered woods, pavilions and open lawns on gentle hills.
* ``industrial``: large warehouses, tanks and thin tall chimneys.
* ``open_terrain``: hills up to ~30 m with sparse trees and farms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nkbench.synth.vocabulary import (
    BY_NAME,
    CATEGORIES,
    LANDMARK_TYPES,
    SIZE_SCALE,
    STYLE_KINDS,
    UNSEEN_CATEGORIES,
)
from nkbench.world.scene import Scene

STYLES = tuple(STYLE_KINDS)
TERRAIN_AMPLITUDE = {
    "city": 1.5,
    "suburb": 3.0,
    "park": 6.0,
    "industrial": 1.0,
    "open_terrain": 28.0,
}
OBJECTS_PER_KM2 = 340
UNSEEN_OBJECTS_PER_KM2 = 30


@dataclass(frozen=True)
class SceneSpec:
    """What a scene is generated from."""

    scene_id: str
    style: str
    seed: int
    size_m: float = 1000.0
    resolution_m: float = 2.0
    unseen_map: bool = False


@dataclass
class SceneBundle:
    """A generated scene plus what only the generator needs (terrain, open ground)."""

    scene: Scene
    terrain: NDArray[np.float32]  # (ny, nx) ground height without structures

    @property
    def clearance(self) -> NDArray[np.float32]:
        """Height of structures above the terrain per cell (0 on open ground)."""
        return self.scene.height - self.terrain


class _Canvas:
    def __init__(self, n: int, res: float, terrain: NDArray[np.float32]) -> None:
        self.n, self.res = n, res
        self.terrain = terrain
        self.h = terrain.copy()

    def _box(self, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice] | None:
        i0, i1 = int(max(0, np.floor(x0 / self.res))), int(min(self.n, np.ceil(x1 / self.res)))
        j0, j1 = int(max(0, np.floor(y0 / self.res))), int(min(self.n, np.ceil(y1 / self.res)))
        if i1 <= i0 or j1 <= j0:
            return None
        return slice(j0, j1), slice(i0, i1)

    def rect(self, x0: float, y0: float, x1: float, y1: float, height: float) -> None:
        box = self._box(x0, y0, x1, y1)
        if box is None:
            return
        base = float(self.terrain[box].mean())
        np.maximum(self.h[box], base + height, out=self.h[box])

    def disc(self, cx: float, cy: float, r: float, height: float) -> None:
        r = max(r, self.res * 0.5)
        box = self._box(cx - r, cy - r, cx + r, cy + r)
        if box is None:
            return
        ys = (np.arange(box[0].start, box[0].stop) + 0.5) * self.res
        xs = (np.arange(box[1].start, box[1].stop) + 0.5) * self.res
        m = (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 <= r * r
        if not m.any():  # tiny objects still occupy their centre cell
            j, i = int(cy / self.res), int(cx / self.res)
            if 0 <= j < self.n and 0 <= i < self.n:
                self.h[j, i] = max(self.h[j, i], self.terrain[j, i] + height)
            return
        base = float(self.terrain[box][m].mean())
        sub = self.h[box]
        sub[m] = np.maximum(sub[m], base + height)

    def is_open(self, cx: float, cy: float, r: float, tol: float = 0.05) -> bool:
        box = self._box(cx - r, cy - r, cx + r, cy + r)
        if box is None:
            return False
        if box[0].start == 0 or box[1].start == 0 or box[0].stop == self.n or box[1].stop == self.n:
            return False
        return bool(((self.h[box] - self.terrain[box]) <= tol).all())


def _terrain(rng: np.random.Generator, n: int, res: float, amp: float) -> NDArray[np.float32]:
    size = n * res
    c = (np.arange(n) + 0.5) * res
    t = np.zeros((n, n))
    for _ in range(10):
        cx, cy = rng.uniform(-0.1, 1.1, 2) * size
        sig = rng.uniform(0.08, 0.25) * size
        a = rng.uniform(0.3, 1.0)
        t += a * np.outer(
            np.exp(-((c - cy) ** 2) / (2 * sig**2)), np.exp(-((c - cx) ** 2) / (2 * sig**2))
        )
    t -= t.min()
    if t.max() > 0:
        t *= amp / t.max()
    return t.astype(np.float32)


def _tree(cv: _Canvas, rng: np.random.Generator, x: float, y: float, scale: float = 1.0) -> None:
    cv.disc(x, y, rng.uniform(1.8, 4.0) * scale, rng.uniform(6.0, 16.0) * scale)


def _city(cv: _Canvas, rng: np.random.Generator, size: float, suburb: bool) -> None:
    pitch = rng.uniform(50, 80, 2) if suburb else rng.uniform(70, 120, 2)
    street = rng.uniform(10, 14) if suburb else rng.uniform(14, 22)
    cx, cy = rng.uniform(0.3, 0.7, 2) * size  # downtown centre: taller buildings
    xs = np.arange(rng.uniform(0, pitch[0]), size, pitch[0])
    ys = np.arange(rng.uniform(0, pitch[1]), size, pitch[1])
    for x0 in xs:
        for y0 in ys:
            bx0, by0 = x0 + street / 2, y0 + street / 2
            bx1, by1 = x0 + pitch[0] - street / 2, y0 + pitch[1] - street / 2
            nl_x, nl_y = rng.integers(1, 4), rng.integers(1, 3)
            lw, lh = (bx1 - bx0) / nl_x, (by1 - by0) / nl_y
            for a in range(nl_x):
                for b in range(nl_y):
                    lx0, ly0 = bx0 + a * lw, by0 + b * lh
                    if rng.random() < (0.25 if suburb else 0.18):
                        continue  # plaza, parking or yard
                    if suburb:
                        w, d = rng.uniform(9, 16, 2)
                        ox, oy = (
                            rng.uniform(1, max(1.5, lw - w - 1)),
                            rng.uniform(1, max(1.5, lh - d - 1)),
                        )
                        cv.rect(
                            lx0 + ox,
                            ly0 + oy,
                            lx0 + ox + min(w, lw - 2),
                            ly0 + oy + min(d, lh - 2),
                            rng.uniform(5.5, 11.0),
                        )
                        if rng.random() < 0.6:
                            _tree(cv, rng, lx0 + rng.uniform(0, lw), ly0 + rng.uniform(0, lh))
                    else:
                        sb = rng.uniform(1.0, 4.0)
                        dist = np.hypot(lx0 - cx, ly0 - cy) / size
                        h = float(
                            np.clip(
                                rng.lognormal(np.log(16 + 45 * max(0.0, 0.45 - dist)), 0.45), 6, 95
                            )
                        )
                        cv.rect(lx0 + sb, ly0 + sb, lx0 + lw - sb, ly0 + lh - sb, h)
            if not suburb and rng.random() < 0.3:  # street trees
                for t in np.arange(bx0 + 6, bx1 - 4, 14.0):
                    _tree(cv, rng, t, by0 - street / 4, 0.8)


def _park(cv: _Canvas, rng: np.random.Generator, size: float) -> None:
    area = (size / 1000.0) ** 2
    for _ in range(int(rng.integers(28, 45) * area) + 3):
        cx, cy = rng.uniform(0, size, 2)
        spread = rng.uniform(15, 45)
        for _ in range(int(rng.integers(12, 45))):
            x, y = rng.normal([cx, cy], spread)
            _tree(cv, rng, float(x), float(y), rng.uniform(0.9, 1.3))
    for _ in range(int(rng.integers(6, 12) * area) + 1):
        x, y = rng.uniform(0, size, 2)
        w, d = rng.uniform(8, 25, 2)
        cv.rect(x, y, x + w, y + d, rng.uniform(4, 10))


def _industrial(cv: _Canvas, rng: np.random.Generator, size: float) -> None:
    pitch = rng.uniform(100, 160)
    road = rng.uniform(16, 24)
    for x0 in np.arange(rng.uniform(0, pitch), size, pitch):
        for y0 in np.arange(rng.uniform(0, pitch), size, pitch):
            bx0, by0 = x0 + road / 2, y0 + road / 2
            span = pitch - road
            r = rng.random()
            if r < 0.55:
                w, d = rng.uniform(0.4, 0.9, 2) * span
                ox, oy = rng.uniform(0, span - w), rng.uniform(0, span - d)
                cv.rect(bx0 + ox, by0 + oy, bx0 + ox + w, by0 + oy + d, rng.uniform(8, 20))
            elif r < 0.75:
                for _ in range(int(rng.integers(2, 5))):
                    cv.disc(
                        bx0 + rng.uniform(12, span - 12),
                        by0 + rng.uniform(12, span - 12),
                        rng.uniform(5, 11),
                        rng.uniform(10, 24),
                    )
            if rng.random() < 0.25:  # thin, tall chimney
                cv.disc(
                    bx0 + rng.uniform(4, span - 4),
                    by0 + rng.uniform(4, span - 4),
                    rng.uniform(1.5, 3.0),
                    rng.uniform(35, 70),
                )


def _open_terrain(cv: _Canvas, rng: np.random.Generator, size: float) -> None:
    area = (size / 1000.0) ** 2
    for _ in range(int(260 * area)):
        _tree(cv, rng, *rng.uniform(0, size, 2))
    for _ in range(int(rng.integers(4, 9) * area) + 1):  # farms
        x, y = rng.uniform(0, size - 40, 2)
        cv.rect(x, y, x + rng.uniform(10, 20), y + rng.uniform(8, 14), rng.uniform(5, 9))
        cv.rect(x + 22, y, x + 22 + rng.uniform(8, 16), y + rng.uniform(6, 12), rng.uniform(4, 7))


def _landmarks(cv: _Canvas, rng: np.random.Generator, size: float) -> list[dict]:
    """Tall landmarks in look-alike groups: each (type, colour) look stands 2-4 times on a map.

    Aliasing is deliberate (synth-v2): one sighting says "a white clock tower", not which
    one, so a single view cannot tell twins apart; a history of sightings can.
    """
    big = size >= 800
    n = int(rng.integers(8, 13)) if big else 5
    n_looks = int(rng.integers(3, 5)) if big else 2
    looks = []
    for k in rng.permutation(len(LANDMARK_TYPES))[:n_looks]:
        looks.append((int(k), str(rng.choice(LANDMARK_TYPES[int(k)][3]))))
    out: list[dict] = []
    for q in range(n):
        k, color = looks[q % n_looks]
        name, radius, (h0, h1), _colors = LANDMARK_TYPES[k]
        for _ in range(60):
            x, y = rng.uniform(0.08, 0.92, 2) * size
            if cv.is_open(x, y, radius + 6, tol=0.5) and all(
                np.hypot(x - o["position"][0], y - o["position"][1]) > 120 for o in out
            ):
                break
        else:
            continue
        h = float(rng.uniform(h0, h1))
        j, i = int(y / cv.res), int(x / cv.res)
        cv.disc(x, y, radius, h)
        out.append(
            {
                "name": f"{color} {name}",
                "category": name,
                "color": color,
                "position": [float(x), float(y), float(cv.terrain[j, i])],
                "radius_m": float(radius),
                "height_m": h,
            }
        )
    return out


def _objects(cv: _Canvas, rng: np.random.Generator, size: float, style: str) -> dict[str, list]:
    weights = STYLE_KINDS[style]
    per_kind = {k: sum(1 for c in CATEGORIES if c.kind == k) for k in weights}
    names = [c.name for c in CATEGORIES]
    p = np.array([weights[c.kind] / per_kind[c.kind] for c in CATEGORIES])
    unseen = np.array([c.name in UNSEEN_CATEGORIES for c in CATEGORIES])
    area = (size / 1000.0) ** 2
    n_seen, n_unseen = int(OBJECTS_PER_KM2 * area), max(8, int(UNSEEN_OBJECTS_PER_KM2 * area))
    cats = list(rng.choice(np.array(names)[~unseen], n_seen, p=p[~unseen] / p[~unseen].sum()))
    cats += list(rng.choice(np.array(names)[unseen], n_unseen, p=p[unseen] / p[unseen].sum()))
    out: dict[str, list] = {
        k: [] for k in ("position", "radius", "height", "category", "color", "size", "kind")
    }
    for cat in cats:
        c = BY_NAME[str(cat)]
        sz = str(rng.choice(("small", "medium", "large"), p=(0.3, 0.45, 0.25)))
        r, h = c.radius_m * SIZE_SCALE[sz], c.height_m * SIZE_SCALE[sz]
        for _ in range(25):
            x, y = rng.uniform(0.02, 0.98, 2) * size
            if cv.is_open(x, y, r + 2.0):
                break
        else:
            continue
        j, i = int(y / cv.res), int(x / cv.res)
        ground = float(cv.terrain[j, i])
        cv.disc(x, y, r, h)
        out["position"].append([x, y, ground + h / 2])
        out["radius"].append(r)
        out["height"].append(h)
        out["category"].append(c.name)
        out["color"].append(str(rng.choice(c.colors)))
        out["size"].append(sz)
        out["kind"].append(c.kind)
    return out


def generate_scene(spec: SceneSpec) -> SceneBundle:
    """Build one scene from its spec (deterministic)."""
    rng = np.random.default_rng([spec.seed, 0x5CE4E])
    n = int(round(spec.size_m / spec.resolution_m))
    size = n * spec.resolution_m
    terrain = _terrain(rng, n, spec.resolution_m, TERRAIN_AMPLITUDE[spec.style])
    cv = _Canvas(n, spec.resolution_m, terrain)
    if spec.style in ("city", "suburb"):
        _city(cv, rng, size, suburb=spec.style == "suburb")
    elif spec.style == "park":
        _park(cv, rng, size)
    elif spec.style == "industrial":
        _industrial(cv, rng, size)
    else:
        _open_terrain(cv, rng, size)
    landmarks = _landmarks(cv, rng, size)
    objs = _objects(cv, rng, size, spec.style)
    # Ground texture: 6 plane waves, periods 60-400 m, for the renderer's place channels.
    period = rng.uniform(60, 400, 6)
    ang = rng.uniform(0, np.pi, 6)
    freq = np.stack([np.cos(ang) / period, np.sin(ang) / period], axis=1)
    scene = Scene(
        scene_id=spec.scene_id,
        style=spec.style,
        origin=np.zeros(2),
        resolution_m=spec.resolution_m,
        height=cv.h,
        obj_position=np.asarray(objs["position"], dtype=np.float64).reshape(-1, 3),
        obj_radius=np.asarray(objs["radius"], dtype=np.float32),
        obj_height=np.asarray(objs["height"], dtype=np.float32),
        obj_category=objs["category"],
        obj_color=objs["color"],
        obj_size=objs["size"],
        obj_kind=objs["kind"],
        landmarks=landmarks,
        texture={
            "freq": np.round(freq, 8).tolist(),
            "phase": np.round(rng.uniform(0, 2 * np.pi, 6), 6).tolist(),
        },
        seed=spec.seed,
    )
    return SceneBundle(scene=scene, terrain=terrain)
