"""Caches of one evaluating process, passed to :func:`nkbench.eval.evaluate` explicitly.

Scenes (with their packed stack) and loaded episode batches can be kept between evaluate()
calls: a leaderboard evaluates many models and levels on the same split, and loading and
stacking the scenes is a large part of a small run. Keys include the dataset's fingerprint,
so a rewritten dataset is never served from a cache. Without an :class:`EvalCaches` each
call loads what it needs and keeps nothing.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nkbench.dataset import Dataset

CACHE_BYTES = 1 << 30


class LruCache:
    """Least-recently-used values under a byte budget (the newest entry is always kept)."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self._items: OrderedDict[Any, tuple[Any, int]] = OrderedDict()

    def get(self, key: Any, make: Callable[[], Any], size: Callable[[Any], int]) -> Any:
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key][0]
        value = make()
        self._items[key] = (value, int(size(value)))
        while len(self._items) > 1 and sum(s for _, s in self._items.values()) > self.budget:
            self._items.popitem(last=False)
        return value

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class EvalCaches:
    """What evaluate() may keep between calls: scenes and episode batches, each under a budget.

    Create one and pass it to every :func:`~nkbench.eval.evaluate` call that should share
    (``nkbench demo`` does); results are the same with or without it.
    """

    scenes: LruCache = field(default_factory=lambda: LruCache(CACHE_BYTES))
    batches: LruCache = field(default_factory=lambda: LruCache(CACHE_BYTES))

    def clear(self) -> None:
        self.scenes.clear()
        self.batches.clear()

    def load_batch(self, ds: Dataset, idxs: list[int]) -> Any:
        """``ds.load_batch(idxs)``, cached."""
        key = (str(Path(ds.root).resolve()), ds.fingerprint, tuple(idxs))
        return self.batches.get(key, lambda: ds.load_batch(idxs), _nbytes)

    def scene_set(self, ds: Dataset, ids: list[str]) -> Any:
        """The dataset's scenes ``ids`` with their packed stack built, cached."""
        from nkbench.world import SceneSet

        def make() -> Any:
            scenes = SceneSet.from_dataset(ds, ids)
            scenes.stack  # noqa: B018  (build the packed stack once, cached with the scenes)
            return scenes

        def size(scenes: Any) -> int:
            return sum(_nbytes(s) for s in scenes.values()) + _nbytes(scenes.stack)

        key = (str(Path(ds.root).resolve()), ds.fingerprint, tuple(ids))
        return self.scenes.get(key, make, size)


def _nbytes(obj: Any) -> int:
    """Bytes held by the numpy arrays of an object's attributes (one level deep)."""
    total = 0
    for v in vars(obj).values():
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif isinstance(v, list | tuple):
            total += sum(x.nbytes for x in v if isinstance(x, np.ndarray))
    return total
