"""A pick-and-place cycle as a task executive runs it: the segments and their targets.

From a scene whose target region holds the pre-grasp poses of an object (as the
MotionBenchMaker importer writes them: the grasp backed off along the tool axis) the cycle
is:

1. ``pre_grasp`` (learned): to the region's centre pose;
2. ``approach`` (Cartesian): along the tool axis until the TCP is level with the object's
   centre, the object and the boards it stands on allowed to the hand;
3. ``attach``: the object becomes a part of the robot;
4. ``lift`` and ``retreat`` (Cartesian): up by ``lift`` and back out to the pre-grasp
   height, the boards allowed (the held object slides off them);
5. ``carry`` (learned, object held): to the place pre-pose, a pre-grasp pose of the region
   moved sideways to where the object fits;
6. ``place`` (Cartesian): in along the tool axis and down by ``lift`` again, the boards
   allowed;
7. ``detach``: the object is put back into the scene where the hand leaves it;
8. ``depart`` (Cartesian): back out along the tool axis, the object and boards allowed;
9. ``home`` (joint goal): the scene's start configuration.

:func:`pick_cycle` builds the segments; :func:`run_pick_cycle` runs them in process against
a :class:`~urplanner_core.library.live.LivePlanner` (the arm assumed to follow each plan to
its last point, as the fake arm does), for tests and benches; the ROS task executive sends
the same segments to the planner node.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.slab import segment_box_overlap
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError
from urplanner_core.planning import errors
from urplanner_core.planning.cartesian import CartesianRequest, plan_cartesian
from urplanner_core.planning.pipeline import PlanningRequest
from urplanner_core.scene.scene import Scene, SceneError
from urplanner_core.verify import exact_clearance
from urplanner_core.yaml_input import YamlInputError, read_yaml

#: Segment kinds.
POSE, CARTESIAN, JOINT, ATTACH, DETACH = "pose", "cartesian", "joint", "attach", "detach"
#: How far below an object's bottom face a board's top face may be to count as a support
#: (m; MotionBenchMaker's cans stand 1 cm into their shelf).
SUPPORT_GAP = 0.02
#: Sideways offsets (m, along the target region's x and y axes) tried for the place pose.
PLACE_OFFSETS = ((0.0, 0.06), (0.0, -0.06), (0.06, 0.0), (-0.06, 0.0))
#: Path tolerance (m) of the cycle's Cartesian segments: the timing's spline between the
#: solved poses (and at a two-line segment's corner) leaves the line by up to ~1.2 mm.
CORNER_TOLERANCE = 0.003


@dataclass(frozen=True)
class Segment:
    """One step of a cycle.

    Attributes:
        name: ``pre_grasp``, ``approach``, ... (module docstring).
        kind: :data:`POSE` (a learned plan to ``target``), :data:`CARTESIAN` (straight
            lines through ``waypoints``), :data:`JOINT` (a joint goal ``q_goal``),
            :data:`ATTACH` / :data:`DETACH` (of ``obj``).
        learned: the cycle expects the learned planner to answer it (no fallback).
        target: ``(4, 4)`` goal pose (base frame) of a pose segment.
        waypoints: ``(K, 4, 4)`` tool poses of a Cartesian segment (base frame).
        allowed: obstacles the hand may touch on a Cartesian segment.
        q_goal: ``(dof,)`` goal of a joint segment.
        obj: the object attached or detached.
        path_tolerance: of a Cartesian segment (m; 0 = the planner's, 1 mm).
    """

    name: str
    kind: str
    learned: bool = False
    target: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    allowed: tuple[str, ...] = ()
    q_goal: np.ndarray | None = None
    obj: str = ""
    path_tolerance: float = 0.0


@dataclass
class SegmentResult:
    """How a segment went: the MoveIt code, who answered, timing and the fraction."""

    name: str
    kind: str
    code: int
    message: str = ""
    learned: bool = False
    used_fallback: bool = False
    policy: str = ""
    planning_time: float = 0.0
    fraction: float = math.nan
    duration: float = 0.0
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Planned (fully, for a Cartesian segment) and, for a learned one, learned."""
        full = self.kind != CARTESIAN or self.fraction >= 1.0
        return self.code == errors.SUCCESS and full and not (self.learned and self.used_fallback)


def supports(scene: Scene, name: str, gap: float = SUPPORT_GAP) -> tuple[str, ...]:
    """Obstacles an object stands on: boxes whose top (world z) is within ``gap`` below
    the object's bottom, or above it by at most ``gap`` (it sinks into them), and whose
    footprint holds the object's centre."""
    boxes = scene.obstacles
    g = boxes.names.index(name)
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T

    def world(k: int) -> np.ndarray:
        """Box ``k``'s corners in the world frame, (8, 3)."""
        rot, centre = boxes.world_T_box[k][:3, :3], boxes.world_T_box[k][:3, 3]
        return (corners * boxes.half_extents[k]) @ rot.T + centre

    bottom = world(g)[:, 2].min()
    centre = boxes.world_T_box[g][:3, 3]
    out = []
    for k, other in enumerate(boxes.names):
        if k == g:
            continue
        top = world(k)[:, 2].max()
        if not (bottom - gap <= top <= bottom + gap):
            continue
        local = boxes.box_T_world[k][:3, :3] @ centre + boxes.box_T_world[k][:3, 3]
        if np.all(np.abs(local[:2]) <= boxes.half_extents[k][:2]):
            out.append(other)
    return tuple(out)


def _advanced(pose: np.ndarray, distance: float) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] = pose[:3, 3] + distance * pose[:3, 2]
    return out


def _raised(pose: np.ndarray, dz: float, up: np.ndarray) -> np.ndarray:
    out = pose.copy()
    out[:3, 3] = pose[:3, 3] + dz * up
    return out


def pick_cycle(
    scene: Scene,
    obj: str,
    lift: float = 0.02,
    place_offsets: Sequence[tuple[float, float]] = PLACE_OFFSETS,
    approach: float | None = None,
    grasp_configuration: np.ndarray | None = None,
) -> list[Segment]:
    """The segments of a cycle picking obstacle ``obj`` of ``scene`` (module docstring).

    The pre-grasp pose is the target region's centre; the approach runs along its tool
    axis by ``approach`` (m; ``None``: until the TCP is level with the object's centre;
    the importer's back-off distance gives the original grasp). The place pre-pose is the first
    of ``place_offsets`` (in the region's plane) at which the object, put down there, keeps
    clear of every obstacle but its supports. :class:`SceneError` when ``obj`` is no
    obstacle or no place fits.
    """
    boxes = scene.obstacles
    if obj not in boxes.names:
        raise SceneError(f"scene '{scene.name}': no obstacle '{obj}' to pick")
    region = scene.target_region
    pre_grasp = scene.goal_in_base(region.center, region.rotation)
    q_pre = None
    if grasp_configuration is not None:
        q_grasp = np.asarray(grasp_configuration, dtype=float)
        grasp = scene.robot.tcp_pose(q_grasp)
        back = approach if approach is not None else float(
            (grasp[:3, 3] - pre_grasp[:3, 3]) @ grasp[:3, 2]
        )
        pre_grasp = _advanced(grasp, -back)
        q_pre = backed_off(scene, q_grasp, pre_grasp, (obj, *supports(scene, obj)))
        approach = back
    g = boxes.names.index(obj)
    base_T_obj = scene.base_T_world @ boxes.world_T_box[g]
    depth = (
        float((base_T_obj[:3, 3] - pre_grasp[:3, 3]) @ pre_grasp[:3, 2])
        if approach is None
        else float(approach)
    )
    if depth <= 0.0:
        raise SceneError(f"'{obj}' is not ahead of the pre-grasp pose along the tool axis")
    grasp = _advanced(pre_grasp, depth)
    up = scene.base_T_world[:3, :3] @ np.array([0.0, 0.0, 1.0])
    boards = supports(scene, obj)
    place_pre = _place_pre_pose(scene, obj, pre_grasp, boards, place_offsets)
    place = _advanced(place_pre, depth)
    lifted = _raised(grasp, lift, up)
    return [
        Segment("pre_grasp", POSE, learned=True, target=pre_grasp)
        if q_pre is None
        else Segment("pre_grasp", JOINT, learned=True, q_goal=q_pre),
        Segment(
            "approach", CARTESIAN, waypoints=grasp[None], allowed=(obj, *boards),
            path_tolerance=CORNER_TOLERANCE,
        ),  # fmt: skip
        Segment("attach", ATTACH, obj=obj),
        Segment(
            "retreat", CARTESIAN, waypoints=np.stack([lifted, _raised(pre_grasp, lift, up)]),
            allowed=boards, path_tolerance=CORNER_TOLERANCE,
        ),  # fmt: skip
        Segment("carry", POSE, learned=True, target=_raised(place_pre, lift, up)),
        Segment(
            "place", CARTESIAN, waypoints=np.stack([_raised(place, lift, up), place]),
            allowed=boards, path_tolerance=CORNER_TOLERANCE,
        ),  # fmt: skip
        Segment("detach", DETACH, obj=obj),
        Segment(
            "depart", CARTESIAN, waypoints=place_pre[None], allowed=(obj, *boards),
            path_tolerance=CORNER_TOLERANCE,
        ),  # fmt: skip
        Segment("home", JOINT, q_goal=scene.start_configuration.copy()),
    ]


def backed_off(
    scene: Scene, q_grasp: np.ndarray, pre_grasp: np.ndarray, allowed: tuple[str, ...]
) -> np.ndarray:
    """The pre-grasp configuration on the grasp configuration's arm branch: the end of the
    straight tool line from ``q_grasp`` back to ``pre_grasp`` (:class:`SceneError` if the
    line is blocked)."""
    answer = plan_cartesian(
        scene, exact_clearance(scene), CartesianRequest(pre_grasp[None], q_grasp,
                                                        allowed_contacts=allowed),
    )  # fmt: skip
    if not answer.complete:
        raise SceneError(f"the grasp cannot back off to its pre-grasp pose: {answer.message}")
    return np.array(answer.trajectory.positions[-1], dtype=float)


def _place_pre_pose(
    scene: Scene,
    obj: str,
    pre_grasp: np.ndarray,
    boards: tuple[str, ...],
    offsets: Sequence[tuple[float, float]],
) -> np.ndarray:
    """The first sideways shift of the pre-grasp pose where the object fits when put down
    there (moved by the same shift): its 12 edges and 3 axes, as segments, overlap none of
    the obstacles but ``boards`` expanded by the safety offset."""
    boxes = scene.obstacles
    g = boxes.names.index(obj)
    others = [k for k in range(boxes.count) if k != g and boxes.names[k] not in boards]
    kept = Boxes(
        tuple(boxes.names[k] for k in others),
        boxes.world_T_box[others],
        boxes.half_extents[others],
    ).transformed(scene.base_T_world).expanded(scene.safety_offset)
    base_T_obj = scene.base_T_world @ boxes.world_T_box[g]
    signs = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if np.count_nonzero(signs[i] != signs[j]) == 1]  # fmt: skip
    local_a = np.vstack([signs[[i for i, _ in pairs]], -np.eye(3)]) * boxes.half_extents[g]
    local_b = np.vstack([signs[[j for _, j in pairs]], np.eye(3)]) * boxes.half_extents[g]
    rot, centre = base_T_obj[:3, :3], base_T_obj[:3, 3]
    for dx, dy in offsets:
        shift = dx * pre_grasp[:3, 0] + dy * pre_grasp[:3, 1]
        p_a = local_a @ rot.T + centre + shift
        p_b = local_b @ rot.T + centre + shift
        if not np.any(segment_box_overlap(p_a, p_b, kept) > 0.0):
            out = pre_grasp.copy()
            out[:3, 3] += shift
            return out
    raise SceneError(f"no place pose for '{obj}' fits beside it ({len(offsets)} tried)")


def run_pick_cycle(
    live: LivePlanner,
    segments: Sequence[Segment],
    q_start: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> list[SegmentResult]:
    """Run ``segments`` in process on ``live`` (module docstring), the arm taken to each
    plan's last point; stops at the first segment that fails. Returns a row per segment
    run."""
    q = np.array(live.scene.start_configuration if q_start is None else q_start, dtype=float)
    rng = rng if rng is not None else np.random.default_rng(0)
    rows: list[SegmentResult] = []
    for seg in segments:
        if seg.kind in (ATTACH, DETACH):
            try:
                result = live.update([ObstacleUpdate(seg.kind, seg.obj)], q_start=q)
            except SceneUpdateError as exc:
                rows.append(SegmentResult(seg.name, seg.kind, errors.FAILURE, str(exc)))
                break
            rows.append(SegmentResult(seg.name, seg.kind, errors.SUCCESS, result.message))
            continue
        if seg.kind == CARTESIAN:
            request = CartesianRequest(
                seg.waypoints, q, allowed_contacts=seg.allowed,
                path_tolerance=seg.path_tolerance,
            )  # fmt: skip
            answer = live.route("").state.pipeline.plan_cartesian(request)
            row = SegmentResult(
                seg.name, seg.kind, answer.error_code, answer.message,
                planning_time=answer.planning_time, fraction=answer.fraction,
                policy="cartesian",
            )  # fmt: skip
            trajectory = answer.trajectory
        else:
            request = (
                PlanningRequest(seg.target, q)
                if seg.kind == POSE
                else PlanningRequest(None, q, q_goal=seg.q_goal)
            )
            answer = live.plan(request, rng)
            row = SegmentResult(
                seg.name, seg.kind, answer.error_code, answer.message, learned=seg.learned,
                used_fallback=answer.used_fallback, policy=answer.policy_used,
                planning_time=answer.planning_time,
            )  # fmt: skip
            trajectory = answer.trajectory
        if trajectory is not None:
            row.duration = float(trajectory.times[-1])
            q = np.array(trajectory.positions[-1], dtype=float)
        rows.append(row)
        if not row.ok:
            break
    return rows


@dataclass(frozen=True)
class PickTask:
    """A pick-and-place task file (``models/tasks/*.yaml``): the scene, the object, and
    optionally its grasp configuration, the approach distance and the lift (m)."""

    scene: str
    obj: str
    grasp_configuration: np.ndarray | None = None
    approach: float | None = None
    lift: float = 0.02

    def segments(self, scene: Scene) -> list[Segment]:
        """The cycle's segments in ``scene`` (:func:`pick_cycle`)."""
        return pick_cycle(
            scene, self.obj, lift=self.lift, approach=self.approach,
            grasp_configuration=self.grasp_configuration,
        )  # fmt: skip


TASK_KEYS = ("scene", "object", "grasp_configuration", "approach", "lift")


def load_pick_task(path: str | Path) -> PickTask:
    """Read a task file (:class:`SceneError` naming the file and key when it is
    malformed)."""
    source = Path(path)
    try:
        data = read_yaml(source, "pick task")
    except YamlInputError as exc:
        raise SceneError(str(exc)) from None
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a pick task must be a YAML mapping")
    unknown = sorted(set(data) - set(TASK_KEYS))
    if unknown:
        raise SceneError(f"{source}: unknown keys {unknown} (known: {', '.join(TASK_KEYS)})")
    for key in ("scene", "object"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise SceneError(f"{source}: '{key}' must be a non-empty string")
    grasp = data.get("grasp_configuration")
    if grasp is not None:
        try:
            grasp = np.array(grasp, dtype=float)
        except (TypeError, ValueError):
            raise SceneError(f"{source}: 'grasp_configuration' must be numbers") from None
        if grasp.ndim != 1 or not np.all(np.isfinite(grasp)):
            raise SceneError(f"{source}: 'grasp_configuration' must be finite joint positions")
    numbers = {}
    for key in ("approach", "lift"):
        value = data.get(key)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(value) and value >= 0.0
        ):
            raise SceneError(f"{source}: '{key}' must be a number >= 0 (m), got {value!r}")
        numbers[key] = float(value)
    return PickTask(
        data["scene"], data["object"], grasp, numbers.get("approach"), numbers.get("lift", 0.02)
    )
