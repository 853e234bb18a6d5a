"""The poses the later learned stages aim at instead of the goal: its proxy (the nearest
pose of the space the policy was trained for, :mod:`.proxy`) and its upright pose (the
region's nominal orientation at its position, :mod:`.nominal`)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from urplanner_core.agents.policy import Policy
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.scene.scene import Scene


def proxy_goal(
    scene: Scene, policy: Policy, base_T_goal: np.ndarray, max_offset: float
) -> np.ndarray | None:
    """``(4, 4)`` the nearest goal of the space ``policy`` was trained for (base frame), or
    ``None`` when ``base_T_goal`` lies in that space or its proxy is more than
    ``max_offset`` (m) away."""
    region = scene.target_region
    calls = policy.metadata.get("calls")
    margin = float(calls.get("goal_margin", 0.0)) if isinstance(calls, dict) else 0.0
    world_T_goal = np.linalg.inv(scene.base_T_world) @ np.asarray(base_T_goal, float)
    position = world_T_goal[:3, 3]
    half = 0.5 * region.size + margin
    clamped = np.clip(position, region.center - half, region.center + half)
    relative = Rotation.from_matrix(region.rotation.T @ world_T_goal[:3, :3])
    rpy = relative.as_euler("xyz")
    limit = region.orientation_range
    bounded = np.clip(rpy, -limit, limit)
    offset = float(np.linalg.norm(clamped - position))
    if offset < 1e-9 and np.abs(rpy - bounded).max() < 1e-9:
        return None
    if offset > max_offset:
        return None
    rotation = region.rotation @ Rotation.from_euler("xyz", bounded).as_matrix()
    return scene.goal_in_base(clamped, rotation)


def nominal_goal(
    scene: Scene, policy: Policy, base_T_goal: np.ndarray, max_offset: float
) -> np.ndarray | None:
    """``(4, 4)`` the goal's position (clamped like its proxy's) with the region's nominal
    orientation, or ``None`` when the goal has that orientation already, its proxy does, or
    it is more than ``max_offset`` (m) away."""
    region = scene.target_region
    world_T_goal = np.linalg.inv(scene.base_T_world) @ np.asarray(base_T_goal, float)
    if rotation_angle(world_T_goal[:3, :3], region.rotation) < 1e-6:
        return None
    proxy = proxy_goal(scene, policy, base_T_goal, max_offset)
    base_T_position = np.asarray(base_T_goal, float) if proxy is None else proxy
    world_T_position = np.linalg.inv(scene.base_T_world) @ base_T_position
    if proxy is not None and rotation_angle(world_T_position[:3, :3], region.rotation) < 1e-6:
        return None  # the proxy is upright already
    position = world_T_position[:3, 3]
    if float(np.linalg.norm(position - world_T_goal[:3, 3])) > max_offset:
        return None
    return scene.goal_in_base(position, region.rotation)
