"""The training loss of a batch: waypoint L1 against the lookahead labels, the stop BCE and
NeuroKalman's auxiliary prior / measurement L1, over the masked steps (or, for a model that
packs its real steps, over those alone with the same value)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nkbench.models import SequenceBatch, SequenceOutput
from nkbench.models.base import RealSteps
from nkbench.train.config import TrainConfig

AUX_WAYPOINT_KEYS = ("prior_waypoints", "measurement_waypoints")


def sequence_loss(
    out: SequenceOutput, batch: SequenceBatch, cfg: TrainConfig
) -> dict[str, torch.Tensor]:
    """The training loss and its parts (means over real steps).

    A model's own training term (``out.aux["extra_loss"]``, a scalar: NeuroKalman's sigma
    calibration) is added to the loss and reported as ``extra_loss``.
    """
    parts = _sequence_loss(out, batch, cfg)
    extra = out.aux.get("extra_loss")
    if extra is not None:
        parts = {**parts, "loss": parts["loss"] + extra, "extra_loss": extra}
    return parts


def _sequence_loss(
    out: SequenceOutput, batch: SequenceBatch, cfg: TrainConfig
) -> dict[str, torch.Tensor]:
    real = out.real
    if (
        real is not None
        and "inner_waypoints" not in out.aux
        and all(k in real.aux for k in AUX_WAYPOINT_KEYS if k in out.aux)
    ):
        return _real_steps_loss(real, batch, cfg)
    m = batch.mask
    wp = out.aux.get("inner_waypoints", out.waypoints)  # wrappers train their inner model
    target = batch.lookahead
    wp_l1 = (wp - target).abs()[m].mean()
    pos_w = torch.tensor(cfg.stop_pos_weight, device=wp.device)
    stop = F.binary_cross_entropy_with_logits(
        out.stop_logit[m], batch.stop[m].float(), pos_weight=pos_w
    )
    aux = torch.zeros((), device=wp.device)
    for key in AUX_WAYPOINT_KEYS:
        if key in out.aux:
            aux = aux + (out.aux[key] - target).abs()[m].mean()
    loss = wp_l1 + cfg.stop_weight * stop + cfg.aux_weight * aux
    ade = (wp - target).norm(dim=-1)[m].mean()
    return {"loss": loss, "wp_l1": wp_l1, "stop_bce": stop, "aux_l1": aux, "ade": ade}


def _real_steps_loss(
    real: RealSteps, batch: SequenceBatch, cfg: TrainConfig
) -> dict[str, torch.Tensor]:
    """``sequence_loss`` on a form's flat real-step rows: the same means over the same steps
    (summed in another order), with the labels gathered to those rows instead of boolean
    masks over the padded (B, T) tensors, and a hand-written backward (:class:`_RealLoss`)."""
    target = batch.lookahead.reshape(-1, *batch.lookahead.shape[2:]).index_select(0, real.index)
    label = batch.stop.reshape(-1).index_select(0, real.index).float()
    aux = [real.aux[k] for k in AUX_WAYPOINT_KEYS if k in real.aux]
    weights = (float(cfg.stop_pos_weight), float(cfg.stop_weight), float(cfg.aux_weight))
    parts = _RealLoss.apply(real.waypoints, real.stop_logit, target, label, weights, *aux)
    return dict(zip(("loss", "wp_l1", "stop_bce", "aux_l1", "ade"), parts, strict=True))


class _RealLoss(torch.autograd.Function):
    """The loss and its parts on flat rows; only the loss is differentiated, by the chain
    rule of L1 (sign / count) and of torch's BCE-with-logits with a positive weight."""

    @staticmethod
    def forward(ctx, wp, stop_logit, target, label, weights, *aux):  # type: ignore[override]
        pos_weight, stop_weight, aux_weight = weights
        diff = wp - target
        wp_l1 = diff.abs().mean()
        pos_w = torch.tensor(pos_weight, device=wp.device)
        stop = F.binary_cross_entropy_with_logits(stop_logit, label, pos_weight=pos_w)
        aux_diffs = [a - target for a in aux]
        loss = wp_l1 + stop_weight * stop
        aux_l1 = torch.zeros((), device=wp.device)
        if aux_diffs:
            for d in aux_diffs:
                aux_l1 = aux_l1 + d.abs().mean()
            loss = loss + aux_weight * aux_l1
        sq = diff.square().view(-1, 3)  # the norm over the last 3 as slices: faster on CPU
        ade = (sq[:, 0] + sq[:, 1] + sq[:, 2]).sqrt().mean()
        ctx.save_for_backward(diff, stop_logit, label, *aux_diffs)
        ctx.weights = weights
        ctx.mark_non_differentiable(wp_l1, stop, aux_l1, ade)
        return loss, wp_l1, stop, aux_l1, ade

    @staticmethod
    def backward(ctx, g, *_unused):  # type: ignore[override]
        diff, stop_logit, label, *aux_diffs = ctx.saved_tensors
        pos_weight, stop_weight, aux_weight = ctx.weights
        d_wp = torch.sgn(diff).mul_(g / diff.numel())  # sgn: sign's faster twin on CPU
        t = label * pos_weight
        d_stop = ((t + 1 - label) * torch.sigmoid(stop_logit) - t).mul_(
            g * stop_weight / stop_logit.numel()
        )
        d_aux = [torch.sgn(d).mul_(g * aux_weight / d.numel()) for d in aux_diffs]
        return d_wp, d_stop, None, None, None, *d_aux
