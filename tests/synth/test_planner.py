"""The expert planner on hand-made maps where the right answer is known."""

from __future__ import annotations

import numpy as np

from nkbench.synth.planner import H_MARGIN_M, PlanningMaps, distance_field, flight_path
from nkbench.synth.scenes import SceneBundle
from nkbench.world import Scene


def _bundle(height: np.ndarray) -> SceneBundle:
    s = Scene("t", "test", np.zeros(2), 2.0, height.astype(np.float32))
    return SceneBundle(scene=s, terrain=np.zeros_like(height, dtype=np.float32))


def _path(height, start_xy, end, z):
    maps = PlanningMaps.build(_bundle(height))
    field = distance_field(maps, end[:2], z, 500.0)
    cell = maps.to_cell(start_xy)
    return (
        maps,
        field,
        flight_path(
            field,
            (cell[0] - field.j0, cell[1] - field.i0),
            np.asarray(start_xy, float),
            np.asarray(end, float),
        ),
    )


def test_open_map_flies_straight():
    h = np.zeros((200, 200))
    maps, field, path = _path(h, [40.0, 40.0], [340.0, 300.0, 8.0], 20.0)
    assert np.allclose(path[0], [40, 40, 1.5]) and np.allclose(path[1], [40, 40, 20])
    assert np.allclose(path[-1], [340, 300, 8.0])
    straight = np.hypot(300, 260) + 18.5 + 12.0
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length < straight * 1.02  # string pulling removes the 8-connected zig-zag
    # The wavefront's distance is the 8-connected length: within 8.2 % of the straight line.
    gj, gi = maps.to_cell(np.array([40.0, 40.0]))
    d = field.dist[gj - field.j0, gi - field.i0]
    assert np.hypot(300, 260) * 0.97 < d < np.hypot(300, 260) * 1.085


def test_detours_around_a_wall_with_margin():
    h = np.zeros((200, 200))
    h[0:170, 98:101] = 60.0  # a wall at x = 196..202 m, open above y = 340 m
    _, _, path = _path(h, [100.0, 100.0], [300.0, 100.0, 8.0], 25.0)
    scene = _bundle(h).scene
    hit, _ = scene.segment_hits(path[:-1], path[1:])
    assert not hit.any()
    assert path[:, 1].max() > 340.0  # went round the end of the wall
    dense = np.concatenate(
        [np.linspace(a, b, 200) for a, b in zip(path[:-1], path[1:], strict=True)]
    )
    near_wall = (dense[:, 1] < 340.0) & (dense[:, 2] > 3.0)
    gap = np.minimum(np.abs(dense[near_wall, 0] - 196.0), np.abs(dense[near_wall, 0] - 202.0))
    assert gap.min() >= H_MARGIN_M - 2.0 - 1e-6  # margin, less one cell of discretisation


def test_flying_over_when_high_enough():
    h = np.zeros((200, 200))
    h[0:200, 98:101] = 15.0  # a long, low wall: cross it above 15 + 3 m
    _, _, path = _path(h, [100.0, 100.0], [300.0, 100.0, 20.0], 25.0)
    assert path[:, 1].max() < 120.0  # no detour
    hit, _ = _bundle(h).scene.segment_hits(path[:-1], path[1:])
    assert not hit.any()


def test_blocked_goal_has_no_field():
    h = np.zeros((100, 100))
    h[40:60, 40:60] = 50.0
    maps = PlanningMaps.build(_bundle(h))
    assert distance_field(maps, np.array([100.0, 100.0]), 20.0, 300.0) is None
