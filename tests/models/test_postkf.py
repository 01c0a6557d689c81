"""Post-KF: equal to filterpy's KalmanFilter on the same inputs within 1e-9."""

from __future__ import annotations

import numpy as np
import torch
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from nkbench.models import build_model
from nkbench.models.contract import synthetic_sequence_batch
from nkbench.models.core import heading_to_world
from nkbench.models.postkf import (
    GainTable,
    cv_matrices,
    kf_gain_table,
    kf_predict,
    kf_step_gain,
    kf_update,
)


def test_q_is_filterpys_discrete_white_noise():
    _, _, q, _ = cv_matrices(0.7, 2.5, 1.0)
    # filterpy orders the state per axis (x, vx, y, vy, z, vz); ours is (x, y, z, vx, vy, vz).
    fq = Q_discrete_white_noise(dim=2, dt=0.7, var=2.5, block_size=3)
    perm = [0, 2, 4, 1, 3, 5]
    assert np.allclose(q.numpy(), fq[np.ix_(perm, perm)], atol=1e-15)


def test_batched_filter_equals_filterpy():
    rng = np.random.default_rng(0)
    b, t = 3, 25
    f, h, q, r = cv_matrices(1.0, 4.0, 9.0)
    z = np.cumsum(rng.normal(0, 5, (b, t, 3)), axis=1)
    x = torch.zeros(b, 6, dtype=torch.float64)
    x[:, :3] = torch.as_tensor(z[:, 0])
    p0 = np.diag([9.0] * 3 + [100.0] * 3)
    p = torch.as_tensor(p0).expand(b, 6, 6).clone()
    refs = []
    for i in range(b):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z[i, 0], np.zeros(3)])[:, None]
        kf.P, kf.F, kf.H, kf.Q, kf.R = p0.copy(), f.numpy(), h.numpy(), q.numpy(), r.numpy()
        refs.append(kf)
    for k in range(1, t):
        x, p = kf_predict(x, p, f, q)
        x, p = kf_update(x, p, torch.as_tensor(z[:, k]), h, r)
        for i, kf in enumerate(refs):
            kf.predict()
            kf.update(z[i, k][:, None])
            assert np.abs(x[i].numpy() - kf.x[:, 0]).max() < 1e-9
            assert np.abs(p[i].numpy() - kf.P).max() < 1e-9


def test_wrapper_filters_the_commanded_anchor_like_filterpy():
    torch.manual_seed(0)
    model = build_model("postkf", {"inner": "traveluav", "anchor": 4}).eval()
    batch = synthetic_sequence_batch(b=2, t=10)
    with torch.no_grad():
        out = model.forward_sequence(batch)
    raw = out.aux["inner_waypoints"]
    yaw = batch.yaw.double()
    cmd = batch.position.double() + heading_to_world(raw[:, :, 4].double(), yaw)
    filt = batch.position.double() + heading_to_world(out.waypoints[:, :, 4].double(), yaw)
    c = model.config
    f, h, q, r = cv_matrices(c.dt, c.process_var, c.measurement_var)
    for i in range(2):
        n = int(batch.mask[i].sum())
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([cmd[i, 0].numpy(), np.zeros(3)])[:, None]
        kf.P = np.diag([c.initial_position_var] * 3 + [c.initial_velocity_var] * 3)
        kf.F, kf.H, kf.Q, kf.R = f.numpy(), h.numpy(), q.numpy(), r.numpy()
        expect = [kf.x[:3, 0].copy()]
        for k in range(1, n):
            kf.predict()
            kf.update(cmd[i, k].numpy()[:, None])
            expect.append(kf.x[:3, 0].copy())
        # float32 waypoints round the filtered point; the filter itself is float64.
        assert np.abs(filt[i, :n].numpy() - np.stack(expect)).max() < 1e-3
    # The first decision passes through; the nearest waypoint moves least.
    assert torch.allclose(out.waypoints[:, 0], raw[:, 0], atol=1e-5)
    shift = (out.waypoints - raw).norm(dim=-1)[batch.mask]
    assert bool((shift[:, 0] <= shift[:, 4] + 1e-5).all())


def test_gain_table_is_the_covariance_recursion_and_the_state_update_is_exact():
    """The tabulated gains equal the per-episode (B, 6, 6) recursion's bit for bit, and so do
    the states: gains by update count, incl. episodes that skip decisions (inactive)."""
    rng = np.random.default_rng(1)
    b, t = 5, 30
    f, h, q, r = cv_matrices(0.7, 2.5, 3.0)
    p0 = torch.diag(torch.tensor([9.0] * 3 + [100.0] * 3, dtype=torch.float64))
    gains, covs = kf_gain_table(f, h, q, r, p0, t)
    z = torch.as_tensor(np.cumsum(rng.normal(0, 5, (b, t, 3)), axis=1))
    active = torch.as_tensor(rng.random((b, t)) > 0.3)
    x = torch.zeros(b, 6, dtype=torch.float64)
    x[:, :3] = z[:, 0]
    p = p0.expand(b, 6, 6).clone()
    xt, n = x.clone(), torch.zeros(b, dtype=torch.long)
    table = GainTable(f, h, q, r, p0)
    for k in range(1, t):
        xp, pp = kf_predict(x, p, f, q)
        pht = pp @ h.T
        gain = pht @ torch.linalg.inv(h @ pht + r)
        xu, pu = kf_update(xp, pp, z[:, k], h, r)
        a = active[:, k]
        assert torch.equal(gain[a], gains[n[a]])
        assert torch.equal(pu[a], covs[n[a] + 1])
        x = torch.where(a[:, None], xu, x)
        p = torch.where(a[:, None, None], pu, p)
        # Both update paths of the table: per-axis factors and the general product.
        fast = table.step(xt, z[:, k], n)
        general = kf_step_gain(xt, z[:, k], f, h, table(n))
        assert torch.equal(fast, general)
        xt = torch.where(a[:, None], fast, xt)
        n = n + a.long()
        assert torch.equal(xt, x)
    assert table.blocks is not None  # the per-axis path was the one tested


def test_gain_table_grows_like_one_long_run():
    f, h, q, r = cv_matrices(1.0, 4.0, 9.0)
    p0 = torch.diag(torch.tensor([9.0] * 3 + [100.0] * 3, dtype=torch.float64))
    table = GainTable(f, h, q, r, p0)
    table(torch.tensor([3]))
    table(torch.tensor([40, 0]))
    assert torch.equal(table.gains[:41], kf_gain_table(f, h, q, r, p0, 41)[0])
