"""NeuroKalman's prior recursion over packed steps as one autograd function with a
hand-written backward (training only; :mod:`nkbench.models.neurokalman` calls it)."""

from __future__ import annotations

import torch

from nkbench.models.recurrence import gru_grad_coefficients, previous_steps


class PriorRecursion(torch.autograd.Function):
    """Steps 1.. of the prior recursion over packed steps, with a hand-written backward.

    Per step (rows of the still-running episodes): h = GRUCell([z, x_w], h), z~ =
    prior_mlp(h), K = sigmoid(g + (r - z~) W_i^T) (or the fixed gain), z = z~ + K (r - z~).
    The forward keeps no graph; the backward walks the steps in reverse with about fifteen
    small ops each and forms every weight gradient as one product over all steps after the
    loop (autograd through the same loop records and replays some sixty nodes per step).
    """

    @staticmethod
    def forward(ctx, r, gx, g, z0, h0, w_z, w_hh, b_hh, w1, b1, w2, b2, w_i, sizes, gain):  # type: ignore[override]
        # r (M, d) measurements, gx (M, 3H) = x_w W_ih[:, d:]^T + b_ih, g (M, d) the gain's
        # sigma part (None: fixed gain ``gain``), all of steps 1.. packed; z0, h0 (n_0, .).
        ctx.set_materialize_grads(False)
        # Views of tensors that require grad carry autograd metadata even here; these do not.
        r, gx, z0, h0 = r.detach(), gx.detach(), z0.detach(), h0.detach()
        g = None if g is None else g.detach()
        hid = w_hh.shape[1]
        m = r.shape[0]
        gh = torch.empty(m, 3 * hid, dtype=r.dtype, device=r.device)
        gin = gx.clone()  # becomes [gi_r, gi_z, n]: the n gate overwrites its input part
        hs, a, zp, innov = (torch.empty_like(x) for x in (gh[:, :hid], r, r, r))
        k = torch.full_like(r, gain) if g is None else torch.empty_like(r)
        z = torch.empty_like(r)
        split = [x.split(sizes) for x in (r, gh, gin, hs, a, zp, innov, k, z)]
        r_s, gh_s, gin_s, hs_s, a_s, zp_s, innov_s, k_s, z_s = split
        rz_s = gh[:, : 2 * hid].split(sizes)
        r_gate, z_gate, ghn = (gh[:, i * hid : (i + 1) * hid].split(sizes) for i in range(3))
        gi_rz, n_s = gin[:, : 2 * hid].split(sizes), gin[:, 2 * hid :].split(sizes)
        g_s = None if g is None else g.split(sizes)
        wz_t, whh_t, w1_t, w2_t = w_z.t(), w_hh.t(), w1.t(), w2.t()
        wi_t = None if w_i is None else w_i.t()
        z_st, h_st = z0, h0
        for i, size in enumerate(sizes):
            if size != z_st.shape[0]:
                z_st, h_st = z_st[:size], h_st[:size]
            gin_s[i].addmm_(z_st, wz_t)
            torch.addmm(b_hh, h_st, whh_t, out=gh_s[i])
            rz_s[i].add_(gi_rz[i]).sigmoid_()
            n_s[i].addcmul_(r_gate[i], ghn[i]).tanh_()
            h_st = torch.lerp(n_s[i], h_st, z_gate[i], out=hs_s[i])
            torch.addmm(b1, h_st, w1_t, out=a_s[i]).relu_()
            torch.addmm(b2, a_s[i], w2_t, out=zp_s[i])
            torch.sub(r_s[i], zp_s[i], out=innov_s[i])
            if g_s is not None:
                torch.addmm(g_s[i], innov_s[i], wi_t, out=k_s[i]).sigmoid_()
            z_st = torch.addcmul(zp_s[i], k_s[i], innov_s[i], out=z_s[i])
        ctx.sizes, ctx.gain, ctx.learnable = sizes, gain, g is not None
        ctx.save_for_backward(z0, h0, w_z, w_hh, w1, w2, w_i, gh, gin, hs, a, innov, k, z)
        return z, zp, k

    @staticmethod
    def backward(ctx, d_z, d_zp, d_k):  # type: ignore[override]
        z0, h0, w_z, w_hh, w1, w2, w_i, gh, gin, hs, a, innov, k, z = ctx.saved_tensors
        sizes, learnable = ctx.sizes, ctx.learnable
        m, hid = hs.shape
        prev = previous_steps(sizes, z0.shape[0], hs.device)
        h_prev = torch.cat([h0, hs]).index_select(0, prev)
        z_prev = torch.cat([z0, z]).index_select(0, prev)
        r_g, z_g, ghn, nn_ = gh[:, :hid], gh[:, hid : 2 * hid], gh[:, 2 * hid :], gin[:, 2 * hid :]
        # GRU: d pre-activation = d h * a coefficient known before the loop; the input
        # side's n gate lacks the hidden side's factor r.
        c_gh, c_n = gru_grad_coefficients(r_g, z_g, nn_, ghn, h_prev)
        c_gi = c_gh.clone()
        c_gi[:, 2] = c_n
        relu_on = (a > 0).to(a.dtype)
        dz_all = torch.zeros_like(z) if d_z is None else d_z.clone()
        dh_all = torch.zeros_like(hs)
        d_z0, d_h0 = torch.zeros_like(z0), torch.zeros_like(h0)
        d_r, d_zp_all, d_pre1 = (torch.empty_like(z) for _ in range(3))
        d_u = torch.empty_like(z) if learnable else None
        d_gh, d_gi = torch.empty_like(c_gh), torch.empty_like(c_gh)
        sp = lambda x: x.split(sizes)  # noqa: E731
        dz_s, dh_s, dh3_s = sp(dz_all), sp(dh_all), sp(dh_all[:, None, :])
        r_s, zp_s, pre_s, on_s = sp(d_r), sp(d_zp_all), sp(d_pre1), sp(relu_on)
        innov_s, k_s, zg_s = sp(innov), sp(k), sp(z_g)
        cgh_s, cgi_s, dgh_s, dgi_s = sp(c_gh), sp(c_gi), sp(d_gh), sp(d_gi)
        dgh2_s, dgi2_s = sp(d_gh.view(m, 3 * hid)), sp(d_gi.view(m, 3 * hid))
        dk_s = None if d_k is None else sp(d_k)
        dzp_in = None if d_zp is None else sp(d_zp)
        if learnable:
            assert d_u is not None
            u_s, kk_s = sp(d_u), sp(k * (1 - k))
        for i in range(len(sizes) - 1, -1, -1):
            dz = dz_s[i]
            # z = z~ + K (r - z~), K = sigmoid(g + innovation W_i^T)
            if learnable:
                if dk_s is None:
                    torch.mul(dz, innov_s[i], out=u_s[i])
                else:
                    torch.addcmul(dk_s[i], dz, innov_s[i], out=u_s[i])
                u_s[i].mul_(kk_s[i])
                torch.mm(u_s[i], w_i, out=r_s[i]).addcmul_(dz, k_s[i])
            else:
                torch.mul(dz, k_s[i], out=r_s[i])
            if dzp_in is None:
                torch.sub(dz, r_s[i], out=zp_s[i])
            else:
                torch.add(dzp_in[i], dz, out=zp_s[i]).sub_(r_s[i])
            # z~ = relu(h W1^T + b1) W2^T + b2
            torch.mm(zp_s[i], w2, out=pre_s[i]).mul_(on_s[i])
            dh = dh_s[i].addmm_(pre_s[i], w1)
            torch.mul(dh3_s[i], cgh_s[i], out=dgh_s[i])
            torch.mul(dh3_s[i], cgi_s[i], out=dgi_s[i])
            # into the previous step's state (rows past n_i ended there)
            size = sizes[i]
            pz, ph = (dz_s[i - 1], dh_s[i - 1]) if i else (d_z0, d_h0)
            if pz.shape[0] != size:
                pz, ph = pz[:size], ph[:size]
            pz.addmm_(dgi2_s[i], w_z)
            ph.addcmul_(dh, zg_s[i]).addmm_(dgh2_s[i], w_hh)
        d_gi2, d_gh2 = d_gi.view(m, 3 * hid), d_gh.view(m, 3 * hid)
        return (
            d_r,
            d_gi2,
            d_u,
            d_z0,
            d_h0,
            d_gi2.t() @ z_prev,
            d_gh2.t() @ h_prev,
            d_gh2.sum(0),
            d_pre1.t() @ hs,
            d_pre1.sum(0),
            d_zp_all.t() @ a,
            d_zp_all.sum(0),
            None if d_u is None else d_u.t() @ innov,
            None,
            None,
        )
