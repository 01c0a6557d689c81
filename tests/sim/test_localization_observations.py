"""Localisation noise, log-replay matching, the detector rule and the assistant levels."""

import numpy as np
import pytest

from nkbench.errors import EvalError
from nkbench.sim import (
    LocalizationConfig,
    Localizer,
    LogReplayProvider,
    RunTimeAssistant,
    Views,
    detector_stop,
    episode_rngs,
    level_support,
)
from nkbench.spec import HINT_WORDS
from nkbench.world import VIEW_NAMES


def _walk(loc, b, n, step=np.array([10.0, 0.0, 0.0])):
    true = np.zeros((b, 3))
    errs = []
    for _ in range(n):
        true = true + step
        loc.update(true, np.zeros(b), np.ones(b, dtype=bool))
        errs.append(np.linalg.norm(loc.est_position - true, axis=1))
    return np.array(errs)  # (n, b)


def test_gps_error_is_stationary_with_the_configured_sigma():
    b = 400
    cfg = LocalizationConfig(mode="gps", gps_sigma_m=2.0)
    loc = Localizer(cfg, np.zeros((b, 3)), np.zeros(b), episode_rngs(0, range(b)), 50)
    errs = _walk(loc, b, 30)
    # |N(0, 2 I_3)| has mean 2 * 1.596
    assert errs.mean() == pytest.approx(2.0 * 1.596, rel=0.05)
    assert errs[:10].mean() == pytest.approx(errs[-10:].mean(), rel=0.1)


def test_gps_error_is_correlated_between_decisions():
    b = 2000
    cfg = LocalizationConfig(mode="gps", gps_sigma_m=1.0, gps_correlation=0.9)
    loc = Localizer(cfg, np.zeros((b, 3)), np.zeros(b), episode_rngs(1, range(b)), 10)
    e0 = loc.est_position[:, 0].copy()
    loc.update(np.zeros((b, 3)), np.zeros(b), np.ones(b, dtype=bool))
    e1 = loc.est_position[:, 0]
    assert np.corrcoef(e0, e1)[0, 1] == pytest.approx(0.9, abs=0.03)
    assert e1.std() == pytest.approx(1.0, rel=0.06)


def test_odometry_starts_exact_and_drift_grows():
    b = 300
    loc = Localizer(
        LocalizationConfig(mode="odometry"),
        np.zeros((b, 3)),
        np.zeros(b),
        episode_rngs(0, range(b)),
        100,
    )
    np.testing.assert_array_equal(loc.est_position, np.zeros((b, 3)))
    errs = _walk(loc, b, 80)
    assert errs[5].mean() < errs[40].mean() < errs[79].mean()
    # inactive rows do not change
    before = loc.est_position.copy()
    loc.update(np.ones((b, 3)) * 5, np.zeros(b), np.zeros(b, dtype=bool))
    np.testing.assert_array_equal(loc.est_position, before)


def test_log_replay_picks_nearest_frame_by_position_and_heading():
    pos = np.array([[[0.0, 0, 10], [10, 0, 10], [10, 0, 10], [30, 0, 10]]])
    yaw = np.array([[0.0, 0.0, np.pi, 0.0]])
    feats = np.arange(4, dtype=np.float32).reshape(1, 4, 1, 1) * np.ones((1, 4, 5, 2), np.float32)
    prov = LogReplayProvider(
        pos,
        yaw,
        np.array([[True, True, True, False]]),
        feats,
        np.array([[100.0, 0, 0]]),
        list(VIEW_NAMES),
    )
    v = prov.observe(np.array([[11.0, 1.0, 10.0]]), np.array([3.0]), np.zeros(1, int))
    assert prov.last_index.tolist() == [2]  # same place, heading pi wins over heading 0
    assert v.features[0, 0, 0] == 2.0
    v = prov.observe(np.array([[29.0, 0.0, 10.0]]), np.array([0.0]), np.zeros(1, int))
    assert prov.last_index.tolist() == [1]  # the padded frame is never used
    assert v.min_depth is None and v.target_visible is None


def test_detector_needs_visibility_in_front_or_down_within_18m():
    names = list(VIEW_NAMES)
    vis = np.zeros((4, 5), dtype=bool)
    vis[0, names.index("front")] = True
    vis[1, names.index("down")] = True
    vis[2, names.index("rear")] = True
    vis[3, names.index("front")] = True
    views = Views(None, np.full((4, 5), 50.0), vis, np.zeros(4))
    pos = np.zeros((4, 3))
    tgt = np.array([[10.0, 0, 0], [0, 0, -17.9], [5, 0, 0], [18.1, 0, 0]])
    assert detector_stop(views, names, pos, tgt).tolist() == [True, True, False, False]
    no_vis = Views(None, None, None, np.zeros(4))
    assert detector_stop(no_vis, names, pos, tgt).tolist() == [True, True, True, False]


def _views(b, depth=50.0, visible=None):
    vis = np.zeros((b, 5), dtype=bool) if visible is None else visible
    return Views(None, np.full((b, 5), depth), vis, np.zeros(b))


def test_assistant_levels_when_and_which():
    names = list(VIEW_NAMES)
    ref = [np.column_stack([np.arange(0, 200.0), np.zeros(200), np.full(200, 20.0)])] * 3
    pos = np.array([[50.0, 0, 20], [50.0, 30, 20], [50.0, 0, 20]])  # row 1 is 30 m off
    yaw = np.zeros(3)
    step = np.full(3, 10)
    active = np.ones(3, dtype=bool)
    l1 = RunTimeAssistant("L1", ref, names).hints(step, pos, yaw, _views(3), active)
    assert (l1 >= 0).all()  # every step, from the reference
    l2a = RunTimeAssistant("L2", ref, names)
    l2, helped = l2a.hints_and_help(step, pos, yaw, _views(3), active)
    # On the reference, no danger: no help, so the fallback (step 10 < 20: take off).
    assert helped.tolist() == [False, True, False]
    assert l2[0] == l2[2] == HINT_WORDS.index("take off")
    assert l2[1] == l1[1]  # deviation triggers the reference hint
    late = RunTimeAssistant("L2", ref, names).hints(np.full(3, 25), pos, yaw, _views(3), active)
    assert late[0] == HINT_WORDS.index("cruise")  # the fallback after 20 steps
    vis = np.zeros((3, 5), dtype=bool)
    vis[2, names.index("front")] = True
    tgt = np.array([[300.0, 0, 0]] * 3)
    l3 = RunTimeAssistant("L3", ref, names, tgt).hints(
        step, pos, yaw, _views(3, visible=vis), active
    )
    # Deviation alone does not trigger L3 (no reference): the fallback.
    assert l3[0] == l3[1] == HINT_WORDS.index("take off")
    assert l3[2] == 4  # target ahead -> landing
    inactive = RunTimeAssistant("L1", ref, names).hints(
        step, pos, yaw, _views(3), np.zeros(3, dtype=bool)
    )
    assert (inactive == -1).all()
    with pytest.raises(EvalError):
        RunTimeAssistant("L2", ref, names).hints(
            step, pos, yaw, Views(None, None, None, np.zeros(3)), active
        )


def test_traveluav_code_forced_help():
    """TravelUAV's assist.py: help = forced or triggered, forced = not all(last 9 helps);
    after one unhelped step the next 9 are helped, so >= 9 of 10 steps get a hint."""
    names = list(VIEW_NAMES)
    ref = [np.column_stack([np.arange(0, 200.0), np.zeros(200), np.full(200, 20.0)])]
    pos = np.array([[50.0, 0, 20]])  # on the reference, nothing triggers
    a = RunTimeAssistant("L2", ref, names, variant="traveluav-code")
    helps = []
    for t in range(40):
        _, h = a.hints_and_help(np.array([t]), pos, np.zeros(1), _views(1), np.ones(1, bool))
        helps.append(bool(h[0]))
    # Step 0: empty history, not forced, not triggered; then 9 forced; then a free step...
    assert helps[:11] == [False] + [True] * 9 + [False]
    assert sum(helps) == 36
    paper = RunTimeAssistant("L2", ref, names)
    _, h = paper.hints_and_help(np.array([1]), pos, np.zeros(1), _views(1), np.ones(1, bool))
    assert not h[0]
    with pytest.raises(EvalError):
        RunTimeAssistant("L2", ref, names, variant="sometimes")


def test_mixed_levels_match_single_levels():
    from nkbench.sim.assistant_levels import MixedLevelAssistant

    names = list(VIEW_NAMES)
    ref = [np.column_stack([np.arange(0, 200.0), np.zeros(200), np.full(200, 20.0)])] * 3
    pos = np.array([[50.0, 0, 20], [50.0, 30, 20], [50.0, 0, 20]])
    args = (np.full(3, 10), pos, np.zeros(3), _views(3), np.ones(3, bool))
    mixed = MixedLevelAssistant(["L1", "L2", "L3"], ref, names).hints(*args)
    for i, lv in enumerate(["L1", "L2", "L3"]):
        assert mixed[i] == RunTimeAssistant(lv, ref, names).hints(*args)[i]


def test_level_support():
    assert level_support("L1", has_scenes=False, has_hints=True, mode="teacher-forced") is None
    assert level_support("L1", has_scenes=False, has_hints=False, mode="teacher-forced") is None
    assert "scene geometry" in level_support(
        "L3", has_scenes=False, has_hints=True, mode="closed-loop"
    )
    assert level_support("L3", has_scenes=True, has_hints=False, mode="closed-loop") is None


def test_grouped_reference_rules_equal_one_padded_call():
    from nkbench.world import assistant_hints as rules

    rng = np.random.default_rng(0)
    b = 300
    paths = [np.cumsum(rng.normal(0, 1, (int(rng.integers(5, 400)), 3)), 0) for _ in range(b)]
    pos = np.array([p[int(rng.integers(0, len(p)))] for p in paths]) + rng.normal(0, 3, (b, 3))
    yaw = rng.uniform(-3, 3, b)
    step = rng.integers(0, 30, b)
    depth = rng.uniform(0, 60, (b, 5))
    views = Views(None, depth, np.zeros((b, 5), dtype=bool), np.zeros(b))
    names = list(VIEW_NAMES)
    pts, lengths = rules.pad_paths(paths)
    want = rules.reference_hint(pos, yaw, step, pts, lengths, depth[:, names.index("down")])
    asst = RunTimeAssistant("L1", paths, names)
    assert len(asst._groups) > 1
    got = asst.hints(step, pos, yaw, views, np.ones(b, dtype=bool))
    np.testing.assert_array_equal(got, want)
    dev = rules.reference_deviation(pos, pts, lengths)
    trig = rules.help_triggered(depth, views.target_visible, deviation_m=dev)
    got2 = RunTimeAssistant("L2", paths, names).hints(step, pos, yaw, views, np.ones(b, bool))
    np.testing.assert_array_equal(got2, np.where(trig, want, rules.default_hint(step)))
