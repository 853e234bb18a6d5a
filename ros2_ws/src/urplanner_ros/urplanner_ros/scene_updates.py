"""Live scene updates and the policy library in ``planner_server`` (the node part, thin).

The core does the work (:class:`~urplanner_core.library.live.LivePlanner`: validation,
atomic swap, retrieval, exact check, background training); this module converts
``UpdateScene`` requests (``ObstacleUpdate`` = ``shape_msgs/SolidPrimitive`` + pose, like
MoveIt's ``CollisionObject``) to core updates in the scene's world frame, declares the
library parameters (:data:`PARAMETERS`) and builds the planner from them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from shape_msgs.msg import SolidPrimitive

from urplanner_core.geometry.boxes import matrix_to_quat_xyzw
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.library.live import DEFAULT_TRAIN_ARGS, LivePlanner, SubPolicyTrainer
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError
from urplanner_core.planning.pipeline import PipelineConfig
from urplanner_core.scene.scene import Scene
from urplanner_msgs_py.msg import ObstacleUpdate as ObstacleUpdateMsg
from urplanner_msgs_py.srv import UpdateScene
from urplanner_ros import conversions
from urplanner_ros.params import Param

#: Parameters of the library and the background training (merged into the node's table).
PARAMETERS: dict[str, Param] = {
    "library": Param(
        "",
        "Policy library folder (library.yaml; created if missing) whose sub-policies answer "
        "when no policy was trained for the current scene (empty = no library).",
    ),
    "auto_train": Param(
        True,
        "When no sub-policy applies to a request, train one in the background and add it "
        "to the library (needs 'library').",
    ),
    "auto_train_episodes": Param(300, "Episodes of each background training.", low=1),
    "auto_train_dir": Param(
        "", "Run folders of the background trainings (empty = LIBRARY/auto_runs)."
    ),
}

_OPERATIONS = {
    ObstacleUpdateMsg.ADD: "add",
    ObstacleUpdateMsg.MOVE: "move",
    ObstacleUpdateMsg.REMOVE: "remove",
}
_SHAPES = {SolidPrimitive.BOX: "box", SolidPrimitive.CYLINDER: "cylinder"}


def updates_from_msg(
    request: UpdateScene.Request,
    scene: Scene,
    base_frame: str,
    frames: Mapping[str, np.ndarray],
) -> list[ObstacleUpdate]:
    """Core updates (world frame) of an ``UpdateScene`` request. Raises
    :class:`SceneUpdateError` for an unknown operation, shape or frame."""
    frame = request.header.frame_id or base_frame
    if frame == base_frame:
        base_T_frame = np.eye(4)
    elif frame in frames:
        base_T_frame = frames[frame]
    else:
        known = ", ".join(sorted({base_frame, *frames}))
        raise SceneUpdateError(f"unknown frame '{frame}' (known: {known})")
    world_T_frame = scene.world_T_base @ base_T_frame
    out = []
    for k, msg in enumerate(request.updates):
        operation = _OPERATIONS.get(msg.operation)
        if operation is None:
            raise SceneUpdateError(f"update {k} ({msg.id!r}): unknown operation {msg.operation}")
        shape = _SHAPES.get(msg.primitive.type, f"type {msg.primitive.type}")
        if operation != "add":
            shape = "box"
        position, orientation = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
        if operation != "remove":
            q = msg.pose.orientation
            quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
            norm = float(np.linalg.norm(quat))
            if not np.all(np.isfinite(quat)) or abs(norm - 1.0) > 1e-3:
                raise SceneUpdateError(
                    f"update {k} ({msg.id!r}): orientation must be a finite unit quaternion"
                )
            p = msg.pose.position
            frame_T_box = np.eye(4)
            frame_T_box[:3, :3] = conversions.quat_to_matrix(*(quat / norm))
            frame_T_box[:3, 3] = [p.x, p.y, p.z]
            world_T_box = world_T_frame @ frame_T_box
            position = tuple(float(v) for v in world_T_box[:3, 3])
            orientation = tuple(float(v) for v in matrix_to_quat_xyzw(world_T_box[:3, :3]))
        out.append(
            ObstacleUpdate(
                operation,
                msg.id,
                shape,
                tuple(float(d) for d in msg.primitive.dimensions),
                position,
                orientation,
            )
        )
    return out


def live_planner(
    scene: Scene,
    policies: str | None,
    config: PipelineConfig,
    values: Mapping[str, object],
    log: Callable[[str], None],
) -> LivePlanner:
    """The node's planner: the scene's policies, the library and its trainer as the
    parameters ``values`` say. Raises :class:`LibraryError` for a broken library."""
    library = None
    trainer = None
    if values["library"]:
        root = Path(str(values["library"]))
        library = PolicyLibrary.load(root, create=True)
        log(f"policy library {root}: {', '.join(library.names()) or 'empty'}")
        if values["auto_train"]:
            args = list(DEFAULT_TRAIN_ARGS)
            args[args.index("--episodes") + 1] = str(int(values["auto_train_episodes"]))
            workdir = Path(str(values["auto_train_dir"]) or root / "auto_runs")
            trainer = SubPolicyTrainer(
                library,
                workdir,
                args,
                on_added=lambda e: log(f"sub-policy '{e.name}' trained and added to the library"),
                on_error=lambda m: log(f"background training failed: {m}"),
            )
    return LivePlanner(scene, policies, config, library, trainer)


def handle(
    planner: LivePlanner,
    request: UpdateScene.Request,
    response: UpdateScene.Response,
    base_frame: str,
    frames: Mapping[str, np.ndarray],
) -> UpdateScene.Response:
    """Apply an ``UpdateScene`` request to ``planner`` and fill ``response``; a refused
    one fills the reason and changes nothing."""
    try:
        updates = updates_from_msg(request, planner.scene, base_frame, frames)
        result = planner.update(updates)
    except SceneUpdateError as exc:
        response.success = False
        response.message = f"update refused, scene unchanged: {exc}"
    else:
        response.success = True
        response.message = result.message
    response.scene_version = planner.version
    response.obstacle_count = planner.scene.obstacles.count
    return response


__all__ = ["PARAMETERS", "LibraryError", "handle", "live_planner", "updates_from_msg"]
