"""Obstacle updates of a live scene: add, move and remove boxes (and cylinders); attach
one to the robot's hand and detach it.

An :class:`ObstacleUpdate` mirrors one MoveIt ``CollisionObject`` operation on one
``shape_msgs/SolidPrimitive`` with a pose, in the scene's world frame:

- ``add``: a new obstacle ``name`` (an existing one of that name is replaced, as MoveIt's
  ADD does), of ``shape`` ``box`` (``dimensions`` = x, y, z sizes) or ``cylinder``
  (``dimensions`` = height, radius: SolidPrimitive's order; it becomes its bounding
  oriented box, 2r × 2r × h about the cylinder's axis, the pose's z);
- ``move``: obstacle ``name`` gets the new pose (size and shape kept);
- ``remove``: obstacle ``name`` leaves the scene;
- ``attach``: obstacle ``name`` becomes a part of the robot, held in the TCP frame where
  the hand is at the configuration the batch is applied with (MoveIt's
  ``AttachedCollisionObject``; :mod:`urplanner_core.scene.attached`);
- ``detach``: the held object ``name`` is put back among the obstacles where the hand
  holds it at that configuration.

:func:`apply_updates` validates a whole batch first and applies it all or not at all: a
NaN, a zero or negative size, a non-unit quaternion, an unknown operation or shape, an
unknown name to move, remove, attach or detach (or an attach or detach without the
robot's configuration, an add or attach of a name the robot holds), a name longer than
:data:`MAX_NAME_LENGTH`, a box outside the workspace bound of scene files
(:func:`~urplanner_core.scene.scene.obstacle_outside_workspace`: extents up to
:data:`~urplanner_core.scene.scene.MAX_OBSTACLE_SIZE`, centres within
:data:`~urplanner_core.scene.scene.MAX_OBSTACLE_DISTANCE` of the robot base), or more
obstacles than the caller's cap raises :class:`SceneUpdateError` naming the update and
what is wrong, and the scene is unchanged.

Its cost is linear in the obstacles: one pass over the updates (a dict by name, no list
searches) and array operations for the rest; the obstacles it does not touch keep their
poses bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from urplanner_core.geometry.boxes import Boxes, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.robot.model import AttachedObject
from urplanner_core.scene.attached import attach_pose, robot_holding, world_pose
from urplanner_core.scene.scene import Scene, obstacle_outside_workspace

OPERATIONS = ("add", "move", "remove", "attach", "detach")
SHAPES = ("box", "cylinder")
#: Quaternions may be off unit length by this much (then normalised), as scene files.
QUAT_TOL = 1e-3
#: Longest obstacle name (characters) an update may give.
MAX_NAME_LENGTH = 256
#: Names a summary (:func:`describe`, messages) lists per operation before "… N more".
LISTED_NAMES = 3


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


def _cut(name: object, limit: int = 40) -> str:
    text = str(name)
    return text if len(text) <= limit else text[:limit] + "…"


def short_name(name: object, limit: int = 40) -> str:
    """``name`` quoted for a message, cut to ``limit`` characters (``'abc…'``)."""
    return repr(_cut(name, limit))


def listed(names: Sequence[str], limit: int = LISTED_NAMES) -> str:
    """``b0, b1, b2, … 997 more`` (the first ``limit`` names, each cut to 40 characters,
    then how many are left)."""
    shown = ", ".join(_cut(n) for n in names[:limit])
    rest = len(names) - limit
    return shown + (f", … {rest} more" if rest > 0 else "")


def count_after(names: Iterable[str], operations: Iterable[tuple[str, str]]) -> int:
    """Obstacles a scene with ``names`` would hold after ``(operation, name)`` updates
    (removals of unknown names ignored: the full validation refuses them). Cheap: names
    only, so a batch over a cap is refused before its updates are validated."""
    present = set(names)
    for operation, name in operations:
        if operation in ("add", "detach"):
            present.add(name)
        elif operation in ("remove", "attach"):
            present.discard(name)
    return len(present)


def cap_problem(count: int, max_obstacles: int | None) -> str | None:
    """Why ``count`` obstacles exceed ``max_obstacles`` (``None``: within it, or no cap)."""
    if max_obstacles is None or count <= max_obstacles:
        return None
    return (
        f"the update would leave {count} obstacles in the scene, more than the cap "
        f"max_obstacles = {max_obstacles}"
    )


def _numbers(values: Sequence[float], n: int | None, what: str, where: str) -> list[float]:
    try:
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        raise SceneUpdateError(f"{where}: {what} must be numbers") from None
    if n is not None and len(out) != n:
        raise SceneUpdateError(f"{where}: position needs 3 numbers and orientation 4 (x y z w)")
    if not all(math.isfinite(v) for v in out):
        raise SceneUpdateError(f"{where}: {what} has NaN or inf entries: {out}")
    return out


def _pose(update: ObstacleUpdate, where: str) -> tuple[list[float], list[float]]:
    """Position (3,) and unit quaternion (4,) of an add or move."""
    position = _numbers(update.position, 3, "position", where)
    quat = _numbers(update.orientation, 4, "orientation", where)
    norm = math.sqrt(sum(v * v for v in quat))
    if abs(norm - 1.0) > QUAT_TOL:
        raise SceneUpdateError(f"{where}: orientation quaternion norm is {norm:.6f}, not 1")
    return position, [v / norm for v in quat]


def _size(update: ObstacleUpdate, where: str) -> list[float]:
    """Full box extents (3,) of the update's primitive."""
    if update.shape not in SHAPES:
        raise SceneUpdateError(
            f"{where}: shape {short_name(update.shape)} is not supported ({', '.join(SHAPES)})"
        )
    dims = _numbers(update.dimensions, None, "dimensions", where)
    need = 3 if update.shape == "box" else 2
    if len(dims) != need:
        names = "x, y, z" if update.shape == "box" else "height, radius"
        raise SceneUpdateError(
            f"{where}: a {update.shape} needs {need} dimensions ({names}), got {len(dims)}"
        )
    if any(d <= 0.0 for d in dims):
        raise SceneUpdateError(f"{where}: dimensions must be > 0, got {dims}")
    if update.shape == "box":
        return dims
    height, radius = dims
    return [2.0 * radius, 2.0 * radius, height]


def _name(update: ObstacleUpdate, k: int) -> str:
    name = update.name
    if not isinstance(name, str) or not name.strip():
        raise SceneUpdateError(f"update {k}: an obstacle needs a non-empty name")
    if len(name) > MAX_NAME_LENGTH:
        raise SceneUpdateError(
            f"update {k} ({update.operation} {short_name(name)}): the obstacle id has "
            f"{len(name)} characters, more than the {MAX_NAME_LENGTH} allowed"
        )
    return name


def apply_updates(
    scene: Scene,
    updates: Sequence[ObstacleUpdate],
    max_obstacles: int | None = None,
    q: np.ndarray | None = None,
) -> Scene:
    """``scene`` with ``updates`` applied in order (all or nothing; module docstring);
    ``max_obstacles``: the most obstacles the result may hold (``None``: no cap); ``q``:
    the robot's configuration, which attach and detach need (where the hand is)."""
    old = scene.obstacles
    held: dict[str, AttachedObject] = {obj.name: obj for obj in scene.robot.attached}
    holding_changed = False
    if max_obstacles is not None:
        count = count_after(old.names, ((u.operation, u.name) for u in updates))
        problem = cap_problem(count, max_obstacles)
        if problem is not None:
            raise SceneUpdateError(problem)
    # name -> its index among the old boxes while untouched, else (k, position, unit
    # quaternion, full size) of the update k that last added or moved it. A dict keeps the
    # order of the scene (a replaced box keeps its place, a new one goes to the end).
    slots: dict[str, int | tuple] = {name: g for g, name in enumerate(old.names)}
    for k, update in enumerate(updates):
        name = _name(update, k)
        where = f"update {k} ({_cut(update.operation, 20)} {short_name(name)})"
        if update.operation not in OPERATIONS:
            raise SceneUpdateError(
                f"{where}: unknown operation (expected {', '.join(OPERATIONS)})"
            )
        current = slots.get(name)
        if update.operation in ("attach", "detach"):
            q_held = _configuration(scene, q, where)
        if update.operation in ("add", "attach") and name in held:
            raise SceneUpdateError(f"{where}: the robot holds an object of that name; detach it")
        if update.operation == "detach":
            if name not in held:
                known = listed(list(held)) or "none"
                raise SceneUpdateError(f"{where}: the robot holds no such object (held: {known})")
            obj = held.pop(name)
            pose = world_pose(scene, obj, q_held)
            size = (2.0 * np.asarray(obj.half_extents)).tolist()
            quat = matrix_to_quat_xyzw(pose[:3, :3]).tolist()
            slots[name] = (k, pose[:3, 3].tolist(), quat, size)
            holding_changed = True
            continue
        if update.operation != "add" and current is None:
            known = listed(list(slots)) or "none"
            raise SceneUpdateError(f"{where}: no obstacle of that name (obstacles: {known})")
        if update.operation == "attach":
            if isinstance(current, tuple):
                box = np.eye(4)
                box[:3, :3] = quat_xyzw_to_matrix(np.array(current[2], dtype=float))
                box[:3, 3] = current[1]
                half_box = np.asarray(current[3], dtype=float) / 2.0
            else:
                box, half_box = old.world_T_box[current], old.half_extents[current]
            held[name] = attach_pose(scene, box, half_box, name, q_held)
            del slots[name]
            holding_changed = True
            continue
        if update.operation == "remove":
            del slots[name]
            continue
        position, quat = _pose(update, where)
        if update.operation == "add":
            slots[name] = (k, position, quat, _size(update, where))
        elif isinstance(current, tuple):
            slots[name] = (k, position, quat, current[3])
        else:
            slots[name] = (k, position, quat, (2.0 * old.half_extents[current]).tolist())

    names = tuple(slots)
    touched = [i for i, slot in enumerate(slots.values()) if isinstance(slot, tuple)]
    kept = [i for i, slot in enumerate(slots.values()) if not isinstance(slot, tuple)]
    world_T_box = np.empty((len(names), 4, 4))
    half = np.empty((len(names), 3))
    if kept:
        source = np.fromiter((slots[names[i]] for i in kept), dtype=int, count=len(kept))
        world_T_box[kept] = old.world_T_box[source]
        half[kept] = old.half_extents[source]
    if touched:
        rows = [slots[names[i]] for i in touched]
        centres = np.array([r[1] for r in rows], dtype=float)
        sizes = np.array([r[3] for r in rows], dtype=float)
        outside = obstacle_outside_workspace(scene, centres, sizes)
        if outside is not None:
            j, why = outside
            k = rows[j][0]
            raise SceneUpdateError(
                f"update {k} ({updates[k].operation} {short_name(names[touched[j]])}): {why}"
            )
        pose = np.tile(np.eye(4), (len(rows), 1, 1))
        pose[:, :3, :3] = quat_xyzw_to_matrix(np.array([r[2] for r in rows], dtype=float))
        pose[:, :3, 3] = centres
        world_T_box[touched] = pose
        half[touched] = sizes / 2.0
    try:
        boxes = Boxes(names, world_T_box, half)
    except ValueError as exc:
        raise SceneUpdateError(f"the updated scene is invalid: {exc}") from None
    # Every field a scene file's obstacle needs was validated above (names unique and
    # non-empty, finite poses, unit quaternions, positive extents, the workspace bound).
    if holding_changed:
        robot = robot_holding(scene.robot, tuple(held.values()))
        return dataclasses.replace(scene, obstacles=boxes, robot=robot)
    return dataclasses.replace(scene, obstacles=boxes)


def _configuration(scene: Scene, q: np.ndarray | None, where: str) -> np.ndarray:
    """The robot configuration an attach or detach is applied at, checked."""
    robot = scene.robot
    if q is None:
        raise SceneUpdateError(f"{where}: needs the robot's configuration (where the hand is)")
    q_arr = np.asarray(q, dtype=float)
    if q_arr.shape != (robot.dof,) or not np.all(np.isfinite(q_arr)):
        raise SceneUpdateError(
            f"{where}: the configuration must be {robot.dof} finite joint positions, got "
            f"shape {q_arr.shape}"
        )
    return q_arr


def touched_names(updates: Sequence[ObstacleUpdate], scene: Scene) -> list[str]:
    """Obstacles of ``scene`` (the updated one) that ``updates`` added or moved (not the
    detached ones: the hand holds them where they are, in contact by design)."""
    present = set(scene.obstacles.names)
    seen = dict.fromkeys(u.name for u in updates if u.operation in ("add", "move"))
    return [name for name in seen if name in present]


def describe(updates: Sequence[ObstacleUpdate]) -> str:
    """``add 3 (box_1, box_2, box_3), remove 1000 (b0, b1, b2, … 997 more)``: the count
    per operation and the first names (for messages and logs); ``no change`` when empty."""
    by_operation: dict[str, list[str]] = {}
    for u in updates:
        by_operation.setdefault(str(u.operation), []).append(str(u.name))
    parts = [f"{op} {len(names)} ({listed(names)})" for op, names in by_operation.items()]
    return ", ".join(parts) or "no change"
