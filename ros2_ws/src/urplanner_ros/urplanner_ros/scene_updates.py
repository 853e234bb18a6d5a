"""Live scene updates and the policy library in ``planner_server`` (the node part, thin).

The core does the work (:class:`~urplanner_core.library.live.LivePlanner`: validation,
atomic swap, retrieval, exact check, background training); this module converts
``UpdateScene`` requests (``ObstacleUpdate`` = ``shape_msgs/SolidPrimitive`` + pose, like
MoveIt's ``CollisionObject``) to core updates in the scene's world frame (the poses as
arrays, all at once), refuses a request over the cap on its ids alone before converting it,
declares the library parameters (:data:`PARAMETERS`) and builds the planner from them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from shape_msgs.msg import SolidPrimitive

from urplanner_core.geometry.boxes import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.library.auto_train import (
    DEFAULT_MAX_ENTRIES,
    DEFAULT_SETTLE_S,
    DEFAULT_TRAIN_ARGS,
    DEFAULT_VALIDATION_GOALS,
    SubPolicyTrainer,
)
from urplanner_core.library.library import LibraryError, PolicyLibrary
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.updates import (
    ObstacleUpdate,
    SceneUpdateError,
    cap_problem,
    count_after,
    short_name,
)
from urplanner_core.planning.pipeline import PipelineConfig
from urplanner_core.scene.scene import Scene
from urplanner_msgs_py.msg import ObstacleUpdate as ObstacleUpdateMsg
from urplanner_msgs_py.srv import UpdateScene
from urplanner_ros.params import Param

#: Parameters of the library and the background training (merged into the node's table).
PARAMETERS: dict[str, Param] = {
    "library": Param(
        "",
        "Policy library folder (library.yaml; created if missing) whose sub-policies answer "
        "when no policy was trained for the current scene (empty = no library). A file, or "
        "a manifest that does not load, refuses the start.",
    ),
    "auto_train": Param(
        True,
        "When no sub-policy applies to a request, train one in the background and add it "
        "to the library if it passes validation (needs 'library'; off, with a warning, for "
        "a library under the shipped models/: name a writable library folder of your own).",
    ),
    "auto_train_episodes": Param(300, "Episodes of each background training.", low=1),
    "auto_train_dir": Param(
        "", "Run folders of the background trainings (empty = LIBRARY/auto_runs)."
    ),
    "auto_train_settle": Param(
        DEFAULT_SETTLE_S,
        "Seconds the scene must stay unchanged before a request starts a background "
        "training for it (a moving obstacle trains nothing until it stops).",
        low=0.0,
    ),
    "auto_train_max_entries": Param(
        DEFAULT_MAX_ENTRIES,
        "Most background-trained entries the library keeps: a new one evicts the oldest "
        "(hand-built and library-build entries are never evicted).",
        low=1,
    ),
    "auto_train_validation_goals": Param(
        DEFAULT_VALIDATION_GOALS,
        "Goals of the validation gate: a trained sub-policy joins the library only if it "
        "answers more of them learned than what answered before (0 = no gate).",
        low=0,
    ),
}

_OPERATIONS = {
    ObstacleUpdateMsg.ADD: "add",
    ObstacleUpdateMsg.MOVE: "move",
    ObstacleUpdateMsg.REMOVE: "remove",
    ObstacleUpdateMsg.ATTACH: "attach",
    ObstacleUpdateMsg.DETACH: "detach",
}
_SHAPES = {SolidPrimitive.BOX: "box", SolidPrimitive.CYLINDER: "cylinder"}


def updates_from_msg(
    request: UpdateScene.Request,
    scene: Scene,
    base_frame: str,
    frames: Mapping[str, np.ndarray],
) -> list[ObstacleUpdate]:
    """Core updates (world frame) of an ``UpdateScene`` request. Raises
    :class:`SceneUpdateError` for an unknown operation, shape or frame, or a quaternion
    that is not a finite unit one. The poses are converted as arrays, all at once."""
    frame = request.header.frame_id or base_frame
    if frame == base_frame:
        base_T_frame = np.eye(4)
    elif frame in frames:
        base_T_frame = frames[frame]
    else:
        known = ", ".join(sorted({base_frame, *frames}))
        raise SceneUpdateError(f"unknown frame {short_name(frame)} (known: {known})")
    world_T_frame = scene.world_T_base @ base_T_frame
    fields = []  # (operation, id, shape, dimensions)
    posed: list[int] = []  # the updates with a pose (add, move)
    positions: list[tuple[float, float, float]] = []
    quats: list[tuple[float, float, float, float]] = []
    for k, msg in enumerate(request.updates):
        operation = _OPERATIONS.get(msg.operation)
        if operation is None:
            raise SceneUpdateError(
                f"update {k} ({short_name(msg.id)}): unknown operation {msg.operation}"
            )
        shape = _SHAPES.get(msg.primitive.type, f"type {msg.primitive.type}")
        if operation != "add":
            shape = "box"
        fields.append((operation, msg.id, shape, tuple(msg.primitive.dimensions)))
        if operation in ("add", "move"):
            p, q = msg.pose.position, msg.pose.orientation
            posed.append(k)
            positions.append((p.x, p.y, p.z))
            quats.append((q.x, q.y, q.z, q.w))
    world_p = np.zeros((0, 3))
    world_q = np.zeros((0, 4))
    if posed:
        quat = np.array(quats, dtype=float)
        norm = np.linalg.norm(quat, axis=1)
        bad = np.flatnonzero(~np.isfinite(quat).all(axis=1) | ~(np.abs(norm - 1.0) <= 1e-3))
        if bad.size:
            k = posed[int(bad[0])]
            raise SceneUpdateError(
                f"update {k} ({short_name(fields[k][1])}): orientation must be a finite "
                "unit quaternion"
            )
        frame_T_box = np.tile(np.eye(4), (len(posed), 1, 1))
        frame_T_box[:, :3, :3] = quat_xyzw_to_matrix(quat / norm[:, None])
        frame_T_box[:, :3, 3] = positions
        world_T_box = world_T_frame @ frame_T_box
        world_p = world_T_box[:, :3, 3]
        world_q = matrix_to_quat_xyzw(world_T_box[:, :3, :3])
    pose_of = dict(zip(posed, zip(world_p.tolist(), world_q.tolist(), strict=True), strict=True))
    out = []
    for k, (operation, name, shape, dims) in enumerate(fields):
        position, orientation = pose_of.get(k, ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
        out.append(
            ObstacleUpdate(operation, name, shape, dims, tuple(position), tuple(orientation))
        )
    return out


def live_planner(
    scene: Scene,
    policies: str | None,
    config: PipelineConfig,
    values: Mapping[str, object],
    log: Callable[[str], None],
    warn: Callable[[str], None] | None = None,
) -> LivePlanner:
    """The node's planner: the scene's policies, the library and its trainer as the
    parameters ``values`` say.

    Raises :class:`LibraryError` (a :class:`~urplanner_core.errors.UserError`: the node
    does not start) when ``library`` names a file, or a library whose manifest or entries
    do not load; the message names the file and what is wrong, and nothing is written.
    With ``auto_train`` on, a library or run folder under the shipped ``models/`` is served
    read-only: auto-training is turned off with a warning (``warn``, default ``log``) that
    says to name a writable library folder, and nothing is copied or written.
    """
    warn = warn or log
    library = None
    trainer = None
    if values["library"]:
        root = Path(str(values["library"]))
        try:
            library = PolicyLibrary.load(root, create=True)
        except LibraryError as exc:
            raise LibraryError(f"parameter 'library': {exc}") from None
        log(f"policy library {root}: {', '.join(library.names()) or 'empty'}")
        if values["auto_train"]:
            args = list(DEFAULT_TRAIN_ARGS)
            args[args.index("--episodes") + 1] = str(int(values["auto_train_episodes"]))
            workdir = Path(str(values["auto_train_dir"]) or root / "auto_runs")
            try:
                trainer = SubPolicyTrainer(
                    library,
                    workdir,
                    args,
                    on_added=lambda e: log(
                        f"sub-policy '{e.name}' trained, validated and added to the library"
                    ),
                    on_error=lambda m: warn(f"background training failed: {m}"),
                    settle_s=float(values["auto_train_settle"]),
                    max_entries=int(values["auto_train_max_entries"]),
                    validation_goals=int(values["auto_train_validation_goals"]),
                    config=config,
                    on_note=log,
                )
            except LibraryError as exc:
                warn(f"auto_train is off: {exc}")
    return LivePlanner(scene, policies, config, library, trainer)


def handle(
    planner: LivePlanner,
    request: UpdateScene.Request,
    response: UpdateScene.Response,
    base_frame: str,
    frames: Mapping[str, np.ndarray],
    q_start: np.ndarray | None = None,
    max_obstacles: int | None = None,
) -> UpdateScene.Response:
    """Apply an ``UpdateScene`` request to ``planner`` and fill ``response``; a refused
    one fills the reason and changes nothing.

    ``q_start``: the robot's configuration (the latest joint states; ``None``: the scene's
    start configuration): where the hand is for ATTACH and DETACH, and the start state an
    update must not put in collision, unless the request's
    ``allow_start_collision``. ``max_obstacles``: the cap on the obstacles afterwards,
    checked on the ids alone before anything else, so an oversized request is refused at
    once. The message summarizes (counts per operation, the first names)."""
    try:
        operations = ((_OPERATIONS.get(m.operation, ""), m.id) for m in request.updates)
        problem = cap_problem(
            count_after(planner.scene.obstacles.names, operations), max_obstacles
        )
        if problem is not None:
            raise SceneUpdateError(problem)
        updates = updates_from_msg(request, planner.scene, base_frame, frames)
        result = planner.update(
            updates, q_start, bool(request.allow_start_collision), max_obstacles
        )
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
