"""The poses the later learned stages aim at instead of the goal: its proxy (the nearest
pose of the space the policy was trained for, :mod:`.proxy`) and its upright pose (the
region's nominal orientation at its position, :mod:`.nominal`)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from urplanner_core.agents.policy import Policy
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.scene.scene import Scene


def _goal_margin(policy: Policy) -> float:
    calls = policy.metadata.get("calls")
    return float(calls.get("goal_margin", 0.0)) if isinstance(calls, dict) else 0.0


def in_trained_space(scene: Scene, policy: Policy, world_T_goal: np.ndarray) -> bool:
    """Whether the goal ``world_T_goal`` lies in the space ``policy`` was trained for: its
    position in the target region grown by the policy's ``goal_margin``, its roll/pitch/yaw
    relative to the region's orientation (scipy's extrinsic ``"xyz"`` angles,
    ``R = Rz(yaw) Ry(pitch) Rx(roll)``) within the range. The common answer of
    :func:`proxy_goal` (every goal of the region has no proxy) in plain float arithmetic,
    ~30x cheaper than scipy's ``Rotation``; near the angles' singularity (pitch ±90°) it
    answers ``False`` and :func:`proxy_goal` decides with scipy."""
    region = scene.target_region
    margin = _goal_margin(policy)
    goal = np.asarray(world_T_goal, dtype=float)
    position, centre, size = goal[:3, 3].tolist(), region.center.tolist(), region.size.tolist()
    for p, c, extent in zip(position, centre, size, strict=True):
        if abs(p - c) > 0.5 * extent + margin:
            return False
    r = (region.rotation.T @ goal[:3, :3]).tolist()
    sin_pitch = -r[2][0]
    if abs(sin_pitch) > 1.0 - 1e-9:
        return False
    tol = 1e-9
    roll, pitch, yaw = region.orientation_range.tolist()
    return (
        abs(math.atan2(r[2][1], r[2][2])) <= roll + tol
        and abs(math.asin(sin_pitch)) <= pitch + tol
        and abs(math.atan2(r[1][0], r[0][0])) <= yaw + tol
    )


def proxy_goal(
    scene: Scene, policy: Policy, base_T_goal: np.ndarray, max_offset: float
) -> np.ndarray | None:
    """``(4, 4)`` the nearest goal of the space ``policy`` was trained for (base frame), or
    ``None`` when ``base_T_goal`` lies in that space or its proxy is more than
    ``max_offset`` (m) away."""
    region = scene.target_region
    world_T_goal = scene.world_T_base @ np.asarray(base_T_goal, float)
    if in_trained_space(scene, policy, world_T_goal):
        return None
    position = world_T_goal[:3, 3]
    half = 0.5 * region.size + _goal_margin(policy)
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
