"""Occupancy containment: does every obstacle of a scene lie inside what a policy trained with?

A sub-policy learned to keep its segments out of its training obstacles expanded by
a_r + a_o (Sec. III-A). It stays safe for any obstacle layout whose expanded boxes lie
inside those expanded training boxes, since whatever the current obstacles occupy, the
trained ones occupied too. The rule here:

- both sets are compared in the robot base frame, each expanded by its own scene's margin
  (the current obstacle by the current a_r + a_o, the occupancy box by the training one);
- an obstacle is *covered* when all 8 corners of its expanded box lie in one expanded
  occupancy box, within :data:`CONTAIN_TOL` (1 µm) of its faces. Boxes are convex, so the
  corners inside means the whole box is inside: a box flush against a face from the inside
  (touching) is covered; any corner out by more than the tolerance (partly outside, or a
  rotated box whose corners poke out) is not;
- containment in the *union* of several occupancy boxes is not tried: an obstacle spanning
  two adjacent occupancy boxes counts as uncovered (conservative; a new sub-policy is the
  answer to it).
"""

from __future__ import annotations

import numpy as np

from urplanner_core.geometry.boxes import Boxes

#: Slack (m) of the corner-in-box test: float noise of a flush face is not "outside".
CONTAIN_TOL = 1e-6

_SIGNS = np.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)])


def box_corners(boxes: Boxes) -> np.ndarray:
    """The 8 corners of each box in its parent frame: ``(G, 8, 3)``."""
    local = _SIGNS[None, :, :] * boxes.half_extents[:, None, :]
    rot = boxes.world_T_box[:, :3, :3]
    return np.einsum("gij,gkj->gki", rot, local) + boxes.world_T_box[:, None, :3, 3]


def containment(inner: Boxes, outer: Boxes, tol: float = CONTAIN_TOL) -> np.ndarray:
    """``(G_inner, G_outer)`` bool: box i of ``inner`` lies inside box j of ``outer`` (same
    parent frame), i.e. all its corners are within ``tol`` of box j's faces or inside."""
    if inner.count == 0 or outer.count == 0:
        return np.zeros((inner.count, outer.count), dtype=bool)
    corners = box_corners(inner)  # (I, 8, 3)
    inv = outer.box_T_world  # (J, 4, 4)
    local = np.einsum("jab,ikb->ijka", inv[:, :3, :3], corners) + inv[None, :, None, :3, 3]
    inside = np.abs(local) <= outer.half_extents[None, :, None, :] + tol
    return inside.all(axis=(2, 3))


def uncovered(obstacles: Boxes, occupancy: Boxes, tol: float = CONTAIN_TOL) -> list[str]:
    """Names of the ``obstacles`` lying inside no single ``occupancy`` box (both already
    expanded and in one frame); empty when every obstacle is covered."""
    covered = containment(obstacles, occupancy, tol).any(axis=1)
    return [name for name, ok in zip(obstacles.names, covered, strict=True) if not ok]


def total_volume(boxes: Boxes) -> float:
    """Summed volume of the boxes (m³; overlaps counted twice)."""
    return float(np.prod(2.0 * boxes.half_extents, axis=1).sum()) if boxes.count else 0.0
