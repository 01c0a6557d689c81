"""The model contract, over the WHOLE registry (a new model gets these checks for free)."""

from __future__ import annotations

import pytest
import torch

from nkbench.errors import RegistryError
from nkbench.models import MODELS, build_model, check_model, rollout_steps
from nkbench.models.contract import select_rows
from nkbench.replay import sequence_batch

ALL = MODELS.names()


def test_registry_lists_every_method():
    assert set(ALL) >= {"random", "fixed", "cma", "traveluav", "postkf", "neurokalman", "expert"}


def test_unknown_model_lists_known_names():
    with pytest.raises(RegistryError, match="available: .*neurokalman"):
        build_model("nope")


@pytest.fixture(scope="module")
def data_batch(dataset):
    idx = dataset.episodes("train")["episode_index"].tolist()[:5]
    return sequence_batch(dataset.load_batch(idx))


@pytest.mark.parametrize("name", ALL)
def test_contract_on_dataset(name, dataset, data_batch):
    torch.manual_seed(0)
    model = build_model(name, dataset=dataset)
    assert check_model(model, data_batch) == []


@pytest.mark.parametrize("name", ALL)
def test_contract_on_synthetic_batch(name):
    torch.manual_seed(0)
    assert check_model(build_model(name)) == []


@pytest.mark.parametrize("name", ALL)
def test_step_shapes_and_same_seed_same_model(name, dataset, data_batch):
    outs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = build_model(name, dataset=dataset).eval()
        with torch.no_grad():
            seq = rollout_steps(model, data_batch)
        outs.append(seq)
    b, t = data_batch.mask.shape
    assert outs[0].waypoints.shape == (b, t, dataset.k, 3)
    assert outs[0].stop_logit.shape == (b, t)
    assert torch.equal(outs[0].waypoints, outs[1].waypoints)


@pytest.mark.parametrize("name", ALL)
def test_padding_and_batch_order_do_not_matter(name, dataset, data_batch):
    torch.manual_seed(0)
    model = build_model(name, dataset=dataset).eval()
    rev = list(range(len(data_batch.mask)))[::-1]
    with torch.no_grad():
        a = model.forward_sequence(data_batch)
        b = model.forward_sequence(select_rows(data_batch, rev))
    m = data_batch.mask
    diff = (a.waypoints - b.waypoints.flip(0)).abs()[m].max()
    assert float(diff) < 1e-4


def test_check_model_catches_a_broken_model():
    """A model whose step disagrees with forward_sequence must be reported."""
    model = build_model("neurokalman")

    class Shifted(type(model)):
        def step(self, obs, state):
            action, state, diag = super().step(obs, state)
            action.waypoints = action.waypoints + 1.0
            return action, state, diag

    bad = Shifted(model.config)
    bad.load_state_dict(model.state_dict())
    assert any("step differs" in p for p in check_model(bad))


@pytest.mark.parametrize("name", ["neurokalman", "cma", "traveluav"])
def test_check_model_catches_a_wrong_select_state(name):
    """A select_state that keeps the wrong rows' state must be reported."""
    model = build_model(name)

    class Misplaced(type(model)):
        def select_state(self, state, rows):
            return super().select_state(state, rows.flip(0))

    bad = Misplaced(model.config)
    bad.load_state_dict(model.state_dict())
    assert any("select_state" in p for p in check_model(bad))
    assert not any("select_state" in p for p in check_model(model))
