"""Invariants of the kinematic sim: limits, collisions (no tunnelling), stops, determinism."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.sim import STOP_REASONS, KinematicSim, SimConfig, episode_rngs
from nkbench.sim.collision import SceneCollider
from nkbench.world import Scene, SceneSet


def _sim(b, cfg=None, collider=None, start=None, yaw=None, target=None, seed=0):
    cfg = cfg or SimConfig().without_noise()
    sim = KinematicSim(cfg, collider)
    start = np.tile([0.0, 0.0, 20.0], (b, 1)) if start is None else start
    yaw = np.zeros(b) if yaw is None else yaw
    target = np.full((b, 3), 1e4) if target is None else target
    sim.reset(start, yaw, target, episode_rngs(seed, range(b)))
    return sim


def _wall_fn(scene, b=8):
    return SceneCollider(SceneSet([scene]).stack, np.zeros(b, dtype=np.int64))


def _velocities(sim_start, res, dt):
    """Per-substep velocity of every row from the flown positions (row-wise lists)."""
    out = []
    for r in range(res.flown.shape[1]):
        n = res.n_flown[r]
        pts = np.concatenate([sim_start[r : r + 1], res.flown[:n, r]])
        out.append(np.diff(pts, axis=0) / dt)
    return out


waypoint_sets = st.lists(
    st.tuples(st.floats(-15, 15), st.floats(-15, 15), st.floats(-6, 6)), min_size=7, max_size=7
)


@settings(max_examples=25, deadline=None)
@given(st.lists(waypoint_sets, min_size=1, max_size=4), st.floats(-3.1, 3.1))
def test_speed_accel_and_yaw_rate_limits(decisions, yaw0):
    cfg = SimConfig().without_noise()
    b = 3
    sim = _sim(b, cfg, yaw=np.full(b, yaw0))
    vel_prev = np.zeros((b, 3))
    for wps in decisions:
        wp = np.tile(np.asarray(wps)[None], (b, 1, 1)) * np.array([1.0, 0.5, 0.2])[:, None, None]
        start = sim.state.position.copy()
        yaw_start = sim.state.yaw.copy()
        res = sim.step(wp, np.zeros(b, bool))
        for r, v in enumerate(_velocities(start, res, cfg.dt)):
            if not len(v):
                continue
            speed = np.linalg.norm(v, axis=1)
            assert speed.max() <= cfg.max_speed + 1e-9
            assert np.abs(v[:, 2]).max() <= cfg.max_vertical_speed + 1e-9
            dv = np.diff(np.concatenate([vel_prev[r : r + 1], v]), axis=0)
            assert np.linalg.norm(dv, axis=1).max() <= cfg.max_accel * cfg.dt + 1e-9
            yaws = np.concatenate([[yaw_start[r]], res.flown_yaw[: res.n_flown[r], r]])
            dyaw = np.abs((np.diff(yaws) + np.pi) % (2 * np.pi) - np.pi)
            assert dyaw.max() <= cfg.max_yaw_rate * cfg.dt + 1e-9
            vel_prev[r] = v[-1]


def test_reaches_the_last_waypoint_and_records_commanded():
    sim = _sim(2)
    wp = np.zeros((2, 7, 3))
    wp[:, :, 0] = 2.0 * np.arange(1, 8)
    res = sim.step(wp, np.zeros(2, bool))
    np.testing.assert_allclose(sim.state.position[:, 0], 10.0, atol=0.11)  # fly = 5 of 7
    assert res.commanded.shape == (2, 5, 3)
    np.testing.assert_allclose(res.commanded[0, -1], [10.0, 0.0, 20.0])
    assert sim.state.steps.tolist() == [1, 1]


def test_heading_frame_waypoints_rotate_with_yaw():
    sim = _sim(1, yaw=np.array([np.pi / 2]))
    wp = np.zeros((1, 7, 3))
    wp[0, :, 0] = np.arange(1, 8)  # straight ahead = +y in the world
    sim.step(wp, np.zeros(1, bool))
    np.testing.assert_allclose(sim.state.position[0], [0.0, 5.0, 20.0], atol=0.11)


@pytest.mark.parametrize("dt", [0.1, 1.0])
def test_no_tunnelling_through_a_thin_wall_at_top_speed(dt):
    res_m = 1.0
    h = np.zeros((200, 200), dtype=np.float32)
    h[:, 120] = 100.0  # a one-cell (1 m) wall across the map at x in [20, 21)
    scene = Scene("wall", "test", np.array([-100.0, -100.0]), res_m, h)
    cfg = SimConfig(dt=dt, max_accel=50.0, arrive_radius=0.1).without_noise()
    sim = _sim(4, cfg, _wall_fn(scene), start=np.tile([0.0, 0.0, 20.0], (4, 1)))
    wp = np.zeros((4, 7, 3))
    wp[:, :, 0] = np.linspace(8, 56, 7)  # far beyond the wall
    wp[:, :, 1] = np.array([0.0, 3.0, -3.0, 7.0])[:, None]
    for _ in range(5):
        sim.step(wp, np.zeros(4, bool))
    reasons = [STOP_REASONS[r] for r in sim.state.reason]
    assert reasons == ["collision"] * 4
    assert (sim.state.position[:, 0] < 20.0).all()
    assert not scene.collides(sim.state.position).any()


def test_ground_collision_ends_episode_above_ground():
    sim = _sim(
        1,
        collider=_wall_fn(
            Scene("flat", "t", np.array([-50.0, -50]), 2.0, np.zeros((50, 50), np.float32))
        ),
    )
    wp = np.zeros((1, 7, 3))
    wp[0, :, 2] = -10.0 * np.arange(1, 8)
    sim.step(wp, np.zeros(1, bool))
    assert STOP_REASONS[sim.state.reason[0]] == "collision"
    assert not sim.state.active[0]
    assert 0.0 < sim.state.position[0, 2] < 1.0
    before = sim.state.position.copy()
    sim.step(wp, np.zeros(1, bool))  # finished episodes stop changing
    np.testing.assert_array_equal(sim.state.position, before)
    assert sim.state.steps[0] == 1


def test_stop_rules_first_stop_and_early_stop_continue():
    target = np.tile([40.0, 0, 20], (3, 1))
    cfg = SimConfig(early_stop="continue").without_noise()
    sim = _sim(3, cfg, target=target)
    sim.state.position[1] = [25.0, 0, 20]  # within 20 m: a stop succeeds
    wp = np.zeros((3, 7, 3))
    wp[:, :, 0] = 2.0 * np.arange(1, 8)
    res = sim.step(wp, np.array([True, True, False]))
    # row 0 stopped 40 m away: recorded, keeps flying (TravelUAV early end)
    assert sim.state.first_stop_step.tolist() == [0, 0, -1]
    assert sim.state.active.tolist() == [True, False, True]
    assert STOP_REASONS[sim.state.reason[1]] == "stop"
    assert res.ended.tolist() == [False, True, False]
    # row 0 reaches the oracle radius on its next flight and ends there (never a success)
    sim.step(wp, np.zeros(3, bool))
    assert not sim.state.active[0]
    np.testing.assert_allclose(sim.state.first_stop[0], [0, 0, 20])

    sim2 = _sim(1, SimConfig(early_stop="end").without_noise(), target=target[:1])
    sim2.step(wp[:1], np.array([True]))
    assert not sim2.state.active[0]


def test_max_steps():
    sim = _sim(2, SimConfig(max_steps=3, min_motion_m=0.0).without_noise())
    wp = np.zeros((2, 7, 3))
    for _ in range(5):
        sim.step(wp, np.zeros(2, bool))
    assert sim.state.steps.tolist() == [3, 3]
    assert [STOP_REASONS[r] for r in sim.state.reason] == ["max_steps"] * 2


def test_noise_is_seeded_per_episode_and_batch_independent():
    cfg = SimConfig(actuation_noise=0.1, wind_sigma=1.0, gust_sigma=0.5)
    wp = np.zeros((5, 7, 3))
    wp[:, :, 0] = 3.0 * np.arange(1, 8)

    def run(rows, seed=7):
        sim = KinematicSim(cfg)
        b = len(rows)
        sim.reset(
            np.tile([0.0, 0, 20], (b, 1)),
            np.zeros(b),
            np.full((b, 3), 1e4),
            episode_rngs(seed, rows),
        )
        for _ in range(3):
            sim.step(wp[:b], np.zeros(b, bool))
        return sim.state.position.copy()

    full = run([10, 11, 12, 13, 14])
    np.testing.assert_array_equal(full, run([10, 11, 12, 13, 14]))
    np.testing.assert_array_equal(full[[3]], run([13]))  # alone == inside the batch
    assert not np.allclose(full, run([10, 11, 12, 13, 14], seed=8))
    assert not np.allclose(full[0], full[1])


def test_batched_flight_loop_equals_each_episode_alone():
    """96 rows flown as one batch must fly exactly as each row does alone, noise, collisions
    and arrivals included."""
    b = 96
    h = np.zeros((200, 200), dtype=np.float32)
    h[:, 130] = 60.0  # a wall some rows fly into
    scene = Scene("wall", "test", np.array([-100.0, -100.0]), 1.0, h)
    cfg = SimConfig(actuation_noise=0.1, wind_sigma=1.0, gust_sigma=0.5)
    g = np.random.default_rng(3)
    start = np.column_stack([g.uniform(-20, 20, b), g.uniform(-20, 20, b), g.uniform(5, 30, b)])
    yaw = g.uniform(-np.pi, np.pi, b)
    # Waypoint lengths from short hops (rows that arrive early) to long legs (rows still
    # flying when the batch is compacted).
    reach = g.uniform(0.5, 12.0, (b, 1, 1))
    wps = [reach * g.normal(0, 1, (b, 7, 3)).cumsum(axis=1) for _ in range(4)]
    stops = [g.random(b) < 0.1 for _ in range(4)]

    def fly(rows):
        rows = list(rows)
        sim = KinematicSim(cfg, SceneCollider(SceneSet([scene]).stack, np.zeros(len(rows), int)))
        sim.reset(start[rows], yaw[rows], np.full((len(rows), 3), 1e4), episode_rngs(9, rows))
        flown = []
        for wp, stop in zip(wps, stops, strict=True):
            res = sim.step(wp[rows], stop[rows])
            flown.append([res.flown[: res.n_flown[i], i].copy() for i in range(len(rows))])
        s = sim.state
        return s.position, s.yaw, s.reason, s.steps, flown

    pos, yw, reason, steps, flown = fly(range(b))
    assert len(set(reason.tolist())) > 1  # several outcomes, not one uniform case
    for r in range(b):
        p1, y1, r1, s1, f1 = fly([r])
        np.testing.assert_array_equal(pos[r], p1[0])
        np.testing.assert_array_equal(yw[r], y1[0])
        assert reason[r] == r1[0] and steps[r] == s1[0]
        for d in range(len(wps)):
            np.testing.assert_array_equal(flown[d][r], f1[d][0])


def test_flight_split_over_threads_equals_one_thread():
    """A batch large enough to be split over threads flies exactly as on one thread."""
    from nkbench.world.threads import PARALLEL_MIN_ROWS

    b = 2 * PARALLEL_MIN_ROWS + 7
    h = np.zeros((200, 200), dtype=np.float32)
    h[:, 130] = 60.0  # a wall some rows fly into
    scene = Scene("wall", "test", np.array([-100.0, -100.0]), 1.0, h)
    cfg = SimConfig(actuation_noise=0.1, wind_sigma=1.0, gust_sigma=0.5)
    g = np.random.default_rng(4)
    start = np.column_stack([g.uniform(-20, 20, b), g.uniform(-20, 20, b), g.uniform(5, 30, b)])
    yaw = g.uniform(-np.pi, np.pi, b)
    wps = [g.uniform(0.5, 12.0, (b, 1, 1)) * g.normal(0, 1, (b, 7, 3)).cumsum(1) for _ in range(3)]

    def fly(workers):
        col = SceneCollider(SceneSet([scene]).stack, np.zeros(b, int))
        sim = KinematicSim(cfg, col, workers=workers)
        sim.reset(start, yaw, np.full((b, 3), 1e4), episode_rngs(2, range(b)))
        flown = []
        for wp in wps:
            res = sim.step(wp, np.zeros(b, bool))
            for i in range(b):
                flown.append(res.flown[: res.n_flown[i], i].copy())
                flown.append(res.flown_yaw[: res.n_flown[i], i].copy())
        s = sim.state
        return [s.position, s.yaw, s.velocity, s.reason], flown

    (state1, flown1), (state2, flown2) = fly(1), fly(2)
    assert len(set(state1[3].tolist())) > 1  # several outcomes, collisions included
    for x, y in zip(state1 + flown1, state2 + flown2, strict=True):
        np.testing.assert_array_equal(x, y)


def test_travelUAV_endings_no_progress_no_motion_proximity():
    """TravelUAV's endings: distance to the target not decreasing for 10 decisions, a
    decision that moved < 0.1 m, and a view closer than 0.4 m each end with their reason."""
    # Row 0 flies toward the target, row 1 climbs away from it, row 2 hovers.
    target = np.tile([1000.0, 0.0, 20.0], (3, 1))
    assert SimConfig().no_progress_grace == 20  # the take-off phase does not count
    sim = _sim(3, SimConfig(no_progress_grace=0).without_noise(), target=target)
    wp = np.zeros((3, 7, 3))
    wp[0, :, 0] = 0.65 * np.arange(1, 8)
    wp[1, :, 2] = 0.65 * np.arange(1, 8)
    for k in range(12):
        sim.step(wp, np.zeros(3, bool))
        if k == 0:
            assert STOP_REASONS[sim.state.reason[2]] == "no_motion"
    reasons = [STOP_REASONS[r] for r in sim.state.reason]
    assert reasons[0] == "running" and reasons[1:] == ["no_progress", "no_motion"]
    assert sim.state.steps[1] == 10
    ended = sim.end_if_close(np.array([[5.0, 5, 5, 5, 0.3], [1.0] * 5, [1.0] * 5]))
    assert ended.tolist() == [True, False, False]
    assert STOP_REASONS[sim.state.reason[0]] == "proximity" and not sim.state.active.any()
