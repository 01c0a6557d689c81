"""Hint cases from shared TRAVELUAV.md (UAV-Need-Help assistant), in ENU."""

from __future__ import annotations

import numpy as np

from nkbench.spec import HINT_WORDS
from nkbench.world.assistant import (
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
