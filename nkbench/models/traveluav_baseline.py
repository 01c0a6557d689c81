"""[traveluav] The step-wise, memoryless baseline (TravelUAV's waypoint policy at small width).

Each decision sees only the CURRENT views, the instruction, the assistant hint, the position
and the previous displacement: no recurrence and no memory, so its notion of where it is comes
from the position input alone (dead reckoning when localisation drifts).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from nkbench.models.base import (
    MODELS,
    Action,
    EpisodeContext,
    Observation,
    SequenceBatch,
    SequenceOutput,
    State,
)
from nkbench.models.core import NavModule
from nkbench.models.encoders import (
    POSE_FEATURES,
    BagOfWords,
    HintEmbedding,
    InputConfig,
    ViewEncoder,
    mlp,
    pose_features,
)


@dataclass
class TravelUAVConfig(InputConfig):
    """Widths of the step-wise baseline."""

    view_dim: int = 32
    visual_dim: int = 96
    text_embed: int = 32
    text_dim: int = 64
    hint_dim: int = 16
    hidden: int = 128


@MODELS.register("traveluav", "TravelUAV step-wise baseline: current observation only, no memory")
class TravelUAV(NavModule):
    """Memoryless waypoint regressor over the current observation."""

    name = "traveluav"
    config_class = TravelUAVConfig
    default_train_steps = 1200

    def __init__(self, config: TravelUAVConfig) -> None:
        super().__init__(config)
        c = config
        self.views_enc = ViewEncoder(c.n_views, c.feature_dim, c.view_dim, c.visual_dim)
        self.text_enc = BagOfWords(len(c.vocab), c.text_embed, c.text_dim)
        self.hint_enc = HintEmbedding(c.hint_dim)
        n_in = c.visual_dim + c.text_dim + c.hint_dim + POSE_FEATURES
        self.body = mlp([n_in, c.hidden, c.hidden], last_act=True)
        self.wp_head = torch.nn.Linear(c.hidden, c.k * 3)
        self.stop_head = torch.nn.Linear(c.hidden, 1)

    def init_state(self, context: EpisodeContext) -> State:
        ep = self.episode_inputs(context)
        ep["text"] = self.text_enc(ep["tokens"], ep["token_mask"], ep["angle"])
        return ep

    def _decide(self, views, position, yaw, hint, prev_wp, state: State, lead):
        c = self.config
        pose = pose_features(
            position,
            yaw,
            prev_wp,
            state["start_position"],
            state["start_yaw"],
            state["angle"],
            c.pos_scale,
            c.wp_scale,
        )
        text = state["text"]
        if len(lead) == 2:
            text = text[:, None].expand(*lead, text.shape[-1])
        x = torch.cat([self.views_enc(views, lead), text, self.hint_enc(hint), pose], dim=-1)
        h = self.body(x)
        wp = self.wp_head(h).view(*lead, c.k, 3) * c.wp_scale
        return wp, self.stop_head(h).squeeze(-1)

    def step(self, obs: Observation, state: State) -> tuple[Action, State, dict[str, torch.Tensor]]:
        lead = (obs.position.shape[0],)
        dev = self.device
        wp, stop = self._decide(
            None if obs.views is None else obs.views.to(dev),
            obs.position.to(dev),
            obs.yaw.to(dev),
            obs.hint.to(dev),
            obs.prev_waypoint.to(dev),
            state,
            lead,
        )
        return Action(wp, stop), state, {}

    def forward_sequence(self, batch: SequenceBatch) -> SequenceOutput:
        """The real (masked-in) steps only, as one flat batch; padding gets zeros.

        The model is memoryless, so each step is independent: gathering the real steps of
        all episodes skips the padding (a third to a half of a batch of whole episodes).
        Outputs on real steps equal ``forward_sequence_reference`` within float rounding.
        """
        self._check_batch(batch)
        state = self.init_state(batch.context)
        b, t = batch.position.shape[:2]
        rows = batch.mask.reshape(-1).nonzero().squeeze(1)
        ep = torch.div(rows, t, rounding_mode="floor")
        flat = {k: state[k].index_select(0, ep) for k in ("start_position", "start_yaw", "angle")}
        flat["text"] = state["text"].index_select(0, ep)

        def pick(x):
            return None if x is None else x.reshape(b * t, *x.shape[2:]).index_select(0, rows)

        wp_n, stop_n = self._decide(
            pick(batch.views),
            pick(batch.position),
            pick(batch.yaw),
            pick(batch.hint),
            pick(batch.prev_waypoint),
            flat,
            (len(rows),),
        )
        wp = wp_n.new_zeros(b * t, *wp_n.shape[1:]).index_copy(0, rows, wp_n)
        stop = stop_n.new_zeros(b * t).index_copy(0, rows, stop_n)
        return SequenceOutput(wp.view(b, t, *wp_n.shape[1:]), stop.view(b, t))

    def forward_sequence_reference(self, batch: SequenceBatch) -> SequenceOutput:
        """Every (B, T) step, padding included, as ``step`` computes each."""
        self._check_batch(batch)
        state = self.init_state(batch.context)
        lead = tuple(batch.position.shape[:2])
        wp, stop = self._decide(
            batch.views, batch.position, batch.yaw, batch.hint, batch.prev_waypoint, state, lead
        )
        return SequenceOutput(wp, stop)
