"""A start within the safety margin: the short joint line out of it that planning begins with.

Every path is planned in the parameterized space, where a link segment may not come within
r_k + a_o of an obstacle. A robot may stand closer than that (a tight cell's own start, an
arm stopped near a shelf) while its capsules, and so its meshes, are still clear of the
obstacles themselves. MoveIt plans from such a state; so does the planner:

- :func:`escape_path` finds the nearest configuration out of the margin (drawn in growing
  joint-space balls around the start, deterministically) whose straight joint line from the
  start keeps every capsule out of the *real* boxes (r_k only, a_o = 0), checked every
  :data:`ESCAPE_STEP` rad. The capsules enclose the collision meshes (the robot's fitted
  radii), so the line keeps the meshes out of the obstacles too; the exact check of the
  whole timed trajectory confirms it, as for every plan.
- The planner service plans from the line's end and puts the line in front of the answer
  (:func:`~urplanner_core.planning.request.resolve`). Where the capsules themselves reach
  into a box (they are up to ~2.5 cm wider than the Panda's hand), the service takes the
  exact mesh check instead (``line_free``): a robot state out of contact, with a line out
  of the margin that the exact check clears every :data:`ESCAPE_STEP` rad, is planned from.
- A scene whose own start is in the margin loads (unless a link's axis runs inside an
  obstacle: :func:`~urplanner_core.scene.scene.check_scene_semantics`), and the trainer
  and the classical expert start from :func:`planning_start`, the end of its escape line
  (the capsule rule, else the exact one); the MoveIt importer checks it at import.

A start whose meshes touch a box is refused: no escape is needed to call that a collision.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.scene.scene import Scene, SceneError, capsule_boxes

#: Max-norm radii (rad) of the balls the escape's end is drawn from, smallest first.
ESCAPE_RADII = (0.05, 0.1, 0.2, 0.35, 0.5)
#: Configurations drawn per ball.
ESCAPE_SAMPLES = 256
#: Lines tried per ball, nearest end first.
ESCAPE_LINES = 24
#: Resolution (rad) of the escape line's capsule check.
ESCAPE_STEP = 0.005


def capsules_overlap(scene: Scene, q: np.ndarray, boxes: Boxes) -> np.ndarray:
    """``(B,)`` True where a capsule of ``q (B, dof)`` overlaps one of ``boxes``
    (:func:`capsule_boxes`)."""
    if boxes.count == 0:
        return np.zeros(len(q), dtype=bool)
    p_start, p_end, _ = scene.robot.segment_points(np.atleast_2d(q))
    overlap = segment_box_overlap(p_start, p_end, boxes, scene.segment_pad)
    return np.any(overlap > 0.0, axis=(-2, -1))


def _line(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The straight joint line ``q_from`` → ``q_to``, every :data:`ESCAPE_STEP` rad."""
    n = max(1, int(np.ceil(np.abs(q_to - q_from).max() / ESCAPE_STEP - 1e-12)))
    return q_from + np.linspace(0.0, 1.0, n + 1)[:, None] * (q_to - q_from)


def margin_overlap(scene: Scene, q: np.ndarray) -> np.ndarray:
    """``(B,)`` True where ``q (B, dof)`` is outside the joint limits or a segment overlaps
    an obstacle expanded by its r_k + a_o: the parameterized space's collision test
    (:func:`urplanner_core.env.space.in_collision` is this one). Only the boxes a segment
    can reach are tested (:attr:`Scene.reachable_obstacles`)."""
    robot = scene.robot
    outside = ~robot.within_limits(q)
    boxes = scene.reachable_obstacles
    if boxes.count == 0:
        return outside
    p_start, p_end, _ = robot.segment_points(q)
    overlap = segment_box_overlap(p_start, p_end, boxes, scene.segment_pad)
    return outside | np.any(overlap > 0.0, axis=(-2, -1))


def escape_path(
    scene: Scene,
    q: np.ndarray,
    line_free: Callable[[np.ndarray], bool] | None = None,
) -> np.ndarray | None:
    """``(2, dof)`` the start ``q`` and the nearest configuration out of the safety margin
    whose straight line from ``q`` is clear (module docstring); ``None`` when ``q`` is out
    of the margin already (no escape needed) or no drawn line qualifies.

    ``line_free`` decides whether a line ``(2, dof)`` is clear (the service passes the exact
    mesh check); by default every capsule stays out of the real obstacles along it, checked
    every :data:`ESCAPE_STEP` rad, and a start whose capsules overlap one has no escape.
    Deterministic: the same scene and start give the same escape.
    """
    q = np.asarray(q, dtype=float)
    robot = scene.robot
    if not margin_overlap(scene, q[None])[0]:
        return None
    if line_free is None:
        boxes = capsule_boxes(scene)
        if capsules_overlap(scene, q[None], boxes)[0]:
            return None

        def line_free(line: np.ndarray) -> bool:
            return not capsules_overlap(scene, _line(line[0], line[1]), boxes).any()

    rng = np.random.default_rng(0)
    for radius in ESCAPE_RADII:
        ends = np.clip(
            q + radius * rng.uniform(-1.0, 1.0, (ESCAPE_SAMPLES, robot.dof)),
            robot.lower,
            robot.upper,
        )
        ends = ends[~margin_overlap(scene, ends)]
        order = np.argsort(np.abs(ends - q).max(axis=1), kind="stable")
        for end in ends[order[:ESCAPE_LINES]]:
            line = np.stack([q, end])
            if line_free(line):
                return line
    return None


def planning_start(scene: Scene) -> np.ndarray:
    """Where planning from the scene's start configuration begins (the trainer, the
    classical expert): the start itself, or, for a start within the safety margin, the end
    of its escape line (:func:`escape_path`: the capsule rule, else lines the exact mesh
    check clears, as the service escapes; computed once per scene). :class:`SceneError`
    for a start within the margin that touches an obstacle or has no escape."""
    cached = scene.__dict__.get("_planning_start")
    if cached is not None:
        return cached
    start = scene.start_configuration
    if not margin_overlap(scene, start[None])[0]:
        end = start
    else:
        path = escape_path(scene, start)
        if path is None:
            path = _exact_escape(scene, start)
        end = path[-1].copy()
        end.setflags(write=False)
    object.__setattr__(scene, "_planning_start", end)
    return end


def _exact_escape(scene: Scene, start: np.ndarray) -> np.ndarray:
    """The escape of a scene start whose capsules reach into a box, by the exact check."""
    from urplanner_core.scene.exact import exact_checker  # pinocchio + coal: only here

    where = str(scene.source) if scene.source else f"scene '{scene.name}'"
    exact = exact_checker(scene)
    dist = float(exact.distances(start[None]).min())
    if dist <= 0.0:
        raise SceneError(
            f"{where}: key 'start_configuration': the start is in contact with an obstacle "
            f"(exact distance {dist:.4f} m)"
        )
    path = escape_path(
        scene, start, lambda line: exact.is_collision_free(line, max_step=ESCAPE_STEP)
    )
    if path is None:
        raise SceneError(
            f"{where}: key 'start_configuration': the start is within the safety margin "
            f"a_r + a_o (exact clearance {dist:.4f} m), and {escape_refusal(scene, start)}"
        )
    return path


def escape_refusal(scene: Scene, q: np.ndarray) -> str:
    """Why a start within the margin has no escape (for the error message)."""
    return (
        f"no straight joint line of up to {ESCAPE_RADII[-1]:g} rad leads out of the margin "
        "clear of the obstacles"
    )
