"""Initialise a model from a checkpoint of *another* model where the architectures share parts.

The paper initialises NeuroKalman from TravelUAV: both build their measurement from the same
view, instruction and hint encoders of ``encoders.py`` (``views_enc``, ``text_enc``,
``hint_enc``). Transfer is by tensor name and shape within those shared parts: every encoder
tensor of the checkpoint whose name the new model also has is copied, everything else (heads,
recurrence, gain) keeps its fresh initialisation, and the new checkpoint records which tensors
came from where. A same-named tensor of another shape is an error naming it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file

from nkbench.errors import CheckpointError
from nkbench.models.checkpoint import WEIGHTS
from nkbench.models.core import NavModule

# The parts learned models share: the input encoders of encoders.py, by attribute name.
SHARED_PARTS = ("views_enc", "text_enc", "hint_enc")
# Config fields that shape those parts (InputConfig's, and the encoder widths).
SHARED_CONFIG = (
    "k",
    "n_views",
    "feature_dim",
    "vocab",
    "pos_scale",
    "wp_scale",
    "view_dim",
    "visual_dim",
    "text_embed",
    "text_dim",
    "hint_dim",
)


def shared_config(
    source: dict[str, Any], config_class: type, user: dict[str, Any]
) -> dict[str, Any]:
    """Config values the new model takes from the source checkpoint's config.

    The input sizes, the instruction vocabulary and the encoder widths come from the source, so
    the shared encoders have the shapes its weights need; values the user set explicitly win
    (and a shape they change is reported by :func:`transfer_weights`).
    """
    names = {f.name for f in dataclasses.fields(config_class)}
    return {k: v for k, v in source.items() if k in SHARED_CONFIG and k in names and k not in user}


def _shared_part(name: str) -> bool:
    return name.split(".", 1)[0] in SHARED_PARTS


def transfer_weights(model: NavModule, path: str | Path, source_model: str) -> dict[str, Any]:
    """Copy the tensors ``model`` shares (by name) with the checkpoint ``path``.

    Returns:
        The record kept in the new checkpoint's ``init_checkpoint``: the source model, the
        tensor names copied (each from the same name in the source) and those left fresh.

    Raises:
        CheckpointError: unreadable weights, no shared tensor, or the first shared name (in the
            new model's order) whose shape differs.
    """
    wpath = Path(path) / WEIGHTS
    if not wpath.is_file():
        raise CheckpointError(f"{path}: {WEIGHTS} is missing")
    try:
        state = load_file(str(wpath))
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"{wpath}: unreadable weights ({e})") from None
    own = model.state_dict()
    shared = [k for k in own if k in state and _shared_part(k)]
    if not shared:
        raise CheckpointError(
            f"{path}: a {source_model!r} checkpoint shares no encoder tensor "
            f"({', '.join(SHARED_PARTS)}) with model {model.name!r}"
        )
    for k in shared:
        if tuple(own[k].shape) != tuple(state[k].shape):
            raise CheckpointError(
                f"{path}: tensor {k} does not fit: {tuple(state[k].shape)} in the "
                f"{source_model!r} checkpoint, {tuple(own[k].shape)} in model {model.name!r}"
            )
    with torch.no_grad():
        new = dict(own)
        for k in shared:
            new[k] = state[k].to(own[k].dtype)
        model.load_state_dict(new, strict=True)
    return {
        "from_model": source_model,
        "tensors": {k: f"{source_model}:{k}" for k in shared},
        "fresh": [k for k in own if k not in shared],
    }
