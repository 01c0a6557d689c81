"""Fixed, hash-based appearance codes shared by the renderer and by models.

A category's semantic code is the normalised sum of per-word codes (``"fire hydrant"`` =
code("fire") + code("hydrant")), each word hashed with a counter-based hash into a fixed
vector. A model that hashes the instruction's words the same way can match words to what the
views show, including categories never seen in training. Colours render as RGB.
"""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from nkbench.world.counter_rng import splitmix64, uniform01

EMBED_DIM = 8

COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "orange": (0.95, 0.55, 0.10),
    "yellow": (0.95, 0.88, 0.15),
    "green": (0.15, 0.65, 0.20),
    "blue": (0.15, 0.30, 0.85),
    "purple": (0.55, 0.20, 0.70),
    "pink": (0.95, 0.55, 0.70),
    "brown": (0.50, 0.32, 0.15),
    "black": (0.05, 0.05, 0.05),
    "white": (0.97, 0.97, 0.97),
    "gray": (0.50, 0.50, 0.50),
    "silver": (0.75, 0.75, 0.78),
}


def _word_key(word: str) -> int:
    # A stable 64-bit key per word (Python's hash() is salted per process).
    return int.from_bytes(hashlib.blake2b(word.encode(), digest_size=8).digest(), "little")


@lru_cache(maxsize=4096)
def word_embedding(word: str) -> NDArray[np.float32]:
    """Fixed unit vector (EMBED_DIM,) of one lower-cased word."""
    key = np.uint64(_word_key(word.lower()))
    h = splitmix64(key ^ splitmix64(np.arange(EMBED_DIM, dtype=np.uint64)))
    v = uniform01(h) * 2.0 - 1.0
    return (v / max(float(np.linalg.norm(v)), 1e-9)).astype(np.float32)


@lru_cache(maxsize=4096)
def category_embedding(name: str) -> NDArray[np.float32]:
    """Unit semantic code (EMBED_DIM,) of a category or landmark name: sum of word codes."""
    words = [w for w in name.lower().replace("_", " ").replace("-", " ").split() if w]
    if not words:
        return np.zeros(EMBED_DIM, np.float32)
    v = np.sum([word_embedding(w) for w in words], axis=0)
    return (v / max(float(np.linalg.norm(v)), 1e-9)).astype(np.float32)


def color_rgb(name: str) -> NDArray[np.float32]:
    """RGB in [0, 1] of a colour name (gray for unknown names)."""
    return np.asarray(COLORS.get(name.lower(), COLORS["gray"]), dtype=np.float32)
