"""Teacher-forced and closed-loop engines."""

import numpy as np
import pytest
import torch

from nkbench.dataset import Dataset
from nkbench.models import Action, SequenceOutput, build_model
from nkbench.replay import closed_loop, context_of, teacher_forced
from nkbench.sim import KinematicSim, RenderProvider, RunTimeAssistant, SimConfig
from nkbench.sim.collision import SceneCollider
from nkbench.world import SceneSet


class ZeroModel:
    """Stand-in network: always commands zero waypoints, never stops."""

    name = "zero"
    privileged = False
    k = 7

    def init_state(self, context):
        return {"n": torch.zeros(len(context))}

    def step(self, obs, state):
        b = obs.position.shape[0]
        return Action(torch.zeros(b, 7, 3), torch.full((b,), -5.0)), state, {}

    def forward_sequence(self, batch):
        b, t = batch.position.shape[:2]
        return SequenceOutput(torch.zeros(b, t, 7, 3), torch.full((b, t), -5.0))


@pytest.fixture(scope="module")
def batch(scene_ds):
    ds = Dataset(scene_ds)
    return ds, ds.load_batch(ds.episodes("test_seen")["episode_index"].tolist())


def test_teacher_forced_errors_by_hand(batch):
    ds, b = batch
    res = teacher_forced(ZeroModel(), b)
    norms = np.linalg.norm(b.lookahead.astype(np.float64), axis=-1)  # (B, T, K)
    for i in range(len(b)):
        n = b.lengths[i]
        assert res.ade[i] == pytest.approx(norms[i, :n].mean())
        assert res.fde[i] == pytest.approx(norms[i, :n, -1].mean())
    assert np.isnan(res.waypoint_error[~b.mask]).all()


def test_teacher_forced_step_equals_forward_sequence(batch):
    ds, b = batch
    torch.manual_seed(0)
    model = build_model("traveluav", dataset=ds).eval()
    seq = teacher_forced(model, b)
    stp = teacher_forced(model, b, use_step=True)
    np.testing.assert_allclose(seq.ade, stp.ade, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(seq.waypoints[b.mask], stp.waypoints[b.mask], rtol=1e-4, atol=1e-4)


def _closed(ds, b, rows, cfg=None):
    sub_idx = [int(b.episode_index[r]) for r in rows]
    sb = ds.load_batch(sub_idx)
    ctx = context_of(sb)
    tg = ctx.target_positions.numpy().astype(np.float64)
    scenes = SceneSet.from_dataset(ds)
    stack = scenes.stack
    srows = stack.index_of(sb.meta["scene_id"].astype(str).to_numpy())
    sim = KinematicSim(cfg or SimConfig(), SceneCollider(stack, srows))
    prov = RenderProvider(
        scenes, sb.meta["scene_id"].to_numpy(), sb.meta["render_seed"].to_numpy(), tg, None
    )
    asst = RunTimeAssistant("L1", sb.reference_paths, ds.view_names, tg)
    return sb, prov, closed_loop(build_model("expert"), ctx, sim, prov, tg, assistant=asst, seed=5)


def test_closed_loop_batch_equals_single_episodes(batch):
    ds, b = batch
    _, _, full = _closed(ds, b, list(range(len(b))))
    for r in (0, len(b) - 1):
        _, _, one = _closed(ds, b, [r])
        n = one.steps[0]
        assert full.steps[r] == n
        np.testing.assert_array_equal(full.position[:n, r], one.position[:n, 0])
        np.testing.assert_array_equal(full.executed_path(r), one.executed_path(0))


def test_finished_episodes_stop_changing(batch):
    ds, b = batch
    _, _, res = _closed(ds, b, list(range(len(b))))
    assert len(set(res.steps.tolist())) > 1  # episodes end at different decisions
    for r in range(len(b)):
        n = res.steps[r]
        assert all(len(f) == 0 for f in res.flown[r][n:])
        np.testing.assert_allclose(res.executed_path(r)[-1], res.final_position[r])
        assert np.isfinite(res.stop_prob[:n, r]).all()


def test_rendered_observation_at_expert_pose_equals_dataset(batch):
    ds, b = batch
    sb, prov, _ = _closed(ds, b, list(range(len(b))))
    for t in (0, 3):
        ok = sb.mask[:, t]
        v = prov.observe(sb.positions[:, t], sb.yaw[:, t], np.full(len(sb), t))
        np.testing.assert_array_equal(v.features[ok], sb.features[ok, t])
