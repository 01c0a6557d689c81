"""Small datasets for model and training tests (written through the real DatasetWriter)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nkbench.dataset import Dataset, DatasetWriter, EpisodeRecord
from nkbench.geometry import quat_from_yaw
from nkbench.spec import HINT_WORDS

N_VIEWS, FEATURE_DIM = 5, 6
VIEWS = {
    "names": ["front", "rear", "left", "right", "down"],
    "feature_dim": FEATURE_DIM,
    "channels": [
        {"name": "heading", "size": 2, "description": "sin/cos of the turn ahead"},
        {"name": "depth", "size": 4, "description": "noise"},
    ],
}


def _episode(i: int, split: str, n: int, rng: np.random.Generator) -> EpisodeRecord:
    """Take off, then cruise with a constant turn rate; views carry the turn rate."""
    yaw0 = rng.uniform(-np.pi, np.pi)
    turn = rng.choice([-0.08, 0.0, 0.08])
    yaw = yaw0 + turn * np.arange(n)
    climb = np.where(np.arange(n) < 2, 4.0, 0.0)
    d = np.stack([np.cos(yaw) * 11.0, np.sin(yaw) * 11.0, climb], axis=1)
    pos = np.cumsum(d, axis=0) - d[0] + [rng.uniform(-300, 300), rng.uniform(-300, 300), 2.0]
    feats = rng.normal(0, 0.3, size=(n, N_VIEWS, FEATURE_DIM)).astype(np.float32)
    feats[:, :, 0] += np.float32(turn * 10)
    feats[:, :, 1] += np.float32(np.arange(n)[:, None] < 2)
    hints = [
        "take off" if t < 2 else ("left" if turn > 0 else "right" if turn < 0 else "cruise")
        for t in range(n)
    ]
    deg = int(rng.integers(-90, 90))
    return EpisodeRecord(
        split=split,
        episode_id=f"ep-{split}-{i:04d}",
        timestamps=np.arange(n) * 2.0,
        positions=pos,
        orientations=quat_from_yaw(yaw),
        instruction=f"There is a target ahead. The target is at a yaw angle of {deg} degrees "
        f"from you. A red car near a tower.",
        scene_id=f"scene_{i % 2:02d}",
        target_category="car",
        target_position=pos[-1] + [2.0, 0.0, -2.0],
        source="tests",
        source_hash="sha256:" + "0" * 64,
        features=feats,
        hints=[h if h in HINT_WORDS else None for h in hints],
    )


def write_dataset(path: Path, n_episodes: int = 48, seed: int = 0) -> Path:
    """Train/test_seen episodes of 6-34 steps; long ones are 'hard' (> 250 m)."""
    rng = np.random.default_rng(seed)
    with DatasetWriter(
        path,
        views=VIEWS,
        step_columns=("hint",),
        step_rule={"kind": "distance", "value": 11.0, "description": "11 m"},
        source={"kind": "tests", "seed": seed},
    ) as w:
        for i in range(n_episodes):
            n = int(rng.integers(6, 35))
            w.add_episode(_episode(i, "train" if i % 4 else "test_seen", n, rng))
    return path


@pytest.fixture(scope="session")
def dataset_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("nkdata") / "ds")


@pytest.fixture(scope="session")
def dataset(dataset_path: Path) -> Dataset:
    return Dataset(dataset_path)
