"""The packed GRU and NeuroKalman's prior recursion: outputs and gradients equal autograd's
through torch's own modules, and their hand-written backward passes pass gradcheck."""

from __future__ import annotations

import pytest
import torch

from nkbench.models.neurokalman_prior import PriorRecursion
from nkbench.models.recurrence import _PackedGRU, pack_steps, packed_gru

LENGTHS = (3, 7, 1, 5, 7)


def _mask(lengths=LENGTHS, t=7):
    return torch.arange(t)[None, :] < torch.tensor(lengths)[:, None]


def test_pack_steps_lists_the_real_steps_time_major_longest_first():
    mask = _mask()
    steps = pack_steps(mask)
    assert not steps.dense
    assert steps.sizes == (5, 4, 4, 3, 3, 2, 2)
    assert steps.order.tolist() == [1, 4, 3, 0, 2]  # by length, ties in batch order
    b, t = mask.shape
    assert sorted(steps.index.tolist()) == sorted(mask.reshape(-1).nonzero().squeeze(1).tolist())
    assert steps.index[:5].tolist() == [r * t for r in (1, 4, 3, 0, 2)]
    x = torch.randn(b, t, 2)
    back = steps.unpack(steps.pick(x))
    assert torch.equal(back[mask], x[mask]) and not back[~mask].any()
    # Each packed step follows the same episode one step earlier.
    ep, tt = steps.index // t, steps.index % t
    prev = steps.previous
    n0 = steps.sizes[0]
    first = tt == 0
    assert torch.equal(prev[first], torch.arange(n0))
    later = prev[~first] - n0
    assert torch.equal(ep[later], ep[~first]) and torch.equal(tt[later], tt[~first] - 1)


def test_pack_steps_keeps_every_step_of_masks_with_gaps():
    mask = _mask()
    mask[1, 2] = False
    steps = pack_steps(mask)
    assert steps.dense and steps.sizes == (5,) * 7 and steps.order.tolist() == list(range(5))


@pytest.mark.parametrize("with_h0", [False, True])
def test_packed_gru_equals_nn_gru_on_the_real_steps(with_h0):
    torch.manual_seed(0)
    gru = torch.nn.GRU(6, 5, batch_first=True).double()
    mask = _mask()
    x = torch.randn(*mask.shape, 6, dtype=torch.double, requires_grad=True)
    h0 = torch.randn(1, mask.shape[0], 5, dtype=torch.double) if with_h0 else None
    want, _ = gru(x, h0)
    steps = pack_steps(mask)
    got = steps.unpack(packed_gru(gru, steps.pick(x), steps, h0))
    assert torch.allclose(got[mask], want[mask], atol=1e-12)
    w = torch.randn_like(want)
    params = [x, *gru.parameters()]
    g_want = torch.autograd.grad((want * w)[mask].sum(), params)
    g_got = torch.autograd.grad((got * w)[mask].sum(), params)
    for a, b in zip(g_got, g_want, strict=True):
        assert torch.allclose(a, b, atol=1e-12)


def test_packed_gru_backward_passes_gradcheck():
    torch.manual_seed(1)
    steps = pack_steps(_mask())
    n, hid = len(steps.index), 3
    args = (
        torch.randn(n, 3 * hid, dtype=torch.double, requires_grad=True),
        torch.randn(steps.sizes[0], hid, dtype=torch.double, requires_grad=True),
        torch.randn(3 * hid, hid, dtype=torch.double, requires_grad=True),
        torch.randn(3 * hid, dtype=torch.double, requires_grad=True),
    )
    assert torch.autograd.gradcheck(lambda *a: _PackedGRU.apply(*a, steps), args)


@pytest.mark.parametrize("learnable", [True, False])
def test_prior_recursion_backward_passes_gradcheck(learnable):
    torch.manual_seed(2)
    d, hid = 3, 4
    sizes = (4, 4, 3, 1)  # steps 1.. of episodes whose step 0 had 5 rows
    m = sum(sizes)

    def p(*shape):
        return torch.randn(*shape, dtype=torch.double, requires_grad=True)

    args = [
        p(m, d),  # r
        p(m, 3 * hid),  # gx
        p(m, d) if learnable else None,  # gain's sigma part
        p(5, d),  # z0
        p(5, hid),  # h0
        p(3 * hid, d),  # W_ih[:, :d]
        p(3 * hid, hid),
        p(3 * hid),
        p(d, hid),
        p(d),
        p(d, d),
        p(d),
        p(d, d) if learnable else None,  # gain innovation weights
    ]

    def f(*a):
        full = list(a)
        if not learnable:
            full.insert(2, None)
            full.append(None)
        return PriorRecursion.apply(*full, sizes, 0.3)

    inputs = [a for a in args if a is not None]
    assert torch.autograd.gradcheck(f, inputs)
