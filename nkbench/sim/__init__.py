"""The batched kinematic UAV sim (``kinematic-v2``), localisation, observation providers,
run-time assistant levels and stop policies."""

from nkbench.sim.assistant_levels import LEVELS, RunTimeAssistant, level_support
from nkbench.sim.collision import Collider, SceneCollider
from nkbench.sim.kinematic import (
    SIM_NAME,
    STOP_REASONS,
    DecisionResult,
    KinematicSim,
    SimConfig,
    SimState,
    episode_rngs,
)
from nkbench.sim.localization import LOCALIZATIONS, LocalizationConfig, Localizer
from nkbench.sim.observations import (
    DETECTOR_RANGE_M,
    LogReplayProvider,
    ObservationProvider,
    RenderProvider,
    Views,
    detector_stop,
)

__all__ = [
    "DETECTOR_RANGE_M",
    "Collider",
    "SceneCollider",
    "LEVELS",
    "LOCALIZATIONS",
    "SIM_NAME",
    "STOP_REASONS",
    "DecisionResult",
    "KinematicSim",
    "LocalizationConfig",
    "Localizer",
    "LogReplayProvider",
    "ObservationProvider",
    "RenderProvider",
    "RunTimeAssistant",
    "SimConfig",
    "SimState",
    "Views",
    "detector_stop",
    "episode_rngs",
    "level_support",
]
