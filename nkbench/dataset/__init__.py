"""Episode datasets: streaming atomic writer, reader, validation and fingerprints."""

from nkbench.dataset.episode_record import EpisodeRecord, difficulty_of
from nkbench.dataset.fingerprint import dataset_fingerprint, file_sha256
from nkbench.dataset.reader import Dataset, Episode, EpisodeBatch, batch_episodes, read_info
from nkbench.dataset.writer import DatasetWriter, replace_dir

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
]
