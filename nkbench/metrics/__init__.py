"""Metrics as small pure functions over numpy arrays (definitions: data_specs/metrics.md).

Navigation (TravelUAV conventions): :func:`navigation_error`, :func:`success`,
:func:`oracle_success`, :func:`spl`; path similarity (Ilharco et al. 2019): :func:`dtw`,
:func:`ndtw`, :func:`sdtw`; drift: :func:`step_errors`, :func:`ate`. :data:`METRICS` names
every per-episode column a run writes.
"""

from nkbench.metrics.catalog import METRICS, MetricInfo
from nkbench.metrics.drift import AteResult, ate, step_errors, umeyama
from nkbench.metrics.navigation import (
    SUCCESS_RADIUS_M,
    navigation_error,
    oracle_distance,
    oracle_success,
    path_length,
    spl,
    success,
)
from nkbench.metrics.path_similarity import (
    NDTW_THRESHOLD_M,
    dtw,
    dtw_batch,
    ndtw,
    ndtw_batch,
    sdtw,
)
from nkbench.metrics.per_episode import EpisodeTrace, episode_metrics
from nkbench.spec import METRICS_VERSION

__all__ = [
    "METRICS",
    "METRICS_VERSION",
    "NDTW_THRESHOLD_M",
    "SUCCESS_RADIUS_M",
    "AteResult",
    "EpisodeTrace",
    "MetricInfo",
    "ate",
    "dtw",
    "dtw_batch",
    "episode_metrics",
    "navigation_error",
    "ndtw",
    "ndtw_batch",
    "oracle_distance",
    "oracle_success",
    "path_length",
    "sdtw",
    "spl",
    "step_errors",
    "success",
    "umeyama",
]
