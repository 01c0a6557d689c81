"""``keep_rows``: every per-row part of the closed loop answers for the kept rows exactly as it
would have in the whole batch (closed-loop replay drops finished episodes that way)."""

import numpy as np
import pytest

from nkbench.sim import (
    KinematicSim,
    LocalizationConfig,
    Localizer,
    LogReplayProvider,
    RunTimeAssistant,
    SimConfig,
    Views,
    episode_rngs,
)
from nkbench.sim.assistant_levels import MixedLevelAssistant
from nkbench.world import VIEW_NAMES

B = 300  # more than one length group of the assistant (groups of >= 64 rows)
KEEP = np.sort(np.random.default_rng(5).choice(B, 97, replace=False))


def _paths(b, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(b):
        n = int(rng.integers(20, 400))
        ang = rng.uniform(-np.pi, np.pi)
        s = np.arange(n, dtype=float)[:, None]
        out.append(np.hstack([np.cos(ang) * s, np.sin(ang) * s, 20 + 0.05 * s]) + [i % 7, i % 5, 0])
    return out


def _views(b, rng):
    depth = rng.uniform(0.5, 60.0, (b, 5))
    return Views(None, depth, rng.random((b, 5)) < 0.2, np.zeros(b))


def _poses(b, rng, t):
    pos = np.column_stack([rng.normal(0, 30, (b, 2)), 20 + rng.normal(0, 3, b)])
    return pos + t * 2.0, rng.uniform(-np.pi, np.pi, b)


@pytest.mark.parametrize(
    ("make", "variant"),
    [
        (lambda p, tg, v: RunTimeAssistant("L1", p, VIEW_NAMES, tg, v), "paper"),
        (lambda p, tg, v: RunTimeAssistant("L2", p, VIEW_NAMES, tg, v), "traveluav-code"),
        (lambda p, tg, v: RunTimeAssistant("L3", p, VIEW_NAMES, tg, v), "paper"),
        (
            lambda p, tg, v: MixedLevelAssistant(
                np.array(["L1", "L2", "L3"])[np.arange(len(p)) % 3], p, list(VIEW_NAMES), tg, v
            ),
            "traveluav-code",
        ),
    ],
)
def test_assistants_keep_rows(make, variant):
    paths = _paths(B)
    targets = np.array([p[-1] for p in paths])
    whole, part = make(paths, targets, variant), make(paths, targets, variant)
    rng = np.random.default_rng(1)
    for t in range(12):
        pos, yaw = _poses(B, rng, t)
        views = _views(B, rng)
        active = rng.random(B) < 0.9
        steps = np.full(B, t)
        full = whole.hints(steps, pos, yaw, views, active)
        if t == 4:
            part.keep_rows(KEEP)
        if t < 4:
            got = part.hints(steps, pos, yaw, views, active)
            np.testing.assert_array_equal(got, full)
        else:
            sub = Views(
                None, views.min_depth[KEEP], views.target_visible[KEEP], np.zeros(len(KEEP))
            )
            got = part.hints(steps[KEEP], pos[KEEP], yaw[KEEP], sub, active[KEEP])
            np.testing.assert_array_equal(got, full[KEEP])


@pytest.mark.parametrize("mode", ["gps", "odometry"])
def test_localizer_keeps_rows(mode):
    cfg = LocalizationConfig(mode=mode)
    start = np.random.default_rng(0).normal(0, 50, (B, 3))
    mk = lambda: Localizer(cfg, start, np.zeros(B), episode_rngs(3, range(B), 2), 30)  # noqa: E731
    whole, part = mk(), mk()
    rng = np.random.default_rng(2)
    true = start.copy()
    for t in range(20):
        true = true + rng.normal(0, 3, (B, 3))
        yaw = rng.uniform(-np.pi, np.pi, B)
        rows = rng.random(B) < 0.8
        whole.update(true, yaw, rows)
        if t == 6:
            part.keep_rows(KEEP)
        if t < 6:
            part.update(true, yaw, rows)
        else:
            part.update(true[KEEP], yaw[KEEP], rows[KEEP])
            np.testing.assert_array_equal(part.est_position, whole.est_position[KEEP])
            np.testing.assert_array_equal(part.est_yaw, whole.est_yaw[KEEP])


def test_sim_keeps_rows():
    start = np.column_stack([np.zeros((B, 2)), np.full(B, 20.0)])
    target = start + [80.0, 0.0, 0.0]
    cfg = SimConfig(max_steps=20)
    whole, part = KinematicSim(cfg), KinematicSim(cfg)
    for sim in (whole, part):
        sim.reset(start, np.zeros(B), target, episode_rngs(4, range(B), 1))
    rng = np.random.default_rng(3)
    for t in range(10):
        wp = rng.normal(0, 4, (B, 7, 3))
        stop = rng.random(B) < 0.05
        res = whole.step(wp, stop)
        if t == 3:
            part.keep_rows(KEEP)
        if t < 3:
            part.step(wp, stop)
            continue
        got = part.step(wp[KEEP], stop[KEEP])
        np.testing.assert_array_equal(got.n_flown, res.n_flown[KEEP])
        np.testing.assert_array_equal(part.state.position, whole.state.position[KEEP])
        np.testing.assert_array_equal(part.state.reason, whole.state.reason[KEEP])
        np.testing.assert_array_equal(part.state.active, whole.state.active[KEEP])


def test_log_replay_keeps_rows():
    rng = np.random.default_rng(4)
    t = 30
    pos = rng.normal(0, 40, (B, t, 3))
    yaw = rng.uniform(-np.pi, np.pi, (B, t))
    mask = np.arange(t)[None, :] < rng.integers(5, t, B)[:, None]
    feats = rng.normal(0, 1, (B, t, 5, 4)).astype(np.float32)
    targets = rng.normal(0, 40, (B, 3))
    whole = LogReplayProvider(pos, yaw, mask, feats, targets, list(VIEW_NAMES))
    part = LogReplayProvider(pos, yaw, mask, feats, targets, list(VIEW_NAMES))
    part.keep_rows(KEEP)
    q, qy = rng.normal(0, 40, (B, 3)), rng.uniform(-np.pi, np.pi, B)
    full = whole.observe(q, qy, np.zeros(B, int))
    got = part.observe(q[KEEP], qy[KEEP], np.zeros(len(KEEP), int))
    np.testing.assert_array_equal(got.features, full.features[KEEP])
    np.testing.assert_array_equal(got.target_distance, full.target_distance[KEEP])
    np.testing.assert_array_equal(part.last_index, whole.last_index[KEEP])
