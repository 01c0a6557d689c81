"""Episode datasets: streaming atomic writer, reader, validation and fingerprints."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from nkbench.dataset.card import write_dataset_card
from nkbench.dataset.episode_record import EpisodeRecord, difficulty_of
from nkbench.dataset.fingerprint import dataset_fingerprint, file_sha256
from nkbench.dataset.writer import DatasetWriter, replace_dir

if TYPE_CHECKING:
    from nkbench.dataset.reader import Dataset, Episode, EpisodeBatch, batch_episodes, read_info

# The reader needs pandas; writers (convert, synth) do not, so it is imported on first use
# (a convert process then stays ~45 MiB smaller).
_READER = {"Dataset", "Episode", "EpisodeBatch", "batch_episodes", "read_info"}


def __getattr__(name: str) -> Any:
    if name in _READER:
        from nkbench.dataset import reader

        return getattr(reader, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Dataset",
    "DatasetWriter",
    "Episode",
    "EpisodeBatch",
    "EpisodeRecord",
    "batch_episodes",
    "dataset_fingerprint",
    "difficulty_of",
    "file_sha256",
    "read_info",
    "replace_dir",
    "write_dataset_card",
]
