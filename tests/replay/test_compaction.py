"""Closed-loop replay drops finished episodes from the stepped batch without changing results."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.models import EpisodeContext, build_model
from nkbench.replay import closed_loop
from nkbench.replay.closed_loop import COMPACT_AT, compact_rows
from nkbench.sim import KinematicSim, RenderProvider, RunTimeAssistant, SimConfig
from nkbench.sim.collision import SceneCollider
from nkbench.sim.localization import LocalizationConfig
from nkbench.world import FEATURE_DIM, VIEW_NAMES, RenderConfig, Scene, SceneSet

FIELDS = (
    "steps",
    "reason",
    "first_stop",
    "position",
    "est_position",
    "yaw",
    "waypoints",
    "stop_prob",
    "hint",
    "flown_points",
    "flown_yaw_points",
    "flown_counts",
    "final_position",
)


@settings(max_examples=200, deadline=None)
@given(
    b=st.integers(1, 400),
    data=st.data(),
    align=st.sampled_from([8, 64]),
)
def test_compact_rows_keeps_running_rows_and_the_tail(b, data, align):
    n = data.draw(st.integers(min(b, align), b))  # a stepped batch of n of the b rows
    active = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    keep = compact_rows(active, b, align)
    if keep is None:
        return
    tail = b % align
    assert np.all(np.diff(keep) > 0)  # ascending, no repeats
    assert set(np.nonzero(active)[0]) <= set(keep.tolist())  # every running row stays
    np.testing.assert_array_equal(keep[len(keep) - tail :], np.arange(n - tail, n))
    body = len(keep) - tail
    assert body >= align and body % align == 0
    assert len(keep) <= COMPACT_AT * n


def _scene(seed=0):
    rng = np.random.default_rng(seed)
    cells = 200  # 400 m at 2 m
    h = np.zeros((cells, cells), dtype=np.float32)
    for _ in range(25):
        i, j = rng.integers(0, cells - 15, 2)
        w, d = rng.integers(4, 15, 2)
        h[j : j + d, i : i + w] = rng.uniform(8, 50)
    m = 40
    return Scene(
        "compact",
        "city",
        np.array([-200.0, -200.0]),
        2.0,
        h,
        obj_position=np.column_stack([rng.uniform(-180, 180, (m, 2)), np.full(m, 1.0)]),
        obj_radius=np.full(m, 1.5, np.float32),
        obj_height=np.full(m, 2.0, np.float32),
        obj_category=["car"] * m,
        obj_color=["red"] * m,
        obj_size=["medium"] * m,
        obj_kind=["vehicle"] * m,
    )


def _run(model, b, level, loc, compact, spy=None, max_steps=40):
    scenes = SceneSet([_scene()])
    rng = np.random.default_rng(1)
    start = np.column_stack([rng.uniform(-120, 120, (b, 2)), np.full(b, 40.0)])
    ang = rng.uniform(-np.pi, np.pi, b)
    dist = rng.uniform(30, 120, b)
    target = start + np.column_stack([np.cos(ang) * dist, np.sin(ang) * dist, np.full(b, -39)])
    paths = [np.linspace(start[i], target[i] + [0, 0, 10], int(dist[i])) for i in range(b)]
    ctx = EpisodeContext(
        instructions=["fly to the medium red car"] * b,
        start_position=torch.as_tensor(start, dtype=torch.float32),
        start_yaw=torch.as_tensor(ang, dtype=torch.float32),
        episode_index=torch.arange(b),
        reference_paths=paths,
        target_positions=torch.as_tensor(target, dtype=torch.float32),
    )
    ids = np.zeros(b, dtype=np.int64)
    # The first stop ends an episode (and nothing else but collisions and max_steps).
    sim = KinematicSim(
        SimConfig(max_steps=max_steps, early_stop="end", no_progress_steps=0, min_motion_m=0.0),
        SceneCollider(scenes.stack, ids),
    )
    prov = RenderProvider(scenes, ids, np.arange(b) + 3, target, RenderConfig())
    if spy is not None:
        keep_rows = prov.keep_rows

        def counted(rows):
            spy.append(len(rows))
            keep_rows(rows)

        prov.keep_rows = counted
    asst = RunTimeAssistant(level, paths, list(VIEW_NAMES), target)
    return closed_loop(
        model,
        ctx,
        sim,
        prov,
        target,
        assistant=asst,
        localization=LocalizationConfig(mode=loc),
        stop_policy="model",
        seed=3,
        compact=compact,
    )


class _Scheduled:
    """A real model whose episodes stop at a decision drawn per row (varied endings)."""

    k = 7

    def __init__(self, name, max_steps):
        torch.manual_seed(0)
        cfg = {"n_views": len(VIEW_NAMES), "feature_dim": FEATURE_DIM}
        self.inner = build_model(name, cfg).eval()
        self.max_steps = max_steps

    def init_state(self, context):
        ends = torch.remainder(context.episode_index * 7919, self.max_steps + self.max_steps // 5)
        return {"inner": self.inner.init_state(context), "end": ends}

    def select_state(self, state, rows):
        return {"inner": self.inner.select_state(state["inner"], rows), "end": state["end"][rows]}

    def step(self, obs, state):
        action, inner, diag = self.inner.step(obs, state["inner"])
        # Add the inner stop logit so the model's output still flows into the result.
        stop = torch.where(obs.step >= state["end"], 10.0, -10.0) + 1e-3 * action.stop_logit
        return type(action)(action.waypoints, stop), {**state, "inner": inner}, diag


def _assert_same(a, b):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f
    assert a.diag.keys() == b.diag.keys()
    for d in a.diag:
        assert np.array_equal(a.diag[d], b.diag[d], equal_nan=True), d
    assert len(a.commanded) == len(b.commanded)
    assert all(np.array_equal(p, q) for p, q in zip(a.commanded, b.commanded, strict=True))


@pytest.mark.parametrize(
    ("name", "b", "level", "loc"),
    [("neurokalman", 150, "L1", "gps"), ("cma", 150, "L2", "odometry")],
)
def test_compacted_batch_gives_the_same_results(name, b, level, loc):
    model = _Scheduled(name, 40)
    whole = _run(model, b, level, loc, compact=False)
    sizes: list[int] = []
    part = _run(model, b, level, loc, compact=True, spy=sizes)
    assert len(set(whole.steps.tolist())) > 5  # episodes end at many different decisions
    assert sizes and min(sizes) < 0.6 * b  # the stepped batch did shrink
    _assert_same(whole, part)
    # Model outputs are recorded for the decisions a row took only.
    after = np.arange(len(part.stop_prob))[:, None] >= part.steps[None, :]
    assert np.isnan(part.stop_prob[after]).all() and np.isfinite(part.stop_prob[~after]).all()


class _LayerFirstState:
    """A model whose state keeps the batch on dimension 1 without saying so."""

    k = 7

    def __init__(self):
        torch.manual_seed(0)
        cfg = {"n_views": len(VIEW_NAMES), "feature_dim": FEATURE_DIM}
        self.inner = build_model("traveluav", cfg).eval()
        self.selects = 0

    def init_state(self, context):
        return {"inner": self.inner.init_state(context), "h": torch.zeros(1, len(context), 4)}

    def select_state(self, state, rows):
        from nkbench.models.core import NavModule

        self.selects += 1
        return NavModule.select_state(self, state, rows)  # the generic form: it refuses

    def step(self, obs, state):
        action, inner, diag = self.inner.step(obs, state["inner"])
        b = obs.position.shape[0]
        stop = action.stop_logit + torch.linspace(-3.0, 3.0, b)
        return type(action)(action.waypoints, stop), {**state, "inner": inner}, diag


def test_state_without_a_leading_batch_keeps_the_whole_batch():
    model = _LayerFirstState()
    whole = _run(model, 200, "L1", "gps", compact=False)
    sizes: list[int] = []
    part = _run(model, 200, "L1", "gps", compact=True, spy=sizes)
    assert model.selects >= 1 and not sizes  # tried once, then stepped every row
    _assert_same(whole, part)
