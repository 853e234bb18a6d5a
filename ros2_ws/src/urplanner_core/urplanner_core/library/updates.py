"""Obstacle updates of a live scene: add, move and remove boxes (and cylinders).

An :class:`ObstacleUpdate` mirrors one MoveIt ``CollisionObject`` operation on one
``shape_msgs/SolidPrimitive`` with a pose, in the scene's world frame:

- ``add``: a new obstacle ``name`` (an existing one of that name is replaced, as MoveIt's
  ADD does), of ``shape`` ``box`` (``dimensions`` = x, y, z sizes) or ``cylinder``
  (``dimensions`` = height, radius: SolidPrimitive's order; it becomes its bounding
  oriented box, 2r × 2r × h about the cylinder's axis, the pose's z);
- ``move``: obstacle ``name`` gets the new pose (size and shape kept);
- ``remove``: obstacle ``name`` leaves the scene.

:func:`apply_updates` validates a whole batch first and applies it all or not at all: a
NaN, a zero or negative size, a non-unit quaternion, an unknown operation or shape, or an
unknown name to move or remove raises :class:`SceneUpdateError` naming the update and
what is wrong, and the scene is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from urplanner_core.geometry.boxes import Boxes, quat_xyzw_to_matrix
from urplanner_core.scene.scene import Scene, SceneError, scene_with_obstacles

OPERATIONS = ("add", "move", "remove")
SHAPES = ("box", "cylinder")
#: Quaternions may be off unit length by this much (then normalised), as scene files.
QUAT_TOL = 1e-3


class SceneUpdateError(ValueError):
    """An obstacle update is malformed or names an unknown obstacle; nothing was changed."""


@dataclass(frozen=True)
class ObstacleUpdate:
    """One add / move / remove (module docstring). Poses are in the world frame."""

    operation: str
    name: str
    shape: str = "box"
    dimensions: tuple[float, ...] = ()
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


def _finite(values: Sequence[float], what: str, where: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise SceneUpdateError(f"{where}: {what} must be numbers") from None
    if not np.all(np.isfinite(array)):
        raise SceneUpdateError(f"{where}: {what} has NaN or inf entries: {array.tolist()}")
    return array


def _pose(update: ObstacleUpdate, where: str) -> tuple[np.ndarray, np.ndarray]:
    position = _finite(update.position, "position", where)
    quat = _finite(update.orientation, "orientation", where)
    if position.shape != (3,) or quat.shape != (4,):
        raise SceneUpdateError(f"{where}: position needs 3 numbers and orientation 4 (x y z w)")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_TOL:
        raise SceneUpdateError(f"{where}: orientation quaternion norm is {norm:.6f}, not 1")
    return position, quat / norm


def _size(update: ObstacleUpdate, where: str) -> np.ndarray:
    """Full box extents (3,) of the update's primitive."""
    if update.shape not in SHAPES:
        raise SceneUpdateError(
            f"{where}: shape {update.shape!r} is not supported ({', '.join(SHAPES)})"
        )
    dims = _finite(update.dimensions, "dimensions", where)
    need = 3 if update.shape == "box" else 2
    if dims.shape != (need,):
        names = "x, y, z" if update.shape == "box" else "height, radius"
        raise SceneUpdateError(
            f"{where}: a {update.shape} needs {need} dimensions ({names}), got {dims.size}"
        )
    if np.any(dims <= 0.0):
        raise SceneUpdateError(f"{where}: dimensions must be > 0, got {dims.tolist()}")
    if update.shape == "box":
        return dims
    height, radius = dims
    return np.array([2.0 * radius, 2.0 * radius, height])


def apply_updates(scene: Scene, updates: Sequence[ObstacleUpdate]) -> Scene:
    """``scene`` with ``updates`` applied in order (all or nothing; module docstring)."""
    names = list(scene.obstacles.names)
    poses = [np.array(t) for t in scene.obstacles.world_T_box]
    halves = [np.array(h) for h in scene.obstacles.half_extents]
    for k, update in enumerate(updates):
        where = f"update {k} ({update.operation} {update.name!r})"
        if update.operation not in OPERATIONS:
            raise SceneUpdateError(
                f"{where}: unknown operation (expected {', '.join(OPERATIONS)})"
            )
        if not isinstance(update.name, str) or not update.name.strip():
            raise SceneUpdateError(f"update {k}: an obstacle needs a non-empty name")
        index = names.index(update.name) if update.name in names else None
        if update.operation != "add" and index is None:
            known = ", ".join(names) or "none"
            raise SceneUpdateError(f"{where}: no obstacle of that name (obstacles: {known})")
        if update.operation == "remove":
            del names[index], poses[index], halves[index]
            continue
        position, quat = _pose(update, where)
        world_T_box = np.eye(4)
        world_T_box[:3, :3] = quat_xyzw_to_matrix(quat)
        world_T_box[:3, 3] = position
        if update.operation == "move":
            poses[index] = world_T_box
            continue
        half = _size(update, where) / 2.0
        if index is None:
            names.append(update.name)
            poses.append(world_T_box)
            halves.append(half)
        else:
            poses[index], halves[index] = world_T_box, half
    count = len(names)
    boxes = Boxes(
        tuple(names),
        np.array(poses).reshape(count, 4, 4),
        np.array(halves).reshape(count, 3),
    )
    try:
        return scene_with_obstacles(scene, boxes)
    except (SceneError, ValueError) as exc:
        raise SceneUpdateError(f"the updated scene is invalid: {exc}") from None


def describe(updates: Sequence[ObstacleUpdate]) -> str:
    """``add box_1, move bin_left`` (for messages and logs)."""
    return ", ".join(f"{u.operation} {u.name}" for u in updates) or "no change"
