"""Hint cases from shared TRAVELUAV.md (UAV-Need-Help assistant), in ENU."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as hs

from nkbench.spec import HINT_WORDS
from nkbench.world.assistant_hints import (
    ReferenceIndex,
    default_hint,
    help_triggered,
    pad_paths,
    reference_deviation,
    reference_hint,
    rule_hint,
)


def _line(start, direction, n=80):
    d = np.asarray(direction, float)
    return np.asarray(start, float) + np.arange(n)[:, None] * d / np.linalg.norm(d)


def _hint(pos, yaw, n_states, path, down=None):
    ref, lengths = pad_paths([path])
    h = reference_hint(
        np.array([pos], float),
        np.array([yaw]),
        np.array([n_states]),
        ref,
        lengths,
        None if down is None else np.array([down]),
    )
    return HINT_WORDS[int(h[0])]


def test_reference_hint_cases():
    level = _line([0, 0, 20], [1, 0, 0])
    assert _hint([0, 0, 20], 0.0, 2, level) == "take off"  # fewer than 6 states
    assert _hint([0, 0, 20], 0.0, 10, level) == "cruise"
    climb = np.r_[_line([0, 0, 5], [0, 0, 1], 20), _line([0, 0, 25], [1, 0, 0])[1:]]
    assert _hint([0, 0, 5], 0.0, 10, climb) == "take off"  # reference > 3 m above
    gentle = _line([0, 0, 20], [1, 0, 0.5])  # the point 3 m ahead is ~1.3 m higher
    assert _hint([0, 0, 20], 0.0, 10, gentle) == "cruise"
    assert _hint([0, 0, 20], 0.0, 10, gentle, down=5.0) == "take off"  # climbing, < 7 m below
    assert _hint([0, 0, 20], 0.0, 10, gentle, down=30.0) == "cruise"
    left = _line([0, 0, 20], [1, 1, 0])  # 45 deg to the left of a +x heading
    assert _hint([0, 0, 20], 0.0, 10, left) == "left"
    assert _hint([0, 0, 20], 0.0, 10, _line([0, 0, 20], [1, -1, 0])) == "right"
    assert _hint([0, 0, 20], 0.3, 10, left) == "left"  # 45 - 17 = 28 deg > 20
    assert _hint([0, 0, 20], 0.5, 10, left) == "cruise"  # 45 - 29 = 16 deg < 20
    down = _line([0, 0, 40], [1, 0, -3])
    assert _hint([0, 0, 40], 0.0, 10, down) == "landing"  # more than 7 m below
    assert _hint([72, 0, 20], 0.0, 10, level) == "landing"  # end within 10 m (xy)
    assert _hint([72, 0, 20], 0.0, 3, level) == "take off"  # take off wins


def test_reference_hint_batched_matches_rows():
    rng = np.random.default_rng(0)
    paths = [
        np.cumsum(rng.normal(0, 1, (rng.integers(5, 60), 3)), axis=0) + [0, 0, 20]
        for _ in range(40)
    ]
    pos = np.array([p[rng.integers(0, len(p))] + rng.normal(0, 2, 3) for p in paths])
    yaw = rng.uniform(-np.pi, np.pi, 40)
    st = rng.integers(0, 12, 40)
    ref, n = pad_paths(paths)
    batch = reference_hint(pos, yaw, st, ref, n)
    one = [
        reference_hint(pos[i : i + 1], yaw[i : i + 1], st[i : i + 1], *pad_paths([paths[i]]))[0]
        for i in range(40)
    ]
    assert batch.tolist() == one
    assert batch.dtype == np.int64 and set(batch.tolist()) <= set(range(len(HINT_WORDS)))


def _rule(depth, visible=(), side=0.0):
    d = np.full((1, 5), 50.0)
    for k, v in depth.items():
        d[0, ["front", "rear", "left", "right", "down"].index(k)] = v
    tv = np.zeros((1, 5), bool)
    for k in visible:
        tv[0, ["front", "rear", "left", "right", "down"].index(k)] = True
    h = int(rule_hint(d, tv, np.array([side]))[0])
    return None if h < 0 else HINT_WORDS[h]


def test_rule_hint_cases():
    assert _rule({}) is None
    assert _rule({}, ["front"]) == "landing"
    assert _rule({}, ["down"]) == "landing"
    assert _rule({"left": 5.0}) == "right"  # turn away from a close side
    assert _rule({"right": 5.0}) == "left"
    assert _rule({}, ["left"]) == "left"  # toward the target
    assert _rule({}, ["right"]) == "right"
    assert _rule({"right": 5.0}, ["right"]) == "left"  # safety first
    assert _rule({"down": 4.0}) == "take off"
    assert _rule({"front": 8.0}, side=-1.0) == "right"
    assert _rule({"front": 8.0}, side=1.0) == "left"
    assert _rule({"front": 8.0, "down": 4.0}) == "take off"
    assert _rule({"front": 12.0}) is None


def test_help_triggers_and_defaults():
    d = np.full((4, 5), 50.0)
    d[1, 0] = 9.0  # front closer than 10 m
    tv = np.zeros((4, 5), bool)
    tv[2, 3] = True
    dev = np.array([0.0, 0.0, 0.0, 15.0])
    assert help_triggered(d, tv).tolist() == [False, True, True, False]
    assert help_triggered(d, tv, dev).tolist() == [False, True, True, True]
    assert [HINT_WORDS[i] for i in default_hint(np.array([0, 19, 20, 100]))] == [
        "take off",
        "take off",
        "cruise",
        "cruise",
    ]
    ref, n = pad_paths([_line([0, 0, 0], [1, 0, 0], 10)])
    assert reference_deviation(np.array([[3.0, 4.0, 0.0]]), ref, n)[0] == 4.0


def _random_paths(rng, b):
    """Smooth 1 m paths, random walks, loops that come back, and tiny paths."""
    out = []
    for k in range(b):
        kind = k % 4
        n = int(rng.integers(1, 300))
        if kind == 0:  # straight-ish dense path
            d = rng.normal(0, 1, 3)
            out.append(rng.normal(0, 50, 3) + np.arange(n)[:, None] * d / np.linalg.norm(d))
        elif kind == 1:  # random walk
            out.append(np.cumsum(rng.normal(0, 2, (n, 3)), axis=0))
        elif kind == 2:  # a loop passing near its own start
            t = np.linspace(0, 2 * np.pi * rng.uniform(1, 2.5), n)
            r = rng.uniform(5, 60)
            out.append(np.c_[r * np.cos(t), r * np.sin(t), np.linspace(5, 40, n)])
        else:  # repeated points (ties) and very short paths
            q = np.round(rng.normal(0, 5, (max(1, n // 30), 3)))
            out.append(np.repeat(q, rng.integers(1, 5), axis=0))
    return out


def test_reference_index_matches_brute_force():
    rng = np.random.default_rng(7)
    paths = _random_paths(rng, 240)
    ref, n = pad_paths(paths)
    index = ReferenceIndex(ref, n)
    for spread in (0.5, 5.0, 40.0, 400.0):
        # Poses near a random path point (on-track), plus far-off drones.
        pick = [rng.integers(0, len(q)) for q in paths]
        base = np.array([q[i] for q, i in zip(paths, pick, strict=True)])
        pos = base + rng.normal(0, spread, base.shape)
        pos[::7] = np.round(pos[::7])  # exact ties with the integer-valued paths
        yaw = rng.uniform(-np.pi, np.pi, len(pos))
        st = rng.integers(0, 40, len(pos))
        down = rng.uniform(0, 20, len(pos))
        want = reference_hint(pos, yaw, st, ref, n, down)
        got = reference_hint(pos, yaw, st, ref, n, down, index=index)
        assert np.array_equal(want, got), spread
        assert np.array_equal(
            reference_deviation(pos, ref, n), reference_deviation(pos, ref, n, index=index)
        )
        for dims in (2, 3):
            idx, dist = index.nearest(pos, dims)
            valid = np.arange(ref.shape[1])[None, :] < n[:, None]
            if dims == 2:
                full = np.hypot(ref[..., 0] - pos[:, None, 0], ref[..., 1] - pos[:, None, 1])
            else:
                full = np.linalg.norm(ref - pos[:, None, :], axis=2)
            full = np.where(valid, full, np.inf)
            assert np.array_equal(idx, np.argmin(full, axis=1))
            assert np.array_equal(dist, full.min(axis=1))


@settings(max_examples=40, deadline=None)
@given(hs.integers(0, 2**32 - 1), hs.integers(1, 6), hs.sampled_from([1, 2, 4, 16]))
def test_reference_index_property(seed, b, chunk):
    rng = np.random.default_rng(seed)
    ref, n = pad_paths(_random_paths(rng, b))
    index = ReferenceIndex(ref, n, chunk=chunk, candidates=int(rng.integers(1, 4)))
    pos = rng.normal(0, 30, (b, 3))
    yaw = rng.uniform(-np.pi, np.pi, b)
    steps = rng.integers(0, 12, b)
    assert np.array_equal(
        reference_hint(pos, yaw, steps, ref, n),
        reference_hint(pos, yaw, steps, ref, n, index=index),
    )
    assert np.array_equal(
        reference_deviation(pos, ref, n), reference_deviation(pos, ref, n, index=index)
    )
