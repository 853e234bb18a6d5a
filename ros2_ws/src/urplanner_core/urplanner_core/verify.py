"""Exact verification of joint paths in a scene (pinocchio + coal, real obstacle boxes)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from urplanner_core.clearance import ClearanceResult, ExactClearance
from urplanner_core.scene.scene import Scene


def exact_clearance(scene: Scene) -> ExactClearance:
    """The exact clearance checker of a scene (cached per scene object).

    Uses the URDF collision meshes when the robot spec says ``collision: meshes``, else
    capsules around the link segments with radius a_r, plus the boxes the robot holds
    (:mod:`urplanner_core.scene.attached`); the URDF file, or the URDF text of
    a robot built from text (a ``robot_description``). The cached checker holds only the
    scene's immutable collision model (its work data is per thread), so threads share it.
    """
    return _cached(scene)


def new_exact_clearance(scene: Scene) -> ExactClearance:
    """A fresh, uncached checker of a scene (:func:`exact_clearance` builds it once)."""
    robot = scene.robot
    if robot.urdf_path is None and robot.urdf_xml is None:
        raise ValueError(f"robot '{robot.name}' has no URDF: exact clearance needs one")
    capsules = None
    if robot.collision == "capsules":
        capsules = []
        for seg, radius in zip(robot.segments, robot.segment_radii, strict=True):
            if seg.attached:
                continue  # a held object: its box below, not its enclosing capsules
            if seg.from_frame != seg.to_frame:
                raise ValueError(
                    f"robot '{robot.name}': capsule collision needs each segment's two points "
                    f"on one frame (got {seg.from_frame} -> {seg.to_frame})"
                )
            capsules.append(
                (seg.from_frame, np.array(seg.from_xyz), np.array(seg.to_xyz), float(radius))
            )
    return ExactClearance(
        urdf_path=robot.urdf_path,
        urdf_xml=robot.urdf_xml if robot.urdf_path is None else None,
        package_dirs=robot.package_dirs,
        joint_names=robot.joint_names,
        locked_joints=robot.locked_joints,
        world_T_base=scene.world_T_base,
        obstacles=scene.obstacles,
        capsules=capsules,
        ignore_links=[robot.base_frame],
        joint_frames=robot.joint_frames,
        attached=[(o.name, o.frame, o.frame_T_box, o.half_extents) for o in robot.attached],
    )


_cached = lru_cache(maxsize=16)(new_exact_clearance)


def check_path(scene: Scene, q_path: np.ndarray, max_step: float = 0.02) -> ClearanceResult:
    """Exact clearance of a joint path ``(T, dof)`` against the scene's real boxes."""
    return exact_clearance(scene).check_path(np.asarray(q_path, dtype=float), max_step)
