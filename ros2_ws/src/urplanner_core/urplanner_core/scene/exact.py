"""The exact clearance checker of a scene, built from its robot and obstacles.

:mod:`urplanner_core.verify` caches it per scene for the planner; the scene package builds
one where a start's escape needs the exact check (:mod:`urplanner_core.scene.escape`).
"""

from __future__ import annotations

import numpy as np

from urplanner_core.clearance import ExactClearance
from urplanner_core.scene.scene import Scene


def exact_checker(scene: Scene) -> ExactClearance:
    """A fresh exact clearance checker of a scene (pinocchio + coal, real boxes): the URDF's
    collision meshes, or capsules around the segments with ``collision: capsules``, plus the
    boxes the robot holds."""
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
