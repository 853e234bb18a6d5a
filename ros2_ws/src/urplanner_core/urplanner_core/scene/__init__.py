"""Scenes: YAML workcells, validation, and the MoveIt planning-scene importer."""

from urplanner_core.scene.moveit import import_moveit_scene, planning_scene_boxes
from urplanner_core.scene.scene import (
    Scene,
    SceneError,
    TargetRegion,
    available_scenes,
    load_scene,
    save_scene,
    scene_from_dict,
    scene_with_obstacles,
)

__all__ = [
    "Scene",
    "SceneError",
    "TargetRegion",
    "available_scenes",
    "import_moveit_scene",
    "load_scene",
    "planning_scene_boxes",
    "save_scene",
    "scene_from_dict",
    "scene_with_obstacles",
]
