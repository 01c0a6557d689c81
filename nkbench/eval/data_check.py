"""Does a checkpoint's training data match the dataset it is evaluated on?

``nkbench eval --checkpoint`` compares the training data's layout (lookahead K, waypoints flown
per decision, lookahead spacing, view names, channels and feature size; recorded in the
checkpoint, ``nkbench.dataset.layout``) and the model's vocabulary with the dataset and split
it is given. A mismatch is refused in one line that says what differs, unless
``--allow-mismatch``; either way ``run.json`` records the result under ``compatibility``.
"""

from __future__ import annotations

from typing import Any

from nkbench.dataset import Dataset
from nkbench.dataset.layout import data_layout, layout_differences
from nkbench.errors import EvalError

# Below this share of the split's instruction words in the model's vocabulary the
# instructions are of another kind (language, template) than the model was trained on.
MIN_VOCAB_COVERAGE = 0.5


def trained_layout(info: dict[str, Any], config: dict[str, Any]) -> dict[str, Any]:
    """The training layout of a checkpoint (``checkpoint_info``), falling back to the model
    config's fields for checkpoints written before the layout was recorded."""
    layout = (info.get("data") or {}).get("layout")
    if layout:
        return layout
    views = None
    if config.get("feature_dim") is not None and config.get("n_views") is not None:
        views = {"names": None, "feature_dim": config["feature_dim"], "channels": None}
    return {"k": config.get("k"), "spacing_m": config.get("spacing_m"), "views": views}


def vocabulary_coverage(vocab: list[str], instructions: list[str]) -> tuple[int, int]:
    """(known, total) instruction words of ``instructions`` under ``vocab``."""
    from nkbench.models.encoders import tokenize

    known_words = set(vocab)
    total = known = 0
    for text in instructions:
        for tok in tokenize(str(text or "")):
            total += 1
            known += tok in known_words
    return known, total


def compare(info: dict[str, Any], config: dict[str, Any], ds: Dataset, split: str) -> list[str]:
    """What differs between a checkpoint's training data and ``ds``'s split (empty: none)."""
    from nkbench.models.encoders import SPECIALS

    out = layout_differences(trained_layout(info, config), data_layout(ds.info))
    vocab = config.get("vocab")
    words = len(vocab) - len(SPECIALS) if isinstance(vocab, list) else 0
    if words > 0:
        texts = ds.episodes(split)["instruction"].astype(str).tolist()
        known, total = vocabulary_coverage(vocab, texts)
        if total == 0:
            out.append(
                f"vocabulary: the split has no instructions, the model learned {words} words"
            )
        elif known / total < MIN_VOCAB_COVERAGE:
            out.append(
                f"vocabulary: the model knows {100 * known / total:.0f}% of the split's "
                f"instruction words (needs {100 * MIN_VOCAB_COVERAGE:.0f}%)"
            )
    return out


def check(
    checkpoint: Any,
    info: dict[str, Any],
    config: dict[str, Any],
    ds: Dataset,
    split: str,
    allow: bool,
) -> dict[str, Any]:
    """The ``compatibility`` record of a run; raises EvalError on a mismatch unless ``allow``."""
    mismatches = compare(info, config, ds, split)
    if mismatches and not allow:
        raise EvalError(
            f"{checkpoint}: trained on data unlike {ds.root} ({split}): "
            + "; ".join(mismatches)
            + " (pass --allow-mismatch to evaluate anyway)"
        )
    return {"checked": True, "mismatches": mismatches, "allowed": bool(mismatches and allow)}
