"""Import MoveIt planning scenes (``moveit_msgs/PlanningScene`` YAML) as URPlanner scenes.

``world.collision_objects`` with BOX primitives map to boxes directly; CYLINDER primitives
(``dimensions: [height, radius]``, axis = local z) map to their bounding oriented box.
Meshes and other primitives are rejected with an error naming the object. A
``moveit_msgs/MotionPlanRequest`` YAML (as MotionBenchMaker writes) optionally supplies the
start state and a joint-space goal whose TCP pose becomes the target region.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from urplanner_core.geometry.boxes import Boxes, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.robot.model import load_robot
from urplanner_core.scene.escape import planning_start
from urplanner_core.scene.goals import REFUSALS, GoalCheck, region_acceptance
from urplanner_core.scene.scene import (
    Scene,
    SceneError,
    TargetRegion,
    check_scene_semantics,
    scene_from_dict,
)
from urplanner_core.yaml_input import YamlInputError, read_yaml

#: shape_msgs/SolidPrimitive type constants.
_BOX, _SPHERE, _CYLINDER, _CONE = 1, 2, 3, 4
_TYPE_NAMES = {"box": _BOX, "sphere": _SPHERE, "cylinder": _CYLINDER, "cone": _CONE}

#: ``pregrasp="auto"`` searches back-off distances in these steps (m) up to this bound (m).
PREGRASP_STEP = 0.005
PREGRASP_MAX = 0.30
#: Goals sampled (with this seed) when checking what the service accepts of a region.
CHECK_SAMPLES = 2000
CHECK_SEED = 0


def _read_yaml(path: Path) -> Mapping[str, object]:
    try:
        data = read_yaml(path, "MoveIt YAML")
    except YamlInputError as exc:
        raise SceneError(str(exc)) from None
    if not isinstance(data, Mapping):
        raise SceneError(f"{path}: a MoveIt message YAML must be a mapping")
    return data


def _numbers(value: object, source: Path, key: str, n: int | None = None) -> np.ndarray:
    """A list of ``n`` finite numbers, else :class:`SceneError` naming ``source`` and ``key``."""
    if not isinstance(value, list | tuple) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        raise SceneError(f"{source}: key '{key}': must be a list of numbers, got {value!r:.80}")
    if n is not None and len(value) != n:
        raise SceneError(f"{source}: key '{key}': must have {n} numbers, got {len(value)}")
    try:
        out = np.array([float(v) for v in value])
    except OverflowError:
        raise SceneError(f"{source}: key '{key}': a number is too large") from None
    if not np.all(np.isfinite(out)):
        raise SceneError(f"{source}: key '{key}': must be finite, got {out.tolist()}")
    return out


def _xyz(value: object, source: Path, key: str, names: str) -> object:
    """A ``{x: .., y: .., z: ..}`` mapping (geometry_msgs style) as a list; every one of
    ``names`` is required (a partial mapping is refused, not filled with zeros)."""
    if not isinstance(value, Mapping):
        return value
    missing = [n for n in names if n not in value]
    unknown = [str(k) for k in value if k not in names]
    if missing or unknown:
        what = [f"missing {', '.join(missing)}"] if missing else []
        what += [f"unknown {', '.join(unknown)}"] if unknown else []
        raise SceneError(f"{source}: key '{key}': needs {', '.join(names)} ({'; '.join(what)})")
    return [value[n] for n in names]


def _primitive_type(value: object, source: Path, key: str) -> int:
    if isinstance(value, str) and value.lower() in _TYPE_NAMES:
        return _TYPE_NAMES[value.lower()]
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise SceneError(f"{source}: key '{key}': unknown primitive type {value!r}")


def _pose(pose: object, source: Path, key: str) -> np.ndarray:
    if not isinstance(pose, Mapping) or "position" not in pose or "orientation" not in pose:
        raise SceneError(f"{source}: key '{key}': needs position and orientation")
    pos = _xyz(pose["position"], source, f"{key}.position", "xyz")
    quat = _xyz(pose["orientation"], source, f"{key}.orientation", "xyzw")
    p = _numbers(pos, source, f"{key}.position", 3)
    q = _numbers(quat, source, f"{key}.orientation", 4)
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > 1e-3:
        raise SceneError(f"{source}: key '{key}.orientation': quaternion not unit ({norm:.6f})")
    out = np.eye(4)
    out[:3, :3] = quat_xyzw_to_matrix(q / norm)
    out[:3, 3] = p
    return out


def _planning_scene_objects(source: Path) -> list[tuple[str, list[dict[str, object]]]]:
    """``(object id, its boxes)`` per collision object of a PlanningScene YAML."""
    data = _read_yaml(source)
    world = data.get("world")
    if not isinstance(world, Mapping) or "collision_objects" not in world:
        raise SceneError(f"{source}: key 'world.collision_objects': missing")
    objects = world["collision_objects"] or []
    out: list[tuple[str, list[dict[str, object]]]] = []
    for i, obj in enumerate(objects):
        key = f"world.collision_objects[{i}]"
        if not isinstance(obj, Mapping):
            raise SceneError(f"{source}: key '{key}': must be a mapping")
        obj_id = str(obj.get("id") or f"object{i}")
        if obj.get("meshes"):
            raise SceneError(f"{source}: key '{key}.meshes': mesh objects are not supported")
        object_T = _pose(obj["pose"], source, f"{key}.pose") if "pose" in obj else np.eye(4)
        primitives = obj.get("primitives") or []
        poses = obj.get("primitive_poses") or []
        if len(primitives) != len(poses):
            raise SceneError(f"{source}: key '{key}': primitives and primitive_poses differ")
        boxes: list[dict[str, object]] = []
        for k, (prim, pose) in enumerate(zip(primitives, poses, strict=True)):
            pkey = f"{key}.primitives[{k}]"
            if not isinstance(prim, Mapping):
                raise SceneError(f"{source}: key '{pkey}': must be a mapping")
            kind = _primitive_type(prim.get("type"), source, f"{pkey}.type")
            dims = _numbers(prim.get("dimensions", []), source, f"{pkey}.dimensions")
            if kind == _BOX and dims.shape == (3,):
                size = dims
            elif kind == _CYLINDER and dims.shape == (2,):
                height, radius = dims
                size = np.array([2 * radius, 2 * radius, height])
            else:
                raise SceneError(
                    f"{source}: key '{pkey}': only BOX [x y z] and CYLINDER [h r] are supported"
                )
            if np.any(size <= 0):
                raise SceneError(f"{source}: key '{pkey}.dimensions': must be > 0")
            world_T_prim = object_T @ _pose(pose, source, f"{key}.primitive_poses[{k}]")
            name = obj_id if len(primitives) == 1 else f"{obj_id}_{k}"
            boxes.append(
                {
                    "name": name,
                    "center": world_T_prim[:3, 3].tolist(),
                    "size": size.tolist(),
                    "orientation": matrix_to_quat_xyzw(world_T_prim[:3, :3]).tolist(),
                }
            )
        out.append((obj_id, boxes))
    return out


def planning_scene_boxes(path: str | os.PathLike[str]) -> list[dict[str, object]]:
    """Obstacle boxes (scene-format dicts, world frame) of a PlanningScene YAML."""
    return [box for _, boxes in _planning_scene_objects(Path(path)) for box in boxes]


def _joint_values(
    mapping: Mapping[str, float], joints: Sequence[str], source: Path, key: str
) -> np.ndarray:
    """``mapping``'s values for ``joints``, in order (:class:`SceneError` naming a missing
    joint)."""
    missing = [j for j in joints if j not in mapping]
    if missing:
        raise SceneError(
            f"{source}: key '{key}': no value for joint{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} (has {', '.join(mapping) or 'none'})"
        )
    return np.array([mapping[j] for j in joints])


def _request_joints(
    req: Mapping[str, object], joints: Sequence[str], source: Path
) -> tuple[np.ndarray, np.ndarray]:
    """Start and joint-space goal of a MotionPlanRequest, every value checked and named."""

    def get(data: object, key: str, path: str) -> object:
        if not isinstance(data, Mapping) or key not in data:
            raise SceneError(f"{source}: key '{path}{key}': missing in MotionPlanRequest")
        return data[key]

    js = get(get(req, "start_state", ""), "joint_state", "start_state.")
    names = get(js, "name", "start_state.joint_state.")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise SceneError(f"{source}: key 'start_state.joint_state.name': must be joint names")
    key = "start_state.joint_state.position"
    positions = _numbers(get(js, "position", "start_state.joint_state."), source, key)
    if len(positions) != len(names):
        raise SceneError(
            f"{source}: key '{key}': {len(positions)} positions for {len(names)} joint names"
        )
    start = _joint_values(dict(zip(names, positions, strict=True)), joints, source, key)
    goals = get(req, "goal_constraints", "")
    if not isinstance(goals, list) or not goals:
        raise SceneError(f"{source}: key 'goal_constraints': must be a non-empty list")
    constraints = get(goals[0], "joint_constraints", "goal_constraints[0].")
    if not isinstance(constraints, list):
        raise SceneError(f"{source}: key 'goal_constraints[0].joint_constraints': must be a list")
    goal_map: dict[str, float] = {}
    for i, c in enumerate(constraints):
        ckey = f"goal_constraints[0].joint_constraints[{i}]"
        name = get(c, "joint_name", f"{ckey}.")
        if not isinstance(name, str):
            raise SceneError(f"{source}: key '{ckey}.joint_name': must be a joint name")
        goal_map[name] = float(_numbers([get(c, "position", f"{ckey}.")], source, ckey)[0])
    goal = _joint_values(goal_map, joints, source, "goal_constraints[0].joint_constraints")
    return start, goal


def read_request_joints(
    request_path: str | os.PathLike[str], joints: Sequence[str]
) -> tuple[np.ndarray, np.ndarray]:
    """The start state and the joint-space goal (``goal_constraints[0]``) of a
    MotionPlanRequest YAML, ``(dof,)`` each in the order of ``joints``, as the import reads
    them (the start not clipped); :class:`SceneError` names a missing or malformed key."""
    source = Path(request_path)
    return _request_joints(_read_yaml(source), joints, source)


# --- what the planner service accepts of a target region -------------------------------

_KIND_TEXT = {
    "reach": "beyond the arm's reach",
    "obstacle": "inside an obstacle",
    "margin": "within the safety margin a_r + a_o of an obstacle",
}


def _percent(share: float) -> str:
    """``share`` (0..1) as a percentage; never rounds a nonzero share to 0 or 100 %."""
    text = f"{100.0 * share:.1f}"
    if (text in ("0.0", "100.0")) and 0.0 < share < 1.0:
        text = f"{100.0 * share:.2f}"
    return f"{text} %"


@dataclass(frozen=True)
class RegionReport:
    """Which share of a scene's target region the planner service accepts, and why not.

    Attributes:
        samples: number of goals drawn uniformly from the region (as
            :func:`~urplanner_core.scene.goals.region_acceptance` draws them).
        accepted: share of them the service accepts (:class:`GoalCheck`).
        refused: share refused per kind (``"reach"``, ``"obstacle"``, ``"margin"``).
        by_obstacle: for ``"obstacle"`` and ``"margin"``, ``(obstacle name, share)`` of the
            samples that obstacle refuses (the first box containing the goal, as in
            :meth:`GoalCheck.refusal`), most frequent first (ties by name); only kinds
            with refusals.
        corners_refused: how many of the region's centre and 8 corners are refused.
    """

    samples: int
    accepted: float
    refused: Mapping[str, float]
    by_obstacle: Mapping[str, tuple[tuple[str, float], ...]]
    corners_refused: int = 0

    @property
    def fully_accepted(self) -> bool:
        """Whether every sampled goal, the centre and the corners are accepted."""
        return self.accepted >= 1.0 and self.corners_refused == 0

    def refusal_text(self, mark: Sequence[str] = ()) -> str:
        """The refused shares by kind, with the obstacles responsible (names in ``mark``
        get a ``(grasp object)`` note); ``""`` when nothing is refused."""
        parts = []
        for kind in REFUSALS:
            share = self.refused.get(kind, 0.0)
            if share <= 0.0:
                continue
            text = f"{_percent(share)} {_KIND_TEXT[kind]}"
            names = self.by_obstacle.get(kind, ())
            if names:
                listed = ", ".join(
                    f"'{n}'{' (grasp object)' if n in mark else ''} {_percent(v)}"
                    for n, v in names
                )
                text += f" ({listed})"
            parts.append(text)
        if self.corners_refused and not parts:
            parts.append(f"{self.corners_refused} of the region's centre and 8 corners")
        return ", ".join(parts)

    def line(self, mark: Sequence[str] = ()) -> str:
        """One line: ``target region: 97.3 % of 2000 sampled goals accepted by the planner
        service; refused: 2.7 % within the safety margin ... ('box' 2.7 %)``."""
        text = (
            f"target region: {_percent(self.accepted)} of {self.samples} sampled goals "
            "accepted by the planner service"
        )
        refusals = self.refusal_text(mark)
        if refusals:
            text += f"; refused: {refusals}"
        return text


def _base_points(scene: Scene, world_points: np.ndarray) -> np.ndarray:
    return world_points @ scene.base_T_world[:3, :3].T + scene.base_T_world[:3, 3]


def _region_points(region: TargetRegion, samples: int, seed: int) -> np.ndarray:
    """World positions checked for a region: its centre, its 8 corners, then the
    ``samples`` goals :func:`region_acceptance` draws with ``seed`` (same order)."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    corners = region.center + 0.5 * signs * region.size
    drawn, _ = region.sample(np.random.default_rng(seed), samples)
    return np.vstack([region.center[None], corners, drawn])


def _first_containing(boxes: Boxes, p_base: np.ndarray) -> np.ndarray:
    """Index of the first box (base frame) containing each point, ``-1`` where none."""
    inv = boxes.box_T_world
    local = np.einsum("gij,bj->bgi", inv[:, :3, :3], p_base) + inv[None, :, :3, 3]
    inside = np.all(np.abs(local) < boxes.half_extents[None], axis=2)
    return np.where(inside.any(axis=1), inside.argmax(axis=1), -1)


def region_report(
    scene: Scene, samples: int = CHECK_SAMPLES, seed: int = CHECK_SEED
) -> RegionReport:
    """How much of ``scene``'s target region the planner service accepts, and why not.

    The shares are :func:`~urplanner_core.scene.goals.region_acceptance` ``(scene,
    samples, seed)``; the per-obstacle breakdown classifies the same samples with
    :class:`GoalCheck` and attributes each refused one to the first (real or expanded)
    obstacle containing it, as :meth:`GoalCheck.refusal` names it.
    """
    accepted, refused = region_acceptance(scene, samples, seed)
    points = _base_points(scene, _region_points(scene.target_region, samples, seed))
    kinds = GoalCheck(scene).kinds(points)
    sampled = kinds[9:]
    by_obstacle: dict[str, tuple[tuple[str, float], ...]] = {}
    families = (
        ("obstacle", scene.obstacles.transformed(scene.base_T_world)),
        ("margin", scene.goal_obstacles),
    )
    for kind, boxes in families:
        chosen = sampled == REFUSALS.index(kind)
        if not chosen.any():
            continue
        first = _first_containing(boxes, points[9:][chosen])
        index, counts = np.unique(first[first >= 0], return_counts=True)
        ranked = sorted(
            zip(index.tolist(), counts.tolist(), strict=True),
            key=lambda t: (-t[1], boxes.names[t[0]]),
        )
        by_obstacle[kind] = tuple((boxes.names[i], c / samples) for i, c in ranked)
    return RegionReport(
        samples=samples,
        accepted=accepted,
        refused=refused,
        by_obstacle=by_obstacle,
        corners_refused=int(np.count_nonzero(kinds[:9] >= 0)),
    )


# --- pre-grasp poses --------------------------------------------------------------------


def _pregrasp_steps() -> np.ndarray:
    count = int(round(PREGRASP_MAX / PREGRASP_STEP))
    return np.round(np.arange(count + 1) * PREGRASP_STEP, 9)  # 0.19, not 0.19000000000000003


def _parse_pregrasp(pregrasp: float | str) -> float | None:
    """``pregrasp`` as metres, or ``None`` for ``"auto"``."""
    if isinstance(pregrasp, str):
        text = pregrasp.strip().lower()
        if text == "auto":
            return None
        try:
            pregrasp = float(text)
        except ValueError:
            raise SceneError(
                f"pregrasp must be a distance in metres or 'auto', got {pregrasp!r}"
            ) from None
    if isinstance(pregrasp, bool) or not isinstance(pregrasp, (int, float)):
        raise SceneError(f"pregrasp must be a distance in metres or 'auto', got {pregrasp!r}")
    value = float(pregrasp)
    if not np.isfinite(value) or value < 0.0:
        raise SceneError(f"pregrasp must be a finite distance >= 0 m, got {value}")
    return value


def _search_pregrasp(
    scene: Scene, tcp: np.ndarray, samples: int, seed: int
) -> tuple[float | None, float, RegionReport | None]:
    """Smallest step distance whose backed-off region is fully accepted (``None`` if none
    up to :data:`PREGRASP_MAX`); when there is none, also the distance where the most is
    accepted (the farthest of equals) and its report."""
    check = GoalCheck(scene)
    axis = tcp[:3, 2]
    best_share, best_distance = -1.0, 0.0
    for distance in _pregrasp_steps():
        region = replace(scene.target_region, center=tcp[:3, 3] - distance * axis)
        kinds = check.kinds(_base_points(scene, _region_points(region, samples, seed)))
        if np.all(kinds < 0):
            return float(distance), float(distance), None
        share = float(np.mean(kinds[9:] < 0))
        if share >= best_share:  # ties: the farthest, so the obstacles that still refuse
            best_share, best_distance = share, float(distance)
    best_region = replace(scene.target_region, center=tcp[:3, 3] - best_distance * axis)
    best = region_report(replace(scene, target_region=best_region), samples, seed)
    return None, best_distance, best


def _box_distance(boxes: Boxes, names: Sequence[str], point: np.ndarray) -> float:
    """Distance (m) from ``point`` (world) to the nearest real box named in ``names``."""
    picked = [i for i, n in enumerate(boxes.names) if n in names]
    inv = boxes.box_T_world[picked]
    local = np.einsum("gij,j->gi", inv[:, :3, :3], point) + inv[:, :3, 3]
    gap = np.maximum(np.abs(local) - boxes.half_extents[picked], 0.0)
    return float(np.linalg.norm(gap, axis=1).min())


# --- import -----------------------------------------------------------------------------


@dataclass(frozen=True)
class MoveItImport:
    """The result of :func:`import_moveit`.

    Attributes:
        scene: the imported scene (its target region fully accepted by the service).
        pregrasp: distance (m) the goal TCP was backed off along its tool axis.
        pregrasp_auto: whether ``pregrasp`` was searched (``"auto"``).
        grasp_objects: the collision object ids named as the grasp target.
        grasp_boxes: the obstacle boxes of those objects (``id`` or ``id_k``).
        goal_tcp: ``(4, 4)`` world TCP pose of the request's joint goal (before the
            back-off), or ``None`` without a request.
        grasp_distance: distance (m) from the goal TCP / the pre-grasp TCP to the nearest
            grasp object box (``None`` without grasp objects).
        region: what the planner service accepts of the target region.
    """

    scene: Scene
    pregrasp: float
    pregrasp_auto: bool
    grasp_objects: tuple[str, ...]
    grasp_boxes: tuple[str, ...]
    goal_tcp: np.ndarray | None
    grasp_distance: tuple[float, float] | None
    region: RegionReport

    def summary(self) -> str:
        """What the import did, for the CLI (the pre-grasp and the accepted share)."""
        lines = []
        if self.goal_tcp is not None:
            how = (
                f"auto: smallest {PREGRASP_STEP * 1000:.0f} mm step clearing the region"
                if self.pregrasp_auto
                else "as given"
            )
            axis = np.round(self.goal_tcp[:3, 2], 3).tolist()
            centre = np.round(self.scene.target_region.center, 3).tolist()
            lines.append(
                f"pregrasp: {self.pregrasp:.3f} m ({how}) back along the goal's tool axis "
                f"{axis}; target region centre {centre}"
            )
        if self.grasp_objects and self.grasp_distance is not None:
            at_goal, at_pre = self.grasp_distance
            lines.append(
                f"grasp object{'s' if len(self.grasp_objects) > 1 else ''} "
                f"{', '.join(self.grasp_objects)}: goal TCP {at_goal:.3f} m from it, "
                f"pre-grasp TCP {at_pre:.3f} m"
            )
        lines.append(self.region.line(self.grasp_boxes))
        return "\n".join(lines)


def import_moveit(
    scene_path: str | os.PathLike[str],
    request_path: str | os.PathLike[str] | None = None,
    *,
    robot: str = "panda",
    safety_offset: float = 0.05,
    region_size: Sequence[float] = (0.1, 0.1, 0.0),
    position_tolerance: float = 0.02,
    orientation_tolerance: float = 0.2,
    name: str | None = None,
    pregrasp: float | str = 0.0,
    grasp_objects: Sequence[str] = (),
) -> MoveItImport:
    """:func:`import_moveit_scene`, returning what was done with the scene.

    Raises :class:`SceneError` when the inputs are malformed, a grasp object id is unknown,
    or the planner service would refuse part of the target region (the message gives the
    refused share, the obstacles responsible and the ``pregrasp`` that would clear it).
    """
    source = Path(scene_path)
    model = load_robot(robot)
    objects = _planning_scene_objects(source)
    boxes = [box for _, obj_boxes in objects for box in obj_boxes]
    wanted = tuple(dict.fromkeys(str(g) for g in grasp_objects))
    known = [obj_id for obj_id, _ in objects]
    unknown = [g for g in wanted if g not in known]
    if unknown:
        raise SceneError(
            f"{source}: unknown grasp object id{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(repr(u) for u in unknown)}: the collision objects are "
            f"{', '.join(known) or '(none)'}"
        )
    distance = _parse_pregrasp(pregrasp)
    if request_path is None and (distance is None or distance > 0.0 or wanted):
        raise SceneError(
            f"{source}: pregrasp and grasp objects need a MotionPlanRequest (--request): "
            "the pre-grasp pose backs off from its goal TCP pose"
        )
    start = model.clip(np.zeros(model.dof))
    tcp: np.ndarray | None = None
    if request_path is not None:
        req_source = Path(request_path)
        req = _read_yaml(req_source)
        start, q_goal = _request_joints(req, model.joint_names, req_source)
        start = model.clip(start)
        tcp = model.tcp_pose(q_goal)  # base frame = world frame (base at the origin)
        center = tcp[:3, 3] - (distance or 0.0) * tcp[:3, 2]
        quat = matrix_to_quat_xyzw(tcp[:3, :3])
    else:
        center = np.array([0.5, 0.0, 0.4])
        quat = np.array([1.0, 0.0, 0.0, 0.0])
    data = {
        "name": name or source.stem,
        "frame_id": "world",
        "robot": robot,
        "base_pose": {"position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
        "safety_offset": float(safety_offset),
        "obstacles": boxes,
        "target_region": {
            "center": np.asarray(center, dtype=float).tolist(),
            "size": [float(v) for v in region_size],
            "orientation": np.asarray(quat, dtype=float).tolist(),
        },
        "start_configuration": start.tolist(),
        "tolerances": {"position": position_tolerance, "orientation": orientation_tolerance},
    }
    scene = scene_from_dict(data, source)
    mark = tuple(
        str(b["name"]) for obj_id, obj_boxes in objects if obj_id in wanted for b in obj_boxes
    )
    if tcp is not None and distance is None:
        found, best_distance, best = _search_pregrasp(scene, tcp, CHECK_SAMPLES, CHECK_SEED)
        if found is None:
            assert best is not None
            raise SceneError(
                f"{source}: no pregrasp up to {PREGRASP_MAX:.2f} m (in "
                f"{PREGRASP_STEP * 1000:.0f} mm steps along the goal's tool axis "
                f"{np.round(tcp[:3, 2], 3).tolist()}) makes the whole target region "
                f"acceptable to the planner service; the best, {best_distance:.3f} m, still "
                f"has {_percent(1.0 - best.accepted)} of {best.samples} sampled goals refused:"
                f" {best.refusal_text(mark)}{_safety_offset_hint(scene, tcp, best)}"
            )
        distance = found
        data["target_region"]["center"] = (tcp[:3, 3] - distance * tcp[:3, 2]).tolist()
        scene = scene_from_dict(data, source)
    check_scene_semantics(scene, region=False)  # the start (clipped from the request) must be free
    planning_start(scene)  # within the margin: out of contact and with an escape (exact check)
    report = region_report(scene)
    if not report.fully_accepted:
        what = "the target region"
        if tcp is not None:
            what += f" (pregrasp {distance:.3f} m)"
        message = (
            f"{source}: the planner service would refuse part of {what}: "
            f"{_percent(1.0 - report.accepted)} of {report.samples} sampled goals refused: "
            f"{report.refusal_text(mark)}"
        )
        if tcp is not None:
            found, best_distance, best = _search_pregrasp(scene, tcp, CHECK_SAMPLES, CHECK_SEED)
            if found is not None:
                message += (
                    f"; --pregrasp {found:.3f} (m back along the tool axis) would clear it "
                    f"(the smallest {PREGRASP_STEP * 1000:.0f} mm step that does; "
                    "--pregrasp auto picks it)"
                )
            else:
                assert best is not None
                message += (
                    f"; no --pregrasp up to {PREGRASP_MAX:.2f} m clears it (the best, "
                    f"{best_distance:.3f} m, leaves {best.refusal_text(mark)})"
                    f"{_safety_offset_hint(scene, tcp, best)}"
                )
        raise SceneError(message)
    grasp_distance = None
    if mark and tcp is not None:
        grasp_distance = (
            _box_distance(scene.obstacles, mark, tcp[:3, 3]),
            _box_distance(scene.obstacles, mark, scene.target_region.center),
        )
    return MoveItImport(
        scene=scene,
        pregrasp=float(distance or 0.0),
        pregrasp_auto=pregrasp_is_auto(pregrasp),
        grasp_objects=wanted,
        grasp_boxes=mark,
        goal_tcp=tcp,
        grasp_distance=grasp_distance,
        region=report,
    )


def pregrasp_is_auto(pregrasp: float | str) -> bool:
    """Whether ``pregrasp`` asks for the automatic search (``"auto"``)."""
    return isinstance(pregrasp, str) and pregrasp.strip().lower() == "auto"


def _safety_offset_hint(scene: Scene, tcp: np.ndarray, report: RegionReport) -> str:
    """When margin refusals remain at every pregrasp: the largest a_o (whole mm) at which
    some pregrasp clears the region, and that pregrasp; ``""`` when none helps."""
    real = scene.obstacles.transformed(scene.base_T_world)
    if report.refused.get("margin", 0.0) <= 0.0 or real.count == 0:
        return ""
    inv = real.box_T_world
    # A goal clears a box expanded by m iff max_i(|local_i| - half_i) >= m.
    clearance = -np.inf
    for distance in _pregrasp_steps():
        region = replace(scene.target_region, center=tcp[:3, 3] - distance * tcp[:3, 2])
        points = _base_points(scene, _region_points(region, CHECK_SAMPLES, CHECK_SEED))
        local = np.einsum("gij,bj->bgi", inv[:, :3, :3], points) + inv[None, :, :3, 3]
        gap = (np.abs(local) - real.half_extents[None]).max(axis=2)
        clearance = max(clearance, float(gap.min()) - (scene.goal_margin - scene.safety_offset))
    offset = np.floor((clearance - 1e-9) * 1000.0) / 1000.0
    if not 0.0 < offset < scene.safety_offset:
        return ""
    found, _, _ = _search_pregrasp(
        scene.with_safety_offset(offset), tcp, CHECK_SAMPLES, CHECK_SEED
    )
    if found is None:
        return ""
    return (
        f"; with a smaller safety offset a_o, --safety-offset {offset:.3f} (now "
        f"{scene.safety_offset:.3f}), --pregrasp {found:.3f} would clear it"
    )


def import_moveit_scene(
    scene_path: str | os.PathLike[str],
    request_path: str | os.PathLike[str] | None = None,
    *,
    robot: str = "panda",
    safety_offset: float = 0.05,
    region_size: Sequence[float] = (0.1, 0.1, 0.0),
    position_tolerance: float = 0.02,
    orientation_tolerance: float = 0.2,
    name: str | None = None,
    pregrasp: float | str = 0.0,
    grasp_objects: Sequence[str] = (),
) -> Scene:
    """Build a :class:`Scene` from a PlanningScene YAML (+ optional MotionPlanRequest).

    With a request, the start state is its ``start_state`` and the target region is centred
    on the TCP pose of its joint-space goal (``goal_constraints[0].joint_constraints``),
    backed off by ``pregrasp`` metres along the TCP's own tool axis (its z axis:
    ``p - pregrasp * R[:, 2]``, orientation unchanged). ``pregrasp="auto"`` picks the
    smallest distance, in :data:`PREGRASP_STEP` steps up to :data:`PREGRASP_MAX`, at which
    the planner service accepts the whole target region (its centre, 8 corners and the
    :data:`CHECK_SAMPLES` goals :func:`region_acceptance` draws). ``grasp_objects`` names
    the collision object ids that are the grasp target; they stay obstacles, and are named
    as such in errors (``urplanner scene import-moveit`` defaults to ``--pregrasp auto``
    when ``--grasp-object`` is given; here the default stays 0). Without a request, the
    robot's zero configuration clipped to the limits and a region in front of the robot
    are used (no pregrasp or grasp objects).
    The robot base is at the world origin (MotionBenchMaker's ``virtual_joint`` is the
    identity).

    Whatever ``pregrasp`` is, the result's target region is checked with
    :class:`~urplanner_core.scene.goals.GoalCheck`: if the service would refuse any of
    it, a :class:`SceneError` says which share is refused, by which obstacles, and which
    ``pregrasp`` would clear it. Unknown grasp object ids raise a :class:`SceneError`
    listing the known ones. See :func:`import_moveit` for what was done.
    """
    return import_moveit(
        scene_path,
        request_path,
        robot=robot,
        safety_offset=safety_offset,
        region_size=region_size,
        position_tolerance=position_tolerance,
        orientation_tolerance=orientation_tolerance,
        name=name,
        pregrasp=pregrasp,
        grasp_objects=grasp_objects,
    ).scene
