"""Objects the robot holds: attach an obstacle to the tool frame, detach it again.

Like MoveIt's ``AttachedCollisionObject``: once attached, an obstacle leaves the scene's
obstacles and becomes a part of the robot, rigid in the TCP frame at the pose it had
relative to the hand when it was attached:

- in the parameterized space (collision tests, UOAR, APE2's immediate reward) it is a few
  capsules enclosing the box, appended to the robot's segments
  (:func:`enclosing_segments`; every point of the box lies inside them);
- in the exact check (:func:`urplanner_core.verify.new_exact_clearance`) it is the box
  itself, a coal shape fixed in the TCP frame, checked against every obstacle.

Detaching puts the box back into the scene where the hand left it. Both take the robot's
configuration at that moment (the latest ``/joint_states``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from urplanner_core.geometry.boxes import Boxes
from urplanner_core.robot.model import AttachedObject, RobotModel, SegmentSpec
from urplanner_core.scene.scene import Scene, SceneError

#: Most capsules one attached box is covered with (a flat box gets parallel strips).
MAX_STRIPS = 4


def enclosing_segments(obj: AttachedObject) -> list[SegmentSpec]:
    """Capsules (segments with radii, in ``obj.frame``) that contain the box ``obj``.

    The segments run along the box's longest axis over its full length; across the second
    axis the box is cut into ``n`` equal strips (``n = ceil(h_mid / h_short)``, at most
    :data:`MAX_STRIPS`), one segment through each strip's centre line with radius
    ``sqrt((h_mid / n)^2 + h_short^2)``: a point of a strip is at most that far from its
    segment, so the capsules contain the box.
    """
    half = np.asarray(obj.half_extents, dtype=float)
    order = np.argsort(half)[::-1]  # long, mid, short
    long_axis, mid_axis = int(order[0]), int(order[1])
    h_long, h_mid, h_short = (float(half[a]) for a in order)
    strips = min(MAX_STRIPS, max(1, math.ceil(h_mid / max(h_short, 1e-9) - 1e-9)))
    width = h_mid / strips
    radius = math.hypot(width, h_short)
    rot, centre = obj.frame_T_box[:3, :3], obj.frame_T_box[:3, 3]
    segments = []
    for i in range(strips):
        offset = -h_mid + (2 * i + 1) * width
        mid = centre + rot[:, mid_axis] * offset
        a = mid - rot[:, long_axis] * h_long
        b = mid + rot[:, long_axis] * h_long
        segments.append(
            SegmentSpec(
                obj.frame, tuple(float(v) for v in a), obj.frame, tuple(float(v) for v in b),
                radius=radius, attached=obj.name,
            )
        )  # fmt: skip
    return segments


def robot_holding(robot: RobotModel, objects: tuple[AttachedObject, ...]) -> RobotModel:
    """``robot`` holding exactly ``objects``: its own segments, then each object's
    enclosing capsules (:func:`enclosing_segments`)."""
    own = tuple(s for s in robot.segments if not s.attached)
    extra = tuple(seg for obj in objects for seg in enclosing_segments(obj))
    return dataclasses.replace(robot, segments=own + extra, attached=tuple(objects))


def attached_names(robot: RobotModel) -> tuple[str, ...]:
    """Names of the objects ``robot`` holds."""
    return tuple(obj.name for obj in robot.attached)


def attach_pose(
    scene: Scene, world_T_box: np.ndarray, half_extents: np.ndarray, name: str, q: np.ndarray
) -> AttachedObject:
    """The box ``world_T_box`` held in the TCP frame at configuration ``q``."""
    robot = scene.robot
    base_T_tcp = robot.tcp_pose(np.asarray(q, dtype=float))
    tcp_T_box = np.linalg.inv(base_T_tcp) @ scene.base_T_world @ np.asarray(world_T_box, float)
    tcp_T_box.setflags(write=False)
    half = np.array(half_extents, dtype=float)
    half.setflags(write=False)
    return AttachedObject(name, robot.tcp_frame, tcp_T_box, half)


def world_pose(scene: Scene, obj: AttachedObject, q: np.ndarray) -> np.ndarray:
    """``(4, 4)`` world pose of the held ``obj`` at configuration ``q``."""
    robot = scene.robot
    base_T_frame = robot.frame_pose(np.asarray(q, dtype=float), obj.frame)
    return scene.world_T_base @ base_T_frame @ obj.frame_T_box


def attach(scene: Scene, name: str, q: np.ndarray) -> Scene:
    """``scene`` with obstacle ``name`` held by the robot at configuration ``q``
    (:class:`SceneError` if there is no such obstacle)."""
    boxes = scene.obstacles
    if name not in boxes.names:
        raise SceneError(f"scene '{scene.name}': no obstacle '{name}' to attach")
    g = boxes.names.index(name)
    obj = attach_pose(scene, boxes.world_T_box[g], boxes.half_extents[g], name, q)
    keep = [k for k in range(boxes.count) if k != g]
    rest = Boxes(
        tuple(boxes.names[k] for k in keep), boxes.world_T_box[keep], boxes.half_extents[keep]
    )
    robot = robot_holding(scene.robot, (*scene.robot.attached, obj))
    return dataclasses.replace(scene, robot=robot, obstacles=rest)


def detach(scene: Scene, name: str, q: np.ndarray) -> Scene:
    """``scene`` with the held object ``name`` put back among the obstacles where the hand
    holds it at configuration ``q`` (:class:`SceneError` if the robot holds no such
    object)."""
    held = {obj.name: obj for obj in scene.robot.attached}
    if name not in held:
        known = ", ".join(held) or "none"
        raise SceneError(f"scene '{scene.name}': the robot holds no '{name}' (held: {known})")
    obj = held[name]
    pose = world_pose(scene, obj, q)
    boxes = scene.obstacles
    merged = Boxes(
        (*boxes.names, name),
        np.concatenate([boxes.world_T_box, pose[None]]),
        np.concatenate([boxes.half_extents, np.asarray(obj.half_extents)[None]]),
    )
    robot = robot_holding(scene.robot, tuple(o for o in scene.robot.attached if o.name != name))
    return dataclasses.replace(scene, robot=robot, obstacles=merged)
