"""Hand-built scenes whose geometry makes renderer and collision answers easy to predict."""

from __future__ import annotations

import numpy as np
import pytest

from nkbench.world import Scene, SceneSet


def wall_scene(scene_id: str = "wall", res: float = 2.0) -> Scene:
    """200 m x 200 m from the origin: a one-cell wall 30 m tall at x in [100, 102).

    A red car sits at (60, 100) and a blue car behind the wall at (150, 100); a landmark
    tower stands at (100, 190).
    """
    n = int(200 / res)
    h = np.zeros((n, n), dtype=np.float32)
    h[:, int(100 / res)] = 30.0
    h[int(20 / res) : int(30 / res), int(20 / res) : int(30 / res)] = 12.0  # a block
    pos = np.array([[60.0, 100.0, 1.0], [150.0, 100.0, 1.0]])
    for x, y, _ in pos:
        h[int(y / res), int(x / res)] = 2.0
    return Scene(
        scene_id=scene_id,
        style="test",
        origin=np.zeros(2),
        resolution_m=res,
        height=h,
        obj_position=pos,
        obj_radius=np.array([2.0, 2.0]),
        obj_height=np.array([2.0, 2.0]),
        obj_category=["car", "car"],
        obj_color=["red", "blue"],
        obj_size=["medium", "medium"],
        obj_kind=["vehicle", "vehicle"],
        landmarks=[
            {
                "name": "tower",
                "category": "clock tower",
                "color": "white",
                "position": [100.0, 190.0, 0.0],
                "radius_m": 4.0,
                "height_m": 60.0,
            }
        ],
        texture={
            "freq": [[0.01, 0.002], [0.003, 0.008], [0.0, 0.02], [0.02, 0.0]],
            "phase": [0.1, 0.2, 0.3, 0.4],
        },
        seed=1,
    )


def random_scene(scene_id: str, seed: int, n: int = 150, res: float = 2.0) -> Scene:
    """Random blocks and objects on a n x n grid."""
    rng = np.random.default_rng(seed)
    h = np.zeros((n, n), dtype=np.float32)
    for _ in range(25):
        i, j = rng.integers(0, n - 10, 2)
        w, ln = rng.integers(2, 10, 2)
        h[j : j + ln, i : i + w] = rng.uniform(4, 40)
    m = 40
    xy = rng.uniform(0, n * res, (m, 2))
    return Scene(
        scene_id=scene_id,
        style="test",
        origin=np.array([-10.0 * seed, 5.0]),
        resolution_m=res,
        height=h,
        obj_position=np.c_[xy + np.array([-10.0 * seed, 5.0]), np.ones(m)],
        obj_radius=rng.uniform(0.5, 3, m),
        obj_height=rng.uniform(0.5, 3, m),
        obj_category=[["car", "bench", "fire hydrant"][k % 3] for k in range(m)],
        obj_color=["red", "green", "blue", "gray"][:1] * m,
        obj_size=["small"] * m,
        obj_kind=["vehicle"] * m,
        landmarks=[
            {
                "name": "mast",
                "category": "radio mast",
                "color": "red",
                "position": [50.0, 50.0, 0.0],
                "radius_m": 3.0,
                "height_m": 80.0,
            }
        ],
        texture={
            "freq": rng.normal(0, 0.01, (4, 2)).tolist(),
            "phase": rng.uniform(0, 6, 4).tolist(),
        },
        seed=seed,
    )


@pytest.fixture
def walls() -> SceneSet:
    return SceneSet([wall_scene()])


@pytest.fixture
def many() -> SceneSet:
    return SceneSet([random_scene(f"r{k}", k) for k in range(3)] + [wall_scene()])
