"""The world model shared by the generator and the closed-loop sim: scenes, the batched
view renderer and the assistant-hint rules."""

from nkbench.world.render import (
    FEATURE_DIM,
    VIEW_NAMES,
    RenderConfig,
    RenderOutput,
    render_config_of,
    render_views,
    view_layout,
)
from nkbench.world.scene import Scene
from nkbench.world.scene_io import load_scene, save_scene
from nkbench.world.scene_stack import SceneSet, SceneStack

__all__ = [
    "FEATURE_DIM",
    "VIEW_NAMES",
    "RenderConfig",
    "RenderOutput",
    "Scene",
    "SceneSet",
    "SceneStack",
    "load_scene",
    "render_views",
    "save_scene",
    "render_config_of",
    "view_layout",
]
