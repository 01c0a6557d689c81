"""numpy's scalar ``maximum``, ``minimum`` and ``clip`` as compiled helpers (NaN and tie
rules included), inlined into the renderer's loops."""

from __future__ import annotations

from nkbench.world.jit_cache import configure

configure()  # the cache folder, before the decorators below pick it
from numba import njit  # noqa: E402


@njit(cache=True, nogil=True, inline="always")
def _maximum(a, b):
    """``np.maximum``: NaN-propagating, the second operand on ties (+0 and -0)."""
    return a if (a > b or a != a) else b


@njit(cache=True, nogil=True, inline="always")
def _minimum(a, b):
    """``np.minimum``: NaN-propagating, the second operand on ties (+0 and -0)."""
    return a if (a < b or a != a) else b


@njit(cache=True, nogil=True, inline="always")
def _clip(x, lo, hi):
    """``np.clip``: ``x`` unless below ``lo`` or above ``hi`` (NaN stays NaN)."""
    return lo if x < lo else (hi if x > hi else x)
