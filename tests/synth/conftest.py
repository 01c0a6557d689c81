"""One tiny benchmark per test session (a few seconds), shared by the synth tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from nkbench.dataset import Dataset
from nkbench.synth import generate_benchmark


@pytest.fixture(scope="session")
def tiny_path(tmp_path_factory) -> Path:
    return generate_benchmark(tmp_path_factory.mktemp("synth") / "tiny", preset="tiny", seed=0)


@pytest.fixture(scope="session")
def tiny(tiny_path) -> Dataset:
    return Dataset(tiny_path)


@pytest.fixture(scope="session")
def tiny_episodes(tiny):
    return tiny.load_episodes(list(range(len(tiny))))
