from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.world import SceneSet, load_scene, save_scene
from tests.world.conftest import random_scene, wall_scene


def test_height_at_inside_and_outside():
    s = wall_scene()
    assert s.height_at(np.array([101.0, 50.0])) == 30.0
    assert s.height_at(np.array([99.0, 50.0])) == 0.0
    # Outside the map everything is open ground.
    assert (s.height_at(np.array([[-5.0, 50.0], [300.0, 50.0], [50.0, -0.1]])) == 0).all()


def test_collides_ground_and_wall():
    s = wall_scene()
    pts = np.array(
        [
            [101.0, 50.0, 29.0],
            [101.0, 50.0, 31.0],
            [50.0, 50.0, 0.0],
            [50, 50, 0.5],
            [-50.0, 0.0, -1.0],
        ]
    )
    assert s.collides(pts).tolist() == [True, False, True, False, True]


def test_segment_through_one_cell_wall_is_caught():
    s = wall_scene()
    # 40 m moves (far beyond top speed per step) across the 2 m wall, at odd offsets.
    x0 = np.linspace(70.0, 95.0, 50)
    p0 = np.c_[x0, np.full(50, 77.7), np.full(50, 10.0)]
    p1 = p0 + [40.0, 3.0, 0.0]
    hit, frac = s.segment_hits(p0, p1)
    assert hit.all()
    x_hit = p0[:, 0] + frac * 40.0
    assert np.all(x_hit >= 100.0 - 1e-9) and np.all(x_hit <= 102.0 + 1.0)
    hit, frac = s.segment_hits(p0 + [0, 0, 25.0], p1 + [0, 0, 25.0])  # above the wall
    assert not hit.any() and (frac == 1.0).all()


def test_save_load_roundtrip(tmp_path):
    s = wall_scene()
    d = save_scene(s, tmp_path / "wall")
    t = load_scene(d)
    assert t.scene_id == s.scene_id and t.style == s.style and t.resolution_m == s.resolution_m
    assert np.array_equal(t.height, s.height) and t.height.dtype == np.float32
    assert np.array_equal(t.obj_position, s.obj_position)
    assert t.obj_category == s.obj_category and t.obj_color == s.obj_color
    assert t.landmarks == s.landmarks and t.texture == s.texture
    # Same scene, same bytes (the files are part of the dataset fingerprint).
    d2 = save_scene(s, tmp_path / "again")
    for name in ("scene.json", "height.npy", "objects.parquet"):
        assert (d / name).read_bytes() == (d2 / name).read_bytes()


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-100, 400), st.floats(-100, 400)), min_size=1, max_size=20),
    st.integers(0, 3),
)
def test_stack_matches_single_scene_queries(points, k):
    scenes = [random_scene(f"r{i}", i) for i in range(3)] + [wall_scene()]
    ss = SceneSet(scenes)
    xy = np.array(points)
    idx = np.full(len(xy), k)
    assert np.array_equal(ss.stack.height_at(idx, xy), scenes[k].height_at(xy))


def test_stack_segment_hits_match_scene():
    scenes = [random_scene(f"r{i}", i) for i in range(3)]
    ss = SceneSet(scenes)
    rng = np.random.default_rng(0)
    p0 = np.c_[rng.uniform(0, 300, (60, 2)), rng.uniform(1, 45, 60)]
    p1 = p0 + rng.normal(0, 20, (60, 3))
    which = rng.integers(0, 3, 60)
    hit, frac = ss.stack.segment_hits(which, p0, p1)
    for k in range(3):
        m = which == k
        h2, f2 = scenes[k].segment_hits(p0[m], p1[m])
        assert np.array_equal(hit[m], h2)
        assert np.allclose(frac[m], f2, atol=0.02)
    assert hit.any() and (~hit).any()
