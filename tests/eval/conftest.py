"""Datasets shared by the eval tests (written once per session through the real writer)."""

import pytest

from tests.fixtures.scene_datasets import make_scene_dataset


@pytest.fixture(scope="session")
def scene_ds(tmp_path_factory):
    return make_scene_dataset(tmp_path_factory.mktemp("eval") / "ds", n_episodes=10)


@pytest.fixture(scope="session")
def noscene_ds(tmp_path_factory):
    return make_scene_dataset(
        tmp_path_factory.mktemp("eval") / "ds_noscene", n_episodes=4, with_scenes=False
    )
