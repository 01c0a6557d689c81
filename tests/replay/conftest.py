"""Datasets with and without scenes, shared through the session."""

from tests.fixtures.scene_datasets import noscene_ds, scene_ds

__all__ = ["noscene_ds", "scene_ds"]
