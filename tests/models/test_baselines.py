"""Random, fixed, expert and the shared encoders."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.models import build_model
from nkbench.models.contract import synthetic_sequence_batch
from nkbench.models.encoders import fit_vocabulary, parse_yaw_degrees, pose_features, tokenize
from nkbench.replay import sequence_batch


def test_expert_reproduces_the_lookahead_labels(dataset):
    idx = dataset.episodes("train")["episode_index"].tolist()[:8]
    batch = sequence_batch(dataset.load_batch(idx))
    model = build_model("expert", dataset=dataset)
    out = model.forward_sequence(batch)
    err = (out.waypoints - batch.lookahead).norm(dim=-1)[batch.mask]
    assert float(err.mean()) < 0.5
    # It stops at the end of each episode, not before the last few metres.
    stop = out.stop_logit > 0
    last = batch.mask.sum(1) - 1
    assert bool(stop[torch.arange(len(idx)), last].all())
    assert not bool(stop[:, :2].any())


def test_random_is_seeded_and_batch_independent():
    batch = synthetic_sequence_batch(b=3, t=5, seed=4)
    model = build_model("random")
    a = model.forward_sequence(batch).waypoints
    batch.context.seed = 5
    b = model.forward_sequence(batch).waypoints
    assert not torch.allclose(a, b)
    norms = a.norm(dim=-1)
    assert torch.allclose(norms[..., 0], torch.full_like(norms[..., 0], 2.0), atol=0.6)


def test_fixed_climbs_then_flies_the_stated_yaw():
    model = build_model("fixed", {"climb_m": 10.0, "stop_distance_m": 50.0})
    batch = synthetic_sequence_batch(
        b=1, t=2, instructions=["The target is at a yaw angle of 90 degrees from you."]
    )
    start = batch.context.start_position[0].float()
    batch.position[0, 0] = start
    batch.position[0, 1] = start + torch.tensor([0.0, 0.0, 10.0])
    batch.yaw[0, :] = batch.context.start_yaw[0]
    out = model.forward_sequence(batch)
    first, second = out.waypoints[0, 0], out.waypoints[0, 1]
    assert torch.allclose(first[:, :2], torch.zeros(7, 2)) and first[-1, 2] > 0  # climb
    # 90 degrees to the right of the start heading = -y in the heading frame.
    direction = second[-1, :2] / second[-1, :2].norm()
    assert torch.allclose(direction, torch.tensor([0.0, -1.0]), atol=1e-5)
    assert (out.stop_logit < 0).all()
    # Past the stop distance it stops and then holds position.
    batch.position[0, 1] = start + torch.tensor([0.0, -60.0, 10.0])
    out = model.forward_sequence(batch)
    assert out.stop_logit[0, 1] > 0 and torch.equal(out.waypoints[0, 1], torch.zeros(7, 3))


def test_fixed_fits_its_constants_from_training_data(dataset):
    cfg = build_model("fixed", dataset=dataset).config
    assert 0 < cfg.climb_m < 20 and cfg.stop_distance_m > 30


def test_tokenizer_and_angle_parser():
    text = "The target is at a yaw angle of -35.5 degrees from you. A red car."
    assert parse_yaw_degrees(text) == -35.5
    assert parse_yaw_degrees("no angle here") is None
    assert parse_yaw_degrees("Turn left about 35 degrees and head to the left.") == -35.0
    assert parse_yaw_degrees("Turn right about 120 degrees.") == 120.0
    assert parse_yaw_degrees("It lies to your left, -80.5 degrees from your heading") == -80.5
    assert tokenize("Go 20 m LEFT.") == ["go", "<num>", "m", "left"]
    vocab = fit_vocabulary([text, "fly left"])
    assert vocab[:3] == ["<pad>", "<unk>", "<num>"] and "left" in vocab


@settings(max_examples=25, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-math.pi, math.pi))
def test_pose_features_do_not_depend_on_the_map_origin_or_start_heading(dx, dy, rot):
    g = np.random.default_rng(0)
    pos = torch.as_tensor(g.normal(0, 50, (2, 6, 3)), dtype=torch.float64)
    yaw = torch.as_tensor(g.uniform(-3, 3, (2, 6)), dtype=torch.float32)
    start, start_yaw = pos[:, 0], yaw[:, 0]
    angle = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    prev = torch.zeros(2, 6, 3)
    base = pose_features(pos, yaw, prev, start, start_yaw, angle, 50.0, 10.0)
    c, s = math.cos(rot), math.sin(rot)
    rot_m = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    moved = pos @ rot_m.T + torch.tensor([dx, dy, 0.0], dtype=torch.float64)
    yaw2 = yaw + rot
    other = pose_features(moved, yaw2, prev, moved[:, 0], yaw2[:, 0], angle, 50.0, 10.0)
    assert torch.allclose(base, other, atol=1e-4)
