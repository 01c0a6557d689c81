"""The METRICS registry: every per-episode column a run writes, with unit and function."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nkbench.metrics import drift, navigation, path_similarity
from nkbench.registry import Registry


@dataclass(frozen=True)
class MetricInfo:
    """A metric column: its function, unit, and whether higher is better (for reports)."""

    name: str
    function: Callable[..., Any] | None
    unit: str
    higher_is_better: bool
    modes: tuple[str, ...] = ("closed-loop",)


METRICS: Registry[MetricInfo] = Registry("metric")

_ENTRIES = (
    (
        "ne",
        navigation.navigation_error,
        "m",
        False,
        "Navigation error: final position to the end of the reference path.",
    ),
    (
        "sr",
        navigation.success,
        "fraction",
        True,
        "Success: the first stop is within 20 m (3-D) of the target.",
    ),
    (
        "osr",
        navigation.oracle_success,
        "fraction",
        True,
        "Oracle success: a visited position came within 20 m of the target.",
    ),
    (
        "osr_commanded",
        navigation.oracle_success,
        "fraction",
        True,
        "TravelUAV oracle success: a commanded waypoint came within 20 m of the target.",
    ),
    (
        "spl",
        navigation.spl,
        "fraction",
        True,
        "TravelUAV SPL: sr * L / max(L, p), L = reference length - 20 m, clipped at 0.",
    ),
    (
        "spl_habitat",
        navigation.spl,
        "fraction",
        True,
        "Standard SPL (habitat): sr * l / max(l, p), l = reference length.",
    ),
    (
        "ndtw",
        path_similarity.ndtw,
        "fraction",
        True,
        "exp(-DTW(path, reference) / (len(reference) * 20 m)), exact DP DTW.",
    ),
    ("sdtw", path_similarity.sdtw, "fraction", True, "sr * ndtw."),
    ("collided", None, "bool", False, "The episode ended by collision with the scene or ground."),
    ("path_length", navigation.path_length, "m", False, "Executed path length at sim rate."),
    ("oracle_ne", navigation.oracle_distance, "m", False, "Minimum distance to the target."),
    (
        "ate",
        drift.ate,
        "m",
        False,
        "RMSE of decision positions against the expert positions of the same steps.",
    ),
    (
        "localization_error",
        None,
        "m",
        False,
        "Mean distance between the position the model saw and the true position.",
    ),
    ("steps", None, "steps", False, "Decision steps taken."),
)
for _name, _fn, _unit, _hib, _help in _ENTRIES:
    METRICS.add(_name, MetricInfo(_name, _fn, _unit, _hib), help=_help)
METRICS.add(
    "ade",
    MetricInfo("ade", None, "m", False, ("teacher-forced",)),
    help="Teacher-forced: mean waypoint L2 error over steps and K.",
)
METRICS.add(
    "fde",
    MetricInfo("fde", None, "m", False, ("teacher-forced",)),
    help="Teacher-forced: mean L2 error of the K-th waypoint over steps.",
)
