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
from pathlib import Path

import numpy as np
import yaml

from urplanner_core.geometry.boxes import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from urplanner_core.robot.model import load_robot
from urplanner_core.scene.scene import Scene, SceneError, scene_from_dict

#: shape_msgs/SolidPrimitive type constants.
_BOX, _SPHERE, _CYLINDER, _CONE = 1, 2, 3, 4
_TYPE_NAMES = {"box": _BOX, "sphere": _SPHERE, "cylinder": _CYLINDER, "cone": _CONE}


def _read_yaml(path: Path) -> Mapping[str, object]:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SceneError(f"{path}: cannot read MoveIt YAML: {exc}") from exc
    if not isinstance(data, Mapping):
        raise SceneError(f"{path}: a MoveIt message YAML must be a mapping")
    return data


def _primitive_type(value: object, source: Path, key: str) -> int:
    if isinstance(value, str) and value.lower() in _TYPE_NAMES:
        return _TYPE_NAMES[value.lower()]
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise SceneError(f"{source}: key '{key}': unknown primitive type {value!r}")


def _pose(pose: object, source: Path, key: str) -> np.ndarray:
    if not isinstance(pose, Mapping) or "position" not in pose or "orientation" not in pose:
        raise SceneError(f"{source}: key '{key}': needs position and orientation")
    pos, quat = pose["position"], pose["orientation"]
    if isinstance(pos, Mapping):
        pos = [pos.get("x", 0.0), pos.get("y", 0.0), pos.get("z", 0.0)]
    if isinstance(quat, Mapping):
        quat = [quat.get("x", 0.0), quat.get("y", 0.0), quat.get("z", 0.0), quat.get("w", 1.0)]
    try:
        p = np.asarray(pos, dtype=float).reshape(3)
        q = np.asarray(quat, dtype=float).reshape(4)
    except (TypeError, ValueError):
        raise SceneError(f"{source}: key '{key}': malformed pose") from None
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > 1e-3:
        raise SceneError(f"{source}: key '{key}.orientation': quaternion not unit ({norm:.6f})")
    out = np.eye(4)
    out[:3, :3] = quat_xyzw_to_matrix(q / norm)
    out[:3, 3] = p
    return out


def planning_scene_boxes(path: str | os.PathLike[str]) -> list[dict[str, object]]:
    """Obstacle boxes (scene-format dicts, world frame) of a PlanningScene YAML."""
    source = Path(path)
    data = _read_yaml(source)
    world = data.get("world")
    if not isinstance(world, Mapping) or "collision_objects" not in world:
        raise SceneError(f"{source}: key 'world.collision_objects': missing")
    objects = world["collision_objects"] or []
    boxes: list[dict[str, object]] = []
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
        for k, (prim, pose) in enumerate(zip(primitives, poses, strict=True)):
            pkey = f"{key}.primitives[{k}]"
            if not isinstance(prim, Mapping):
                raise SceneError(f"{source}: key '{pkey}': must be a mapping")
            kind = _primitive_type(prim.get("type"), source, f"{pkey}.type")
            try:
                dims = np.asarray(prim.get("dimensions", []), dtype=float)
            except (TypeError, ValueError):
                raise SceneError(
                    f"{source}: key '{pkey}.dimensions': must be a list of numbers"
                ) from None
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
    return boxes


def _joint_map(names: Sequence[object], values: Sequence[object]) -> dict[str, float]:
    return {str(n): float(v) for n, v in zip(names, values, strict=True)}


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
) -> Scene:
    """Build a :class:`Scene` from a PlanningScene YAML (+ optional MotionPlanRequest).

    With a request, the start state is its ``start_state`` and the target region is centred
    on the TCP pose of its joint-space goal (``goal_constraints[0].joint_constraints``);
    without one, the robot's zero configuration clipped to the limits and a region in front
    of the robot are used. The robot base is at the world origin (MotionBenchMaker's
    ``virtual_joint`` is the identity).
    """
    source = Path(scene_path)
    model = load_robot(robot)
    boxes = planning_scene_boxes(source)
    start = model.clip(np.zeros(model.dof))
    center = np.array([0.5, 0.0, 0.4])
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    if request_path is not None:
        req_source = Path(request_path)
        req = _read_yaml(req_source)
        try:
            js = req["start_state"]["joint_state"]
            start_map = _joint_map(js["name"], js["position"])
            start = np.array([start_map[j] for j in model.joint_names])
            goal = req["goal_constraints"][0]["joint_constraints"]
            goal_map = {str(c["joint_name"]): float(c["position"]) for c in goal}
            q_goal = np.array([goal_map[j] for j in model.joint_names])
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise SceneError(f"{req_source}: key {exc}: missing in MotionPlanRequest") from None
        start = model.clip(start)
        base_T_tcp = model.tcp_pose(q_goal)
        center = base_T_tcp[:3, 3]
        quat = matrix_to_quat_xyzw(base_T_tcp[:3, :3])
    data = {
        "name": name or source.stem,
        "frame_id": "world",
        "robot": robot,
        "base_pose": {"position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
        "safety_offset": float(safety_offset),
        "obstacles": boxes,
        "target_region": {
            "center": np.asarray(center, dtype=float).tolist(),
            "size": list(region_size),
            "orientation": np.asarray(quat, dtype=float).tolist(),
        },
        "start_configuration": start.tolist(),
        "tolerances": {"position": position_tolerance, "orientation": orientation_tolerance},
    }
    return scene_from_dict(data, source)
