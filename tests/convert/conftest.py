"""Factories for the convert tests: a smooth 3-D flight and logs written from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nkbench.dataset.validate import validate
from nkbench.geometry import quat_from_euler

N = 120
T0_NS = 1_700_000_000 * 10**9


def flight(n: int = N, seed: int = 0):
    """Times (ns), ENU positions and w,x,y,z orientations of a smooth climbing curve."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n)
    phase = rng.uniform(0, 1)
    pos = np.stack([80 * np.cos(2 * s + phase), 50 * np.sin(3 * s), 10 + 8 * s], axis=1)
    q = quat_from_euler(0.05 * np.sin(5 * s), 0.03 * np.cos(4 * s), 2 * s + phase)
    t = (T0_NS + np.arange(n) * 100_000_000).astype(np.int64)
    return t, pos, q


@pytest.fixture
def traj():
    return flight()


def assert_valid(path: Path) -> None:
    rep = validate(path)
    assert rep.ok, [f"{p.file}: {p.message}" for p in rep.problems]


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(a * b, axis=1)) - 1.0) < tol))
