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

# Below this share on both sides (the split's words the model knows, the model's words the
# dataset uses) the instructions are of another kind (language, template) than in training.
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


def vocabulary_used(vocab: list[str], instructions: list[str]) -> tuple[int, int]:
    """(used, words): how many of the model's own words (specials aside) ``instructions`` use."""
    from nkbench.models.encoders import SPECIALS, tokenize

    own = set(vocab) - set(SPECIALS)
    seen: set[str] = set()
    for text in instructions:
        seen.update(tokenize(str(text or "")))
    return len(own & seen), len(own)


def compare(info: dict[str, Any], config: dict[str, Any], ds: Dataset, split: str) -> list[str]:
    """What differs between a checkpoint's training data and ``ds``'s split (empty: none).

    The vocabulary differs when the instructions are of another kind: fewer than half of the
    split's instruction words are known to the model AND fewer than half of the model's words
    occur anywhere in the dataset. Either side alone is normal: a model trained on a small
    subset knows few of a test split's words (but all its words are the dataset's), a model
    trained on a bigger dataset has words a smaller one never uses (but knows its words).
    """
    out = layout_differences(trained_layout(info, config), data_layout(ds.info))
    vocab = config.get("vocab")
    if not isinstance(vocab, list):
        return out
    used, words = vocabulary_used(vocab, ds.episodes()["instruction"].astype(str).tolist())
    if words == 0:
        return out
    known, total = vocabulary_coverage(
        vocab, ds.episodes(split)["instruction"].astype(str).tolist()
    )
    if total == 0:
        out.append(f"vocabulary: the split has no instructions, the model learned {words} words")
    elif known / total < MIN_VOCAB_COVERAGE and used / words < MIN_VOCAB_COVERAGE:
        out.append(
            f"vocabulary: the model knows {100 * known / total:.0f}% of the split's instruction "
            f"words and the dataset uses {100 * used / words:.0f}% of the model's {words} words"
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
