"""Exact robot-obstacle clearance with pinocchio + coal, the ground truth for the planner.

The planner itself works in the parameterized space of Sec. III-A (segments inside expanded
boxes); this module checks what it plans against the real geometry: the URDF collision
geometry (meshes or primitives), or exact capsules, against the real (unexpanded) boxes.

Semantics:

* Distances are coal's signed distances: the gap (m) for separated pairs and, for
  penetrating pairs, minus the penetration depth (coal's EPA). Collision <=> distance <= 0.
* Only robot x obstacle pairs are checked; robot self-collision is out of scope (the
  planner's joint limits keep the arm clear of itself for the robots in ``models/robots``).
* Collision meshes are replaced by their convex hull (qhull, ``convex_meshes=True``). For
  the Panda's collision meshes the hull holds more than 99.9 % of their volume, so the
  hull is exact to well below a millimetre; for a non-convex mesh it is conservative (the
  hull contains the mesh, so reported distances can only be smaller). The hull is also
  about 20x faster than coal's BVH and, unlike a BVH (a triangle surface), it detects a
  box that lies wholly inside a link. ``convex_meshes=False`` keeps the BVH: the mesh-box
  distance is then exact for separated pairs, and <= 0 when the surfaces intersect.
* A bounding sphere per robot geometry gives the lower bound
  ``sd(geometry, box) >= sd(centre, box) - radius``, computed for all configurations at
  once (compiled); coal runs only on pairs whose bound can still beat the best pair. Where
  a sphere fits a link loosely, the bound is raised to the separating-axis bound of the
  geometry's oriented bounding box (``_obb_box_refine``): along any unit axis the gap of
  two convex sets' projections is at most their distance, and where all 15 axes of two
  boxes overlap, the smallest overlap is at least their penetration depth; the geometry
  lies in its box, so both bound its own signed distance from below. Where that is still
  below the best pair, the bound is raised to the projection gap of the geometry's own
  shape (its support function: the hull's vertices, or exact for spheres, cylinders and
  capsules) and the box along axes aimed at their nearest points (``_support_refine``),
  which is the distance itself where the closest features are a vertex and a face: on the
  shipped scenes ~7 instead of ~63 coal distances per plan. (For penetrating pairs coal's
  EPA depth can exceed a containing shape's by a little; that changes only the depth
  reported, never whether a contact is found.)
"""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import coal
import numba
import numpy as np
import pinocchio as pin

from urplanner_core.geometry.interpolation import densify


class BoxesLike(Protocol):
    """Anything with the fields of ``urplanner_core.geometry.boxes.Boxes``."""

    names: tuple[str, ...]
    world_T_box: np.ndarray
    half_extents: np.ndarray


@dataclass(frozen=True)
class ClearanceResult:
    """Clearance of a path of ``T`` waypoints, densified for checking.

    A configuration checked strictly between waypoints ``i`` and ``i + 1`` is attributed
    to waypoint ``i + 1``: the motion that reaches waypoint ``i + 1`` passes through it.

    min_distance: smallest signed distance (m) over every checked configuration; <= 0 means
        collision (minus the penetration depth, as coal reports it). ``inf`` without boxes.
    waypoint: waypoint index the minimum is attributed to (see above).
    first_collision: smallest ``k`` such that moving from waypoint 0 to waypoint ``k``
        collides (distance <= 0), or None. ``q_path[:first_collision]`` is the longest
        collision-free prefix.
    per_waypoint: (T,) minimum signed distance at the original waypoints.
    link: robot link (capsule frame in capsule mode) of the closest pair.
    obstacle: box name of the closest pair.
    """

    min_distance: float
    waypoint: int
    first_collision: int | None
    per_waypoint: np.ndarray
    link: str
    obstacle: str


@dataclass(frozen=True)
class MinimumClearance:
    """The closest approach along a path (:meth:`ExactClearance.min_clearance`).

    min_distance: smallest signed distance (m) over every checked configuration, as in
        :class:`ClearanceResult`; ``inf`` without boxes.
    waypoint: waypoint index it is attributed to (the rule of :class:`ClearanceResult`).
    link, obstacle: the closest pair.
    """

    min_distance: float
    waypoint: int
    link: str
    obstacle: str


def densify_with_waypoints(
    q_path: np.ndarray, max_step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`urplanner_core.geometry.interpolation.densify` plus where the original waypoints are.

    Inserts configurations so that no joint moves more than ``max_step`` between them.
    q_path: (T, dof). Returns ``(q_dense (N, dof), owner (N,), is_waypoint (N,))``:
    ``owner`` is the waypoint each configuration is attributed to (``i + 1`` between
    waypoints ``i`` and ``i + 1``), ``is_waypoint`` marks the original waypoints.
    """
    dense, owner = densify(q_path, max_step)
    is_waypoint = np.ones(len(owner), dtype=bool)
    is_waypoint[:-1] = owner[1:] != owner[:-1]  # the last configuration of each waypoint's run
    return dense, owner, is_waypoint


def _box_signed_distance(p_box: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance of points to centred boxes. p_box: (..., G, 3), half: (G, 3)."""
    excess = np.abs(p_box) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=-1)
    inside = np.minimum(excess.max(axis=-1), 0.0)
    return outside + inside


@numba.njit(cache=True, nogil=True)
def _sphere_box_bounds(
    centres: np.ndarray, box_rot: np.ndarray, box_pos: np.ndarray, half: np.ndarray,
    radius: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled; checked against the NumPy form in tests
    """Signed distance of spheres to boxes, compiled: the NumPy form of
    :meth:`ExactClearance._lower_bounds` without its (N, R, G, 3) temporaries.

    centres: (N, R, 3) root frame; box_rot: (G, 3, 3) box_R_root; box_pos: (G, 3)
    box_p_root; half: (G, 3); radius: (R,). Returns (N, R, G).
    """
    n, n_geom, _ = centres.shape
    n_box = half.shape[0]
    out = np.empty((n, n_geom, n_box))
    for i in range(n):
        for r in range(n_geom):
            cx, cy, cz = centres[i, r, 0], centres[i, r, 1], centres[i, r, 2]
            for g in range(n_box):
                outside = 0.0
                inside = -1e300
                for a in range(3):
                    p = box_rot[g, a, 0] * cx + box_rot[g, a, 1] * cy + box_rot[g, a, 2] * cz
                    e = abs(p + box_pos[g, a]) - half[g, a]
                    if e > 0.0:
                        outside += e * e
                    if e > inside:
                        inside = e
                out[i, r, g] = math.sqrt(outside) + min(inside, 0.0) - radius[r]
    return out


@numba.njit(cache=True, nogil=True)
def _obb_box_refine(
    bounds: np.ndarray, threshold: float, geom_rot: np.ndarray, geom_pos: np.ndarray,
    obb_rot: np.ndarray, obb_pos: np.ndarray, obb_half: np.ndarray,
    box_rot: np.ndarray, box_pos: np.ndarray, half: np.ndarray,
) -> None:  # pragma: no cover - compiled; checked against coal's distances in tests
    """Raise ``bounds (N, R, G)`` below ``threshold`` to the separating-axis bound of each
    robot geometry's oriented bounding box and the box, in place.

    geom_rot, geom_pos: (N, R, 3, 3), (N, R, 3) the geometry frames in the root frame;
    obb_rot, obb_pos, obb_half: (R, 3, 3) axes as columns, (R, 3) centre, (R, 3) half
    extents of each OBB in its geometry frame; box_rot: (G, 3, 3) root_R_box (axes as
    columns), box_pos: (G, 3) centres, half: (G, 3). Along any unit axis, the gap between
    the projections of two convex sets bounds their distance from below; where all 15
    axes of the box pair overlap, the smallest overlap bounds their penetration depth from
    above. Both hold for the geometry inside its OBB (module docstring). A pair stops at
    the first axis whose gap reaches ``threshold``.
    """
    n, n_geom, n_box = bounds.shape
    a = np.empty((3, 3))
    ca = np.empty(3)
    axis = np.empty(3)
    for i in range(n):
        for r in range(n_geom):
            # The OBB in the root frame: axes a[:, k] and centre ca.
            for u in range(3):
                ca[u] = geom_pos[i, r, u]
                for k in range(3):
                    ca[u] += geom_rot[i, r, u, k] * obb_pos[r, k]
                    acc = 0.0
                    for m in range(3):
                        acc += geom_rot[i, r, u, m] * obb_rot[r, m, k]
                    a[u, k] = acc
            for g in range(n_box):
                if bounds[i, r, g] >= threshold:
                    continue
                best = -1e300
                for ax in range(15):
                    if ax < 3:
                        for u in range(3):
                            axis[u] = a[u, ax]
                    elif ax < 6:
                        for u in range(3):
                            axis[u] = box_rot[g, u, ax - 3]
                    else:
                        p, q = (ax - 6) // 3, (ax - 6) % 3
                        axis[0] = a[1, p] * box_rot[g, 2, q] - a[2, p] * box_rot[g, 1, q]
                        axis[1] = a[2, p] * box_rot[g, 0, q] - a[0, p] * box_rot[g, 2, q]
                        axis[2] = a[0, p] * box_rot[g, 1, q] - a[1, p] * box_rot[g, 0, q]
                    norm = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
                    if norm < 1e-6:
                        continue  # parallel edges: a face axis already covers it
                    centre = 0.0
                    extent = 0.0
                    for u in range(3):
                        centre += (box_pos[g, u] - ca[u]) * axis[u]
                    for k in range(3):
                        extent += obb_half[r, k] * abs(
                            a[0, k] * axis[0] + a[1, k] * axis[1] + a[2, k] * axis[2]
                        )
                        extent += half[g, k] * abs(
                            box_rot[g, 0, k] * axis[0] + box_rot[g, 1, k] * axis[1]
                            + box_rot[g, 2, k] * axis[2]
                        )  # fmt: skip
                    gap = (abs(centre) - extent) / norm
                    if gap > best:
                        best = gap
                        if best >= threshold:
                            break
                if best > bounds[i, r, g]:
                    bounds[i, r, g] = best


#: Support kinds of a robot geometry (:func:`_support_refine`): its points' hull (a convex
#: mesh's vertices, a box's corners; else its local AABB's corners), or exactly a sphere, a
#: cylinder or a capsule about the geometry frame's z axis.
SUPPORT_POINTS, SUPPORT_SPHERE, SUPPORT_CYLINDER, SUPPORT_CAPSULE = 0, 1, 2, 3

#: Axes :func:`_support_refine` tries per pair after the first: each from the box's point
#: nearest the shape's point that was lowest along the axis before.
SUPPORT_ITERATIONS = 3


@numba.njit(cache=True, nogil=True)
def _support_point(
    kind: int, params: np.ndarray, points: np.ndarray, count: int,
    d0: float, d1: float, d2: float,
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled; tested
    """The support of a shape along the unit direction ``d`` of its frame: ``max_x d.x``
    over the shape and a point ``x`` attaining it (``SUPPORT_*`` kinds, ``params``: radius,
    half length, swept-sphere radius)."""
    if kind == SUPPORT_POINTS:
        h, x, y, z = -1e300, 0.0, 0.0, 0.0
        for v in range(count):
            value = d0 * points[v, 0] + d1 * points[v, 1] + d2 * points[v, 2]
            if value > h:
                h, x, y, z = value, points[v, 0], points[v, 1], points[v, 2]
    elif kind == SUPPORT_SPHERE:
        h, x, y, z = params[0], params[0] * d0, params[0] * d1, params[0] * d2
    elif kind == SUPPORT_CYLINDER:
        rho = math.sqrt(d0 * d0 + d1 * d1)
        top = params[1] if d2 >= 0.0 else -params[1]
        h, x, y, z = params[1] * abs(d2) + params[0] * rho, 0.0, 0.0, top
        if rho > 1e-12:
            x, y = params[0] * d0 / rho, params[0] * d1 / rho
    else:  # a capsule
        top = params[1] if d2 >= 0.0 else -params[1]
        h = params[1] * abs(d2) + params[0]
        x, y, z = params[0] * d0, params[0] * d1, top + params[0] * d2
    swept = params[2]
    return h + swept, x + swept * d0, y + swept * d1, z + swept * d2


@numba.njit(cache=True, nogil=True)
def _support_refine(
    bounds: np.ndarray, threshold: float, geom_rot: np.ndarray, geom_pos: np.ndarray,
    centres: np.ndarray, kind: np.ndarray, params: np.ndarray, points: np.ndarray,
    counts: np.ndarray, box_rot: np.ndarray, box_pos: np.ndarray, half: np.ndarray,
) -> None:  # pragma: no cover - compiled; checked against coal's distances in tests
    """Raise ``bounds (N, R, G)`` below ``threshold`` to the projection gap of the robot
    geometry's own shape and the box along a few axes, in place.

    For any unit axis ``n``, ``min_{a in A} n.a - max_{b in B} n.b`` bounds the signed
    distance of convex sets A and B from below (for separated sets the gap of their
    projections is at most their distance; for overlapping ones minus the overlap along
    ``n`` is at most minus the penetration depth). The shape's extent along ``n`` is its
    support function (:func:`_support_point`: over the points whose hull holds it, or exact
    for a sphere, a cylinder or a capsule); the box's is ``sum_k half_k |n.u_k|``. The
    axes: from the box's point nearest the geometry's bounding-sphere centre toward that
    centre, then :data:`SUPPORT_ITERATIONS` times from the box's point nearest the shape's
    lowest point along the previous axis toward that point (where the closest features are
    a face and a vertex, the gap is then the distance itself), then the box's face normals.
    A pair stops at the first axis whose gap reaches ``threshold``.

    geom_rot, geom_pos: (N, R, 3, 3), (N, R, 3) geometry frames in the root frame; centres:
    (N, R, 3) their bounding-sphere centres; kind: (R,) ``SUPPORT_*``; params: (R, 3)
    radius, half length, swept-sphere radius; points: (R, P, 3) in the geometry frame,
    ``counts (R,)`` of them used; box_rot: (G, 3, 3) root_R_box (axes as columns),
    box_pos: (G, 3), half: (G, 3).
    """
    n, n_geom, n_box = bounds.shape
    axis = np.empty(3)
    local = np.empty(3)
    target = np.empty(3)
    for i in range(n):
        for r in range(n_geom):
            if kind[r] == SUPPORT_POINTS and counts[r] == 0:
                continue  # no points: no bound
            for g in range(n_box):
                if bounds[i, r, g] >= threshold:
                    continue
                best = bounds[i, r, g]
                for u in range(3):
                    target[u] = centres[i, r, u]
                for step in range(4 + SUPPORT_ITERATIONS):
                    ax = step - 1 - SUPPORT_ITERATIONS  # the face normals last
                    if ax >= 0:  # a face normal of the box, toward the centre
                        sign = 0.0
                        for u in range(3):
                            sign += box_rot[g, u, ax] * (centres[i, r, u] - box_pos[g, u])
                        for u in range(3):
                            axis[u] = box_rot[g, u, ax] if sign >= 0.0 else -box_rot[g, u, ax]
                    else:  # from the box's point nearest the target toward the target
                        outside = 0.0
                        for a in range(3):
                            acc = 0.0
                            for u in range(3):
                                acc += box_rot[g, u, a] * (target[u] - box_pos[g, u])
                            e = abs(acc) - half[g, a]
                            local[a] = 0.0 if e <= 0.0 else (e if acc > 0.0 else -e)
                            outside += local[a] * local[a]
                        if outside < 1e-18:
                            continue  # the target is inside the box: the face normals
                        norm = math.sqrt(outside)
                        for u in range(3):
                            axis[u] = (
                                box_rot[g, u, 0] * local[0] + box_rot[g, u, 1] * local[1]
                                + box_rot[g, u, 2] * local[2]
                            ) / norm  # fmt: skip
                    # The box's largest extent along the axis.
                    box_top = 0.0
                    for u in range(3):
                        box_top += axis[u] * box_pos[g, u]
                    for k in range(3):
                        box_top += half[g, k] * abs(
                            box_rot[g, 0, k] * axis[0] + box_rot[g, 1, k] * axis[1]
                            + box_rot[g, 2, k] * axis[2]
                        )  # fmt: skip
                    # The shape's smallest extent along the axis: -support(-axis), in its
                    # frame d = -R^T axis.
                    d0 = -(geom_rot[i, r, 0, 0] * axis[0] + geom_rot[i, r, 1, 0] * axis[1]
                           + geom_rot[i, r, 2, 0] * axis[2])  # fmt: skip
                    d1 = -(geom_rot[i, r, 0, 1] * axis[0] + geom_rot[i, r, 1, 1] * axis[1]
                           + geom_rot[i, r, 2, 1] * axis[2])  # fmt: skip
                    d2 = -(geom_rot[i, r, 0, 2] * axis[0] + geom_rot[i, r, 1, 2] * axis[1]
                           + geom_rot[i, r, 2, 2] * axis[2])  # fmt: skip
                    h, x, y, z = _support_point(
                        kind[r], params[r], points[r], counts[r], d0, d1, d2
                    )
                    gap = -h - box_top
                    for u in range(3):
                        gap += axis[u] * geom_pos[i, r, u]
                    if gap > best:
                        best = gap
                        if best >= threshold:
                            break
                    if ax < 0:  # the next axis aims at the shape's lowest point
                        for u in range(3):
                            target[u] = geom_pos[i, r, u] + (
                                geom_rot[i, r, u, 0] * x + geom_rot[i, r, u, 1] * y
                                + geom_rot[i, r, u, 2] * z
                            )  # fmt: skip
                bounds[i, r, g] = best


@numba.njit(cache=True, nogil=True)
def _place_geometries(
    joint_rot: np.ndarray, joint_pos: np.ndarray, geom_joint: np.ndarray,
    placement_rot: np.ndarray, placement_pos: np.ndarray, sphere_centre: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled; tested
    """Geometry frames and bounding-sphere centres in the root frame from the joint frames.

    joint_rot, joint_pos: (N, dof, 3, 3), (N, dof, 3); geom_joint: (R,) the joint each
    geometry hangs on (-1: fixed to the root); placement_rot, placement_pos: (R, 3, 3),
    (R, 3) each geometry in its joint's frame; sphere_centre: (R, 3) in the geometry's
    frame. Returns rot (N, R, 3, 3), pos (N, R, 3), centres (N, R, 3).
    """
    n = joint_rot.shape[0]
    n_geom = geom_joint.shape[0]
    rot = np.empty((n, n_geom, 3, 3))
    pos = np.empty((n, n_geom, 3))
    centres = np.empty((n, n_geom, 3))
    for i in range(n):
        for r in range(n_geom):
            j = geom_joint[r]
            for u in range(3):
                if j < 0:
                    pos[i, r, u] = placement_pos[r, u]
                    for k in range(3):
                        rot[i, r, u, k] = placement_rot[r, u, k]
                else:
                    acc = joint_pos[i, j, u]
                    for m in range(3):
                        acc += joint_rot[i, j, u, m] * placement_pos[r, m]
                    pos[i, r, u] = acc
                    for k in range(3):
                        rot[i, r, u, k] = (
                            joint_rot[i, j, u, 0] * placement_rot[r, 0, k]
                            + joint_rot[i, j, u, 1] * placement_rot[r, 1, k]
                            + joint_rot[i, j, u, 2] * placement_rot[r, 2, k]
                        )
            for u in range(3):
                centres[i, r, u] = pos[i, r, u] + (
                    rot[i, r, u, 0] * sphere_centre[r, 0]
                    + rot[i, r, u, 1] * sphere_centre[r, 1]
                    + rot[i, r, u, 2] * sphere_centre[r, 2]
                )
    return rot, pos, centres


#: Up to this many robot-box pairs, every configuration's pairs are sorted at once (one
#: vectorised argsort beats per-configuration candidate selection on small scenes).
SORT_ALL_PAIRS = 1024


def _pair_order(bounds: np.ndarray) -> np.ndarray | None:
    """Every row's pairs in the order of their bounds, for a scene of few pairs (``None``
    for many: :func:`_closest` then sorts only the candidates)."""
    return np.argsort(bounds, axis=1) if bounds.shape[1] <= SORT_ALL_PAIRS else None


def _closest(
    row: np.ndarray,
    first: int,
    distance: Callable[[int], float],
    stop_below: float | None = None,
    best: float = math.inf,
    order: np.ndarray | None = None,
) -> tuple[float, int]:
    """The exact minimum over a configuration's pairs by branch and bound: ``row`` holds a
    lower bound per pair, ``first`` its smallest; pairs are checked in the order of their
    bounds, only those whose bound is below the best distance so far (so only those few
    are sorted, not every pair of a scene with thousands of boxes). ``best`` (``inf``) is
    a distance to beat; with ``stop_below``, it stops at the first distance <= it.
    ``order``: the row's pairs already sorted by bound (then nothing is selected or sorted
    here). Returns the best distance and its pair (``best`` and -1 if none beat it)."""
    best_pair = -1
    if row[first] >= best:
        return best, best_pair
    d = distance(first)
    if d < best:
        best, best_pair = d, first
    if stop_below is not None and best <= stop_below:
        return best, best_pair
    if order is None:
        candidates = np.flatnonzero(row < best)
        order = candidates[np.argsort(row[candidates], kind="stable")]
    for j in order:
        if row[j] >= best:
            break
        if j == first:
            continue
        d = distance(int(j))
        if d < best:
            best, best_pair = d, int(j)
            if stop_below is not None and best <= stop_below:
                break
    return best, best_pair


def _capsule_geometry(
    p_from: np.ndarray, p_to: np.ndarray, radius: float
) -> tuple[coal.ShapeBase, pin.SE3]:
    """coal capsule (or sphere) and its placement in the frame of its two end points."""
    axis = p_to - p_from
    length = float(np.linalg.norm(axis))
    centre = 0.5 * (p_from + p_to)
    if length < 1e-9:
        return coal.Sphere(radius), pin.SE3(np.eye(3), centre)
    rot = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis / length).matrix()
    return coal.Capsule(radius, length), pin.SE3(rot, centre)


def shape_points(shape: coal.ShapeBase) -> np.ndarray:
    """``(P, 3)`` points in ``shape``'s frame whose convex hull contains it: a convex
    mesh's vertices, else the corners of its local AABB."""
    if isinstance(shape, coal.ConvexBase):
        return np.asarray(shape.points(), dtype=float).reshape(-1, 3)
    shape.computeLocalAABB()
    lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
    return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                     for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # fmt: skip


def _support_data(
    shapes: Sequence[coal.ShapeBase],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`_support_refine` needs of each robot shape: kind ``(R,)``
    (``SUPPORT_*``), radius / half length / swept-sphere radius ``(R, 3)``, points
    ``(R, P, 3)`` (padded) and their counts ``(R,)``. Spheres, cylinders and capsules get
    their exact support; any other shape the hull of :func:`shape_points`."""
    kind = np.zeros(len(shapes), dtype=np.int64)
    params = np.zeros((len(shapes), 3))
    clouds = []
    for r, shape in enumerate(shapes):
        params[r, 2] = float(shape.getSweptSphereRadius())
        if isinstance(shape, coal.Sphere):
            kind[r], params[r, 0] = SUPPORT_SPHERE, shape.radius
        elif isinstance(shape, (coal.Cylinder, coal.Capsule)):
            kind[r] = SUPPORT_CYLINDER if isinstance(shape, coal.Cylinder) else SUPPORT_CAPSULE
            params[r, 0], params[r, 1] = shape.radius, shape.halfLength
        clouds.append(shape_points(shape) if kind[r] == SUPPORT_POINTS else np.zeros((0, 3)))
    width = max((len(c) for c in clouds), default=0)
    points = np.zeros((len(shapes), max(width, 1), 3))
    for r, cloud in enumerate(clouds):
        points[r, : len(cloud)] = cloud
    counts = np.array([len(c) for c in clouds], dtype=np.int64)
    return kind, params, points, counts


def bounding_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An oriented box holding ``points (P, 3)`` (and so their convex hull): of the box
    along their frame's axes and the box along their principal axes, the smaller. Returns
    ``(rotation (3, 3), centre (3,), half extents (3,))``: the axes as columns, the
    centre and half extents of the points' projections on them."""
    pts = np.asarray(points, dtype=float)
    mean = pts.mean(axis=0)
    boxes = []
    candidates = [np.eye(3)]
    if len(pts) > 1:
        candidates.append(np.linalg.svd(pts - mean, full_matrices=True)[2].T)
    for axes in candidates:
        if np.linalg.det(axes) < 0:
            axes = axes * np.array([1.0, 1.0, -1.0])
        local = pts @ axes
        lo, hi = local.min(axis=0), local.max(axis=0)
        boxes.append((float(np.prod(hi - lo)), axes, axes @ (0.5 * (lo + hi)), 0.5 * (hi - lo)))
    _, axes, centre, half = min(boxes, key=lambda box: box[0])
    return axes, centre, half


class _PairCheck:
    """One thread's coal distance of robot geometry / box pairs of an :class:`ExactClearance`
    (after :meth:`placed` with the thread's geometry placements of a configuration).

    The request is what the pinocchio geometry data of a collision pair holds (signed
    distances, coal's default GJK/EPA iterations and tolerances, nearest points), starting
    GJK from coal's default guess on every pair: each distance is that of a fresh
    ``pin.computeDistance`` of the same pair, independent of what was computed before.
    """

    def __init__(self, owner: ExactClearance) -> None:
        self._owner = owner
        self._request = coal.DistanceRequest()
        self._request.enable_signed_distance = True
        self._result = coal.DistanceResult()
        self._placements: list[coal.Transform3s | None] = [None] * len(owner._robot_ids)
        self._oMg: object = None

    def placed(self, gdata: pin.GeometryData) -> None:
        """Use the robot geometry placements just computed in ``gdata``."""
        self._oMg = gdata.oMg
        self._placements = [None] * len(self._placements)

    def distance(self, flat: int) -> float:
        """Signed distance (m) of pair ``flat`` = robot geometry r * G + box b."""
        owner = self._owner
        r, b = divmod(flat, len(owner._box_shapes))
        tf = self._placements[r]
        if tf is None:
            placement = self._oMg[owner._robot_ids[r]]
            tf = self._placements[r] = coal.Transform3s(placement.rotation, placement.translation)
        result = self._result
        result.clear()
        coal.distance(
            owner._robot_shapes[r], tf, owner._box_shapes[b], owner._box_placements[b],
            self._request, result,
        )  # fmt: skip
        return float(result.min_distance)


#: Batched forward kinematics: ``q (N, dof)`` in ``joint_names`` order →
#: ``base_R_joint (N, dof, 3, 3)`` and ``base_p_joint (N, dof, 3)``, each joint's frame after
#: its rotation in the URDF root frame (pinocchio's ``oMi`` of the same joints).
JointFramesFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class ExactClearance:
    """Signed distance between a robot and oriented boxes, per configuration and per path.

    The pinocchio model, the collision geometry and the bounding spheres are built once and
    only read afterwards; building costs time linear in the boxes (each box is one coal
    shape; no pinocchio geometry object or collision pair per box). The work data a check
    writes (pinocchio ``Data`` and ``GeometryData`` of the robot's placements, one coal
    distance request and result) is per thread, made on a thread's first check (about
    0.1 ms), so one instance serves any number of threads at once.
    """

    #: ``(R, G)`` pairs skipped by this checker (:meth:`allowing`); ``None``: none.
    _allowed: np.ndarray | None = None

    def __init__(
        self,
        urdf_path: Path | str | None,
        package_dirs: Sequence[Path | str],
        joint_names: Sequence[str],
        locked_joints: Mapping[str, float],
        world_T_base: np.ndarray,
        obstacles: BoxesLike,
        capsules: Sequence[tuple[str, np.ndarray, np.ndarray, float]] | None = None,
        ignore_links: Sequence[str] | None = None,
        convex_meshes: bool = True,
        joint_frames: JointFramesFn | None = None,
        urdf_xml: str | None = None,
        attached: Sequence[tuple[str, str, np.ndarray, np.ndarray]] = (),
    ) -> None:
        """Build the reduced model, robot collision geometry and obstacle boxes.

        urdf_path: the robot URDF file, or ``None`` with ``urdf_xml``, its text (e.g. a
        ``robot_description``; mesh URIs then resolve through ``package_dirs`` only);
        package_dirs: where ``package://`` URIs resolve.
        joint_names: (dof,) the actuated joints, in the order of the columns of ``q``.
        locked_joints: every other URDF joint with its fixed value (e.g. Panda fingers).
        world_T_base: (4, 4) pose of the URDF root link in the world.
        obstacles: real (unexpanded) boxes in the world frame: ``world_T_box`` (G, 4, 4),
            ``half_extents`` (G, 3), ``names`` (G,).
        capsules: ``(frame, p_from (3,), p_to (3,), radius)``, end points in ``frame``;
            when given they replace the URDF collision geometry (exact capsules).
        ignore_links: links (capsule frames) excluded from checking; default: the URDF
            root link, which is bolted to its support, so touching it is not a collision.
        convex_meshes: check meshes by their convex hull (see the module docstring).
        joint_frames: optional batched forward kinematics of the actuated joints
            (:data:`JointFramesFn`, e.g. the robot model's own); the sphere lower bounds of
            many configurations then take one numpy pass instead of a pinocchio placement
            update per configuration. It must describe the same URDF (tested for the
            shipped robots).
        attached: boxes the robot holds, ``(name, frame, frame_T_box (4, 4), half_extents
            (3,))``: checked against every obstacle as robot geometry of ``frame`` (their
            link is reported as ``attached:<name>``).
        """
        if (urdf_path is None) == (urdf_xml is None):
            raise ValueError("ExactClearance needs one URDF: urdf_path or urdf_xml")
        dirs = [str(p) for p in package_dirs]
        if urdf_xml is not None:
            full = pin.buildModelFromXML(urdf_xml)
        else:
            full = pin.buildModelFromUrdf(str(urdf_path))
        if capsules is not None:
            full_geom = pin.GeometryModel()
        elif urdf_xml is not None:
            full_geom = pin.buildGeomFromUrdfString(
                full, urdf_xml, pin.GeometryType.COLLISION, package_dirs=dirs
            )
        else:
            full_geom = pin.buildGeomFromUrdf(
                full, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=dirs
            )
        model, geom = self._reduce(full, full_geom, joint_names, locked_joints)
        self.model: pin.Model = model
        self.joint_names: tuple[str, ...] = tuple(joint_names)
        self.dof: int = len(joint_names)
        self._q_index = np.array(
            [model.joints[model.getJointId(n)].idx_q for n in joint_names], dtype=int
        )
        root_link = full.frames[1].name if len(full.frames) > 1 else ""
        ignored = {root_link} if ignore_links is None else set(ignore_links)

        if capsules is not None:
            for k, (frame, p_from, p_to, radius) in enumerate(capsules):
                if not model.existFrame(frame):
                    raise ValueError(f"capsule {k}: unknown frame '{frame}'")
                if not radius > 0.0:
                    raise ValueError(f"capsule {k}: radius must be > 0, got {radius}")
                shape, frame_T_shape = _capsule_geometry(
                    np.asarray(p_from, float), np.asarray(p_to, float), float(radius)
                )
                fid = model.getFrameId(frame)
                f = model.frames[fid]
                obj = pin.GeometryObject(
                    f"{frame}_capsule_{k}", f.parentJoint, fid, f.placement * frame_T_shape, shape
                )
                geom.addGeometryObject(obj)

        held: dict[int, str] = {}
        for name, frame, frame_T_box, half_extents in attached:
            if not model.existFrame(frame):
                raise ValueError(f"attached object '{name}': unknown frame '{frame}'")
            half_box = np.asarray(half_extents, dtype=float)
            if half_box.shape != (3,) or not np.all(half_box > 0.0):
                raise ValueError(f"attached object '{name}': half extents must be 3 values > 0")
            box_pose = np.asarray(frame_T_box, dtype=float)
            fid = model.getFrameId(frame)
            f = model.frames[fid]
            obj = pin.GeometryObject(
                f"attached_{name}", f.parentJoint, fid,
                f.placement * pin.SE3(box_pose[:3, :3], box_pose[:3, 3]),
                coal.Box(*(2.0 * half_box)),
            )  # fmt: skip
            held[geom.addGeometryObject(obj)] = f"attached:{name}"

        # Robot geometries: (name of link, geometry object index); ignored ones dropped.
        self._robot_ids: list[int] = []
        self._robot_links: list[str] = []
        for gid, obj in enumerate(geom.geometryObjects):
            link = held.get(gid) or model.frames[obj.parentFrame].name
            if link in ignored:
                continue
            if convex_meshes and isinstance(obj.geometry, coal.BVHModelBase):
                obj.geometry.buildConvexHull(True, "Qt")
                obj.geometry = obj.geometry.convex
            self._robot_ids.append(gid)
            self._robot_links.append(link)

        # Obstacles, expressed in the base (universe) frame.
        world_T_box = np.asarray(obstacles.world_T_box, dtype=float).reshape(-1, 4, 4)
        half = np.array(obstacles.half_extents, dtype=float).reshape(-1, 3)  # writeable
        names = tuple(str(n) for n in obstacles.names)
        if len(names) != len(world_T_box) or len(names) != len(half):
            raise ValueError("obstacles: names, world_T_box and half_extents disagree in length")
        if np.any(half <= 0.0):
            raise ValueError("obstacles: half extents must be > 0")
        world_T_base = np.asarray(world_T_base, dtype=float)
        if world_T_base.shape != (4, 4):
            raise ValueError(f"world_T_base must be (4, 4), got {world_T_base.shape}")
        base_T_box = np.linalg.inv(world_T_base) @ world_T_box
        self.obstacle_names: tuple[str, ...] = names
        self._box_T_base = np.linalg.inv(base_T_box)
        self._half = half
        # The boxes are coal shapes of their own, not objects of the pinocchio geometry
        # model: adding G objects to it costs superlinear time (measured here: 1,000 boxes
        # 1.3 s, 4,000 boxes 34 s in ``addGeometryObject``), and its R x G collision pairs
        # cost R x G distance requests and results per thread (``createData``). Pair (r, b)
        # has the flat index r * G + b.
        self._box_shapes = [coal.Box(*(2.0 * h)) for h in half]
        self._box_placements = [coal.Transform3s(t[:3, :3], t[:3, 3]) for t in base_T_box]
        self._robot_shapes = [geom.geometryObjects[gid].geometry for gid in self._robot_ids]
        self._pairs = len(self._robot_ids) * len(names)
        self.geometry_model: pin.GeometryModel = geom

        # Bounding spheres (centre in the geometry frame, radius) for the lower bound.
        self._sphere_centre = np.zeros((len(self._robot_ids), 3))
        self._sphere_radius = np.zeros(len(self._robot_ids))
        for r, gid in enumerate(self._robot_ids):
            shape = geom.geometryObjects[gid].geometry
            shape.computeLocalAABB()
            self._sphere_centre[r] = shape.aabb_center
            self._sphere_radius[r] = shape.aabb_radius

        # Oriented bounding boxes (principal axes of the shape's points, which hold it) for
        # the separating-axis refinement of the bounds (_obb_box_refine), geometry frame.
        n_geom = len(self._robot_ids)
        self._obb_rot = np.zeros((n_geom, 3, 3))
        self._obb_pos = np.zeros((n_geom, 3))
        self._obb_half = np.zeros((n_geom, 3))
        for r, gid in enumerate(self._robot_ids):
            shape = geom.geometryObjects[gid].geometry
            self._obb_rot[r], self._obb_pos[r], self._obb_half[r] = bounding_box(
                shape_points(shape)
            )
            self._obb_half[r] += float(shape.getSweptSphereRadius())
        # Each shape's support function for the projection-gap refinement (_support_refine).
        self._support_kind, self._support_params, self._support_points, self._support_counts = (
            _support_data([geom.geometryObjects[gid].geometry for gid in self._robot_ids])
        )
        self._geom_placement_rot = np.array(
            [geom.geometryObjects[gid].placement.rotation for gid in self._robot_ids]
        ).reshape(-1, 3, 3)
        self._geom_placement_pos = np.array(
            [geom.geometryObjects[gid].placement.translation for gid in self._robot_ids]
        ).reshape(-1, 3)
        self._base_R_box = np.ascontiguousarray(base_T_box[:, :3, :3])
        self._base_p_box = np.ascontiguousarray(base_T_box[:, :3, 3])

        # With a batched FK, the sphere centres of all configurations come from it: each
        # centre as a point in its parent joint's frame (index into joint_names; -1 for
        # geometry fixed to the root).
        self._joint_frames = joint_frames
        self._geom_joint = np.full(len(self._robot_ids), -1, dtype=np.int64)
        index = {name: i for i, name in enumerate(self.joint_names)}
        for r, gid in enumerate(self._robot_ids):
            obj = geom.geometryObjects[gid]
            if obj.parentJoint > 0:
                self._geom_joint[r] = index[model.names[obj.parentJoint]]

        # Per-thread scratch (see _scratch); nothing above is written after this point.
        self._local = threading.local()

    def _scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        """This thread's work data for :attr:`model` and :attr:`geometry_model` (the robot's
        geometry placements)."""
        local = self._local
        scratch = getattr(local, "scratch", None)
        if scratch is None:
            scratch = local.scratch = (self.model.createData(), self.geometry_model.createData())
        return scratch

    def _pair_check(self) -> _PairCheck:
        """This thread's signed distance of one robot geometry / box pair."""
        local = self._local
        check = getattr(local, "pair_check", None)
        if check is None:
            check = local.pair_check = _PairCheck(self)
        return check

    @staticmethod
    def _reduce(
        full: pin.Model,
        geom: pin.GeometryModel,
        joint_names: Sequence[str],
        locked_joints: Mapping[str, float],
    ) -> tuple[pin.Model, pin.GeometryModel]:
        names = set(full.names[1:])
        for n in (*joint_names, *locked_joints):
            if n not in names:
                raise ValueError(f"joint '{n}' is not in the URDF")
        overlap = set(joint_names) & set(locked_joints)
        if overlap:
            raise ValueError(f"joints both actuated and locked: {sorted(overlap)}")
        free = names - set(joint_names) - set(locked_joints)
        if free:
            raise ValueError(f"URDF joints neither actuated nor locked: {sorted(free)}")
        q_ref = pin.neutral(full)
        lock_ids = []
        for n, value in locked_joints.items():
            jid = full.getJointId(n)
            if full.joints[jid].nq != 1:
                raise ValueError(f"locked joint '{n}' must have one coordinate")
            q_ref[full.joints[jid].idx_q] = value
            lock_ids.append(jid)
        model, geom = pin.buildReducedModel(full, geom, lock_ids, q_ref)
        if model.nq != len(joint_names) or model.nv != len(joint_names):
            raise ValueError("every actuated joint must have exactly one coordinate")
        return model, geom

    @property
    def robot_links(self) -> tuple[str, ...]:
        """Link (or capsule frame) of each checked robot geometry, (R,)."""
        return tuple(self._robot_links)

    def links_moving_with(self, joint: str) -> tuple[str, ...]:
        """The checked links (:attr:`robot_links`, once each, in order) whose geometry is
        rigid in the frame of actuated joint ``joint`` (its parent joint in the reduced
        model: locked joints and fixed links after it included)."""
        if joint not in self.joint_names:
            raise ValueError(f"links_moving_with: '{joint}' is not an actuated joint")
        jid = self.model.getJointId(joint)
        links: dict[str, None] = {}
        for gid, link in zip(self._robot_ids, self._robot_links, strict=True):
            if self.geometry_model.geometryObjects[gid].parentJoint == jid:
                links[link] = None
        return tuple(links)

    def allowing(self, links: Sequence[str], obstacles: Sequence[str]) -> ExactClearance:
        """A view of this checker that skips every pair (robot geometry of a link in
        ``links``, box named in ``obstacles``): allowed contacts, e.g. a hand's with the
        part it grasps (MoveIt's allowed collision matrix for robot x obstacle pairs).

        The view is a shallow copy: it shares the model, geometry, boxes and per-thread
        work data and costs an ``(R, G)`` mask. Skipped pairs get the lower bound ``+inf``,
        so they are never computed; a configuration whose pairs are all skipped has the
        distance ``inf``. Views compose: ``allowing`` on a view skips its pairs as well.

        links: robot links (or capsule frames, ``attached:<name>`` for held objects); a
            frame of the model without checked geometry skips nothing.
        obstacles: box names (:attr:`obstacle_names`); unknown ones raise ``ValueError``.
        """
        wanted_boxes = {str(o) for o in obstacles}
        unknown = sorted(wanted_boxes - set(self.obstacle_names))
        if unknown:
            known = ", ".join(self.obstacle_names) or "none"
            raise ValueError(
                f"allowing: unknown obstacles {', '.join(unknown)} (obstacles: {known})"
            )
        wanted_links = {str(n) for n in links}
        stray = sorted(
            n for n in wanted_links - set(self._robot_links) if not self.model.existFrame(n)
        )
        if stray:
            raise ValueError(f"allowing: unknown links {', '.join(stray)}")
        mask = np.zeros((len(self._robot_links), len(self.obstacle_names)), dtype=bool)
        if self._allowed is not None:
            mask |= self._allowed
        rows = [r for r, link in enumerate(self._robot_links) if link in wanted_links]
        cols = [g for g, name in enumerate(self.obstacle_names) if name in wanted_boxes]
        mask[np.ix_(rows, cols)] = True
        view = copy.copy(self)
        view._allowed = mask
        return view

    def _to_model_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"q must be (T, {self.dof}), got {q.shape}")
        q_model = np.empty_like(q)
        q_model[:, self._q_index] = q
        return q_model

    def _geometry_frames(self, q_model: np.ndarray) -> tuple[np.ndarray, ...]:
        """Every robot geometry's frame in the root frame and its bounding sphere's centre:
        rotations (N, R, 3, 3), origins (N, R, 3) and centres (N, R, 3), by the batched FK
        when there is one, else by pinocchio."""
        n, n_geom = len(q_model), len(self._robot_ids)
        if self._joint_frames is None:
            rot, pos = np.empty((n, n_geom, 3, 3)), np.empty((n, n_geom, 3))
            (data, gdata), geom = self._scratch(), self.geometry_model
            for k in range(n):
                pin.updateGeometryPlacements(self.model, data, geom, gdata, q_model[k])
                for r, gid in enumerate(self._robot_ids):
                    rot[k, r] = gdata.oMg[gid].rotation
                    pos[k, r] = gdata.oMg[gid].translation
            return rot, pos, np.einsum("nrij,rj->nri", rot, self._sphere_centre) + pos
        joint_rot, joint_pos = self._joint_frames(q_model[:, self._q_index])
        return _place_geometries(
            np.ascontiguousarray(joint_rot, dtype=float),
            np.ascontiguousarray(joint_pos, dtype=float),
            self._geom_joint, self._geom_placement_rot, self._geom_placement_pos,
            self._sphere_centre,
        )  # fmt: skip

    def _sphere_centres(
        self, q_model: np.ndarray, frames: tuple[np.ndarray, ...] | None = None
    ) -> np.ndarray:
        """Bounding-sphere centres of the robot geometries in the root frame, (N, R, 3)
        (``frames``: :meth:`_geometry_frames` of ``q_model``, if already computed)."""
        return (frames if frames is not None else self._geometry_frames(q_model))[2]

    def _lower_bounds(
        self, q_model: np.ndarray, frames: tuple[np.ndarray, ...] | None = None
    ) -> np.ndarray:
        """Sphere lower bounds on the signed distance, (N, R, G); ``+inf`` for the pairs
        :meth:`allowing` skips (so branch and bound never computes them)."""
        centres = self._sphere_centres(q_model, frames)
        if len(self._half):
            bounds = _sphere_box_bounds(
                np.ascontiguousarray(centres),
                np.ascontiguousarray(self._box_T_base[:, :3, :3]),
                np.ascontiguousarray(self._box_T_base[:, :3, 3]),
                np.ascontiguousarray(self._half, dtype=float),
                np.ascontiguousarray(self._sphere_radius, dtype=float),
            )
        else:
            bounds = self._lower_bounds_numpy(centres)
        if self._allowed is not None:
            bounds[:, self._allowed] = math.inf
        return bounds

    def _refine(
        self, bounds: np.ndarray, threshold: float, frames: tuple[np.ndarray, ...]
    ) -> None:
        """Raise the pairs of ``bounds (N, R, G)`` (:meth:`_lower_bounds` of the
        configurations whose :meth:`_geometry_frames` are ``frames``) that lie below
        ``threshold`` to the separating-axis bound of their geometry's oriented bounding
        box, in place: tighter for the elongated links a sphere fits loosely. Pairs at or
        above the threshold stay as they are (branch and bound needs no more of them)."""
        if not len(self._half) or not len(self._robot_ids):
            return
        rot, pos, _ = frames
        _obb_box_refine(
            bounds, float(threshold), np.ascontiguousarray(rot), np.ascontiguousarray(pos),
            self._obb_rot, self._obb_pos, self._obb_half, self._base_R_box, self._base_p_box,
            np.ascontiguousarray(self._half),
        )  # fmt: skip
        _support_refine(
            bounds, float(threshold), np.ascontiguousarray(rot), np.ascontiguousarray(pos),
            np.ascontiguousarray(frames[2]), self._support_kind, self._support_params,
            self._support_points, self._support_counts, self._base_R_box, self._base_p_box,
            np.ascontiguousarray(self._half),
        )  # fmt: skip

    def _lower_bounds_numpy(self, centres: np.ndarray) -> np.ndarray:
        """:meth:`_lower_bounds` from sphere centres ``(N, R, 3)`` as NumPy array operations
        (the definition the compiled form is tested against)."""
        # Box-frame coordinates of every centre in every box: (N, R, G, 3).
        # p_box[n, r, g] = box_R_base[g] @ centre[n, r] + box_p_base[g], as one matmul.
        n, n_geom, n_box = len(centres), centres.shape[1], len(self._half)
        rot = self._box_T_base[:, :3, :3].transpose(2, 0, 1).reshape(3, 3 * n_box)
        p_box = (centres.reshape(-1, 3) @ rot).reshape(n, n_geom, n_box, 3)
        p_box += self._box_T_base[:, :3, 3]
        return _box_signed_distance(p_box, self._half) - self._sphere_radius[None, :, None]

    def _exact(
        self, q_model: np.ndarray, stop_below: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact minimum per configuration, (N,), and the closest pair's flat index (N,).

        With ``stop_below``, configurations after the first one with distance <= it are
        skipped (left at ``nan``) and each configuration stops at its first pair <= it.
        """
        n = len(q_model)
        dist = np.full(n, np.nan)
        pair = np.full(n, -1, dtype=int)
        if self._pairs == 0:
            dist[:] = math.inf
            return dist, pair
        frames = self._geometry_frames(q_model)
        per_pair = self._lower_bounds(q_model, frames)
        if stop_below is not None:
            self._refine(per_pair, stop_below, frames)
        bounds = per_pair.reshape(n, -1)
        order = _pair_order(bounds)
        (data, gdata), geom = self._scratch(), self.geometry_model
        check = self._pair_check()
        for k in range(n):
            row = bounds[k]
            first = int(np.argmin(row)) if order is None else int(order[k, 0])
            if stop_below is not None and row[first] > stop_below:
                dist[k], pair[k] = row[first], first  # a bound above the threshold is enough
                continue
            pin.updateGeometryPlacements(self.model, data, geom, gdata, q_model[k])
            check.placed(gdata)
            best, best_pair = _closest(
                row, first, check.distance, stop_below, order=None if order is None else order[k]
            )
            dist[k], pair[k] = best, best_pair
            if stop_below is not None and best <= stop_below:
                break
        return dist, pair

    def _pair_names(self, flat: int) -> tuple[str, str]:
        if flat < 0:
            return "", ""
        r, b = divmod(flat, len(self.obstacle_names))
        return self._robot_links[r], self.obstacle_names[b]

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Minimum signed robot-obstacle distance (m) per configuration.

        q: (T, dof) in the order of ``joint_names``. Returns (T,); ``inf`` without boxes.
        """
        dist, _ = self._exact(self._to_model_q(q))
        return dist

    def check_path(self, q_path: np.ndarray, max_step: float = 0.02) -> ClearanceResult:
        """Clearance of a path, densified so no joint moves more than ``max_step`` (rad).

        q_path: (T, dof). See :class:`ClearanceResult` for what is reported.
        """
        q_model = self._to_model_q(q_path)
        if len(q_model) == 0:
            raise ValueError("q_path must have at least one waypoint")
        q_dense, owner, is_waypoint = densify_with_waypoints(q_model, max_step)
        dist, pair = self._exact(q_dense)
        k = int(np.argmin(dist))
        colliding = np.flatnonzero(dist <= 0.0)
        link, obstacle = self._pair_names(int(pair[k]))
        return ClearanceResult(
            min_distance=float(dist[k]),
            waypoint=int(owner[k]),
            first_collision=int(owner[colliding[0]]) if colliding.size else None,
            per_waypoint=dist[is_waypoint],
            link=link,
            obstacle=obstacle,
        )

    def min_clearance(self, q_path: np.ndarray, max_step: float = 0.02) -> MinimumClearance:
        """The minimum of :meth:`check_path` only, by branch and bound over configurations.

        The sphere lower bounds of every densified configuration come first (one numpy
        pass); the configurations are then checked exactly in the order of their smallest
        bound, and the search stops as soon as the next bound cannot beat the best exact
        distance found. Same result as ``check_path``'s ``min_distance``, ``waypoint``,
        ``link`` and ``obstacle`` (up to ties), usually at a fraction of its coal calls.
        """
        q_model = self._to_model_q(q_path)
        if len(q_model) == 0:
            raise ValueError("q_path must have at least one waypoint")
        q_dense, owner, _ = densify_with_waypoints(q_model, max_step)
        if self._pairs == 0:
            return MinimumClearance(math.inf, 0, "", "")
        frames = self._geometry_frames(q_dense)
        per_pair = self._lower_bounds(q_dense, frames)
        bounds = per_pair.reshape(len(q_dense), -1)
        (data, gdata), geom = self._scratch(), self.geometry_model
        check = self._pair_check()
        # The configuration of the smallest sphere bound, exactly: its distance is an upper
        # bound on the minimum, and every pair bound below it is tightened (_refine).
        first_k = int(np.argmin(bounds.min(axis=1)))
        pin.updateGeometryPlacements(self.model, data, geom, gdata, q_dense[first_k])
        check.placed(gdata)
        row = bounds[first_k]
        best, best_pair = _closest(row, int(np.argmin(row)), check.distance)
        best_k = first_k
        self._refine(per_pair, best, frames)
        lowest = bounds.min(axis=1)
        config_order = np.argsort(lowest, kind="stable")
        for k in config_order:
            row = bounds[k]
            if lowest[k] > best:
                break  # no later configuration can come closer (or tie, see below)
            if k == first_k:
                continue  # checked exactly above
            pin.updateGeometryPlacements(self.model, data, geom, gdata, q_dense[k])
            check.placed(gdata)
            beat = math.nextafter(best, math.inf)  # an equal distance is a tie to look at
            # Few configurations get here: their pairs are sorted one row at a time.
            order = np.argsort(row, kind="stable") if len(row) <= SORT_ALL_PAIRS else None
            first = int(np.argmin(row)) if order is None else int(order[0])
            d, j = _closest(row, first, check.distance, None, beat, order)
            if j >= 0 and (d < best or k < best_k):
                # Ties go to the earliest configuration, as in check_path.
                best, best_pair, best_k = d, j, int(k)
        link, obstacle = self._pair_names(best_pair)
        return MinimumClearance(float(best), int(owner[best_k]), link, obstacle)

    def is_collision_free(
        self, q_path: np.ndarray, max_step: float = 0.02, margin: float = 0.0
    ) -> bool:
        """True if every densified configuration keeps a signed distance > ``margin`` (m).

        q_path: (T, dof). Stops at the first configuration closer than the margin.
        """
        q_dense, _, _ = densify_with_waypoints(self._to_model_q(q_path), max_step)
        dist, _ = self._exact(q_dense, stop_below=margin)
        return not bool(np.any(dist <= margin))
