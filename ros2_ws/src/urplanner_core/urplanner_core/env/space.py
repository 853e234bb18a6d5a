"""The parameterized task space of a scene: segments vs expanded boxes (Sec. III).

Pure, batched functions over an immutable :class:`~urplanner_core.scene.Scene`; all in the
robot base frame, where the scene's expanded obstacles live.
"""

from __future__ import annotations

import numpy as np

from urplanner_core.geometry.interpolation import densify
from urplanner_core.geometry.slab import segment_box_overlap, uoar
from urplanner_core.scene.escape import margin_overlap
from urplanner_core.scene.scene import Scene


def overlaps(scene: Scene, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlap lengths of the robot's segments with the expanded boxes.

    Args:
        scene: the workcell.
        q: ``(B, dof)`` (or ``(dof,)``) configurations.

    Returns:
        ``l (B, S, G)`` overlaps, ``L (B, S)`` segment lengths, ``base_T_tcp (B, 4, 4)``.
    """
    p_start, p_end, base_T_tcp = scene.robot.segment_points(q)
    lengths = np.linalg.norm(p_end - p_start, axis=-1)
    ovl = segment_box_overlap(p_start, p_end, scene.expanded_obstacles, scene.segment_pad)
    return ovl, lengths, base_T_tcp


def uoar_reward(scene: Scene, q: np.ndarray) -> np.ndarray:
    """UOAR (Eq. 3.8) of each configuration: ``(B,)`` (scalar for ``(dof,)``)."""
    ovl, lengths, _ = overlaps(scene, q)
    return uoar(ovl, lengths)


def in_collision(scene: Scene, q: np.ndarray) -> np.ndarray:
    """``(B,)`` True where a segment overlaps an expanded box (or ``q`` is out of limits):
    :func:`urplanner_core.scene.escape.margin_overlap`, where the scene package needs it."""
    return margin_overlap(scene, q)


def first_collision(scene: Scene, q_path: np.ndarray, max_step: float = 0.01) -> int | None:
    """Index of the first waypoint reached through (or at) a collision, else ``None``.

    The path is densified to ``max_step`` rad so collisions between waypoints count.
    """
    dense, owner = densify(q_path, max_step)
    hits = np.flatnonzero(in_collision(scene, dense))
    return int(owner[hits[0]]) if hits.size else None


def path_is_free(scene: Scene, q_path: np.ndarray, max_step: float = 0.01) -> bool:
    """True if the densified joint path stays clear of every expanded box and in limits."""
    return first_collision(scene, q_path, max_step) is None
