"""NeuroKalman's config (widths and the paper's ablation knobs) and the words it uses; the
model is :mod:`nkbench.models.neurokalman`."""

from __future__ import annotations

from dataclasses import dataclass

from nkbench.config import knob, width
from nkbench.models.encoders import InputConfig

GAIN_MODES = ("learnable", "fixed")
# What sigma means. ``none``: the paper's reading, a confidence learnt only through the gain
# (no loss of its own). ``calibration``: the paper calls sigma "a confidence score
# representing the measurement uncertainty"; this gives it that meaning directly, a BCE that
# sigma predicts whether the measurement's own waypoints (the waypoint head on r_t) lie within
# ``sigma_radius_m`` (mean L2 over the K waypoints) of the label.
SIGMA_LOSSES = ("none", "calibration")


# Per-step diagnostics it reports (optional run_steps columns, data_specs/run_steps.json).
DIAGNOSTICS = ("gain_mean", "sigma", "memory_size", "memory_insert", "innovation_norm")


@dataclass
class NeuroKalmanConfig(InputConfig):
    """NeuroKalman widths and the paper's ablation knobs.

    Attributes:
        d: Size of the latent belief z (and of r, z~, K).
        gain: ``learnable`` (the gain network) or ``fixed`` (K = ``gain_value`` everywhere).
        gain_value: The fixed gain of the ablation (paper: 0.1, 0.5, 0.9).
        memory_size: Memory bank capacity M (paper default 10; 0 disables retrieval).
        memory_threshold: Insert f_t only when sigma_t exceeds this (paper 0.5).
        sigma_loss: ``none`` (the paper: no loss on sigma) or ``calibration`` (see
            :data:`SIGMA_LOSSES`).
        sigma_radius_m: Calibration: the measurement counts as good when its waypoints' mean
            L2 error is at most this (m; default one waypoint spacing of the synth benchmark).
        sigma_weight: Calibration: weight of the BCE in the training loss.
        test_gain: Evaluation only (None: off): K fixed to this value in ``step`` with the
            trained weights; 1 bypasses the prior (z_t = r_t), the reviewer's check of what
            the prior contributes. Not a training knob: training refuses it.
    """

    d: int = width(64)
    view_dim: int = width(32)
    visual_dim: int = width(64)
    text_embed: int = width(32)
    text_dim: int = width(64)
    hint_dim: int = width(16)
    hidden: int = width(128)
    gru_hidden: int = width(64)
    gain: str = knob("learnable", choices=GAIN_MODES)
    gain_value: float = knob(0.5, min=0.0, max=1.0)
    memory_size: int = knob(10, min=0, max=1000)
    memory_threshold: float = knob(0.5, min=-1.0, max=1e6)  # below 0: every step inserts
    sigma_loss: str = knob("none", choices=SIGMA_LOSSES)
    sigma_radius_m: float = knob(0.65, min=1e-6, max=1e3)
    sigma_weight: float = knob(0.2, min=0.0, max=1e3)
    test_gain: float | None = knob(None, min=0.0, max=1.0)
