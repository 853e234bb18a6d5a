"""Segment-box overlap lengths and the UOAR (paper Eqs. 3.5-3.8).

Every function is batched: any leading dims ``...`` (e.g. configurations B), then S segments,
then G boxes. One call does all segments against all boxes with a handful of array ops, no
Python loop over boxes or segments.
"""

from __future__ import annotations

import numpy as np

from urplanner_core.geometry.boxes import Boxes

# A direction component below this (m) counts as parallel to the slab: the segment moves less
# than a femtometre across it, so testing its start point alone is exact to that precision.
PARALLEL_EPS = 1e-12
# Stand-in for that component (public: the compiled kernels in ``env.kernels`` use it too):
# 1 / PARALLEL_STANDIN is finite, so (bound - start) / component becomes a huge number whose
# sign says whether the start lies inside the slab: no inf, no nan, no warning. Starts on or
# outside the slab's faces are emptied explicitly.
PARALLEL_STANDIN = 1e-200
# Segment-box pairs above which the AABB broad phase runs first (see segment_box_overlap).
BROAD_PHASE_PAIRS = 2048


def segment_box_overlap(
    p_start: np.ndarray, p_end: np.ndarray, boxes: Boxes, pad: np.ndarray | None = None
) -> np.ndarray:
    """Length of each segment inside each box, l_jg of Eq. 3.7.

    p_start, p_end: (..., S, 3) segment endpoints in the world frame.
    pad: ``(S,)`` added to every half extent for segment ``j`` (per-segment radii: the
    boxes are expanded by the largest radius and a thinner segment's pad is <= 0; every
    ``half + pad`` must stay > 0); ``None``: the boxes as they are.
    Returns (..., S, G) overlap lengths in [0, |p_end - p_start|].

    Endpoints are mapped into each box frame (T_0^Box), then per axis the slab entry/exit
    parameters (Eq. 3.5) are intersected with [0, 1] (Eq. 3.6). Where Eq. 3.6 fails the
    overlap is 0, so Eq. 3.7's |far - near| is taken as max(far - near, 0). Segments parallel
    to a face are handled as inside-slab -> lambda in (-inf, inf), outside -> empty.
    Boundary: this is the length inside the open box, so touching is not overlapping - a
    segment lying in a face, or meeting an edge or corner at one point, overlaps by 0
    (for any other segment open and closed box give the same length). A zero-length segment
    has overlap 0.
    """
    p_start = np.asarray(p_start, dtype=float)
    p_end = np.asarray(p_end, dtype=float)
    batch = np.broadcast_shapes(p_start.shape, p_end.shape)
    count = boxes.count
    if count == 0:
        return np.zeros(batch[:-1] + (0,))
    # Broad phase: only boxes whose AABB meets the AABB of all segments can overlap them.
    # It pays off only for many segment-box pairs; below that the narrow phase on every box
    # is cheaper than the test (measured: 5 boxes x 16 segments, 73 vs 130 µs).
    if pad is not None:
        pad = np.asarray(pad, dtype=float)
        if pad.shape != batch[-2:-1]:
            raise ValueError(f"pad must be ({batch[-2]},) per segment, got {pad.shape}")
    if count * int(np.prod(batch[:-1])) <= BROAD_PHASE_PAIRS:
        return _overlap(p_start, p_end, boxes.slab_rot, boxes.slab_trans, boxes.slab_half, pad)
    points = np.concatenate([p_start.reshape(-1, 3), p_end.reshape(-1, 3)])
    lo, hi = points.min(axis=0), points.max(axis=0)
    near = np.all((boxes.aabb_lo <= hi) & (boxes.aabb_hi >= lo), axis=1)
    if near.all():
        return _overlap(p_start, p_end, boxes.slab_rot, boxes.slab_trans, boxes.slab_half, pad)
    out = np.zeros(batch[:-1] + (count,))
    idx = np.flatnonzero(near)
    if idx.size:
        rot = boxes.slab_rot.reshape(3, 3, count)[:, :, idx].reshape(3, 3 * idx.size)
        trans = boxes.slab_trans.reshape(3, count)[:, idx].reshape(3 * idx.size)
        out[..., idx] = _overlap(p_start, p_end, rot, trans, boxes.slab_half[:, idx], pad)
    return out


def _overlap(
    p_start: np.ndarray,
    p_end: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    half: np.ndarray,
    pad: np.ndarray | None = None,
) -> np.ndarray:
    """Narrow phase of :func:`segment_box_overlap` on boxes in the slab layout (g boxes)."""
    count = half.shape[1]
    if pad is not None:
        half = half + pad[:, None, None]  # (S, 3, g): segment j's own expansion
    batch = np.broadcast_shapes(p_start.shape, p_end.shape)
    delta = p_end - p_start
    length = np.sqrt(np.einsum("...i,...i->...", delta, delta))
    grid = batch[:-1] + (3, count)
    start = (p_start @ rot + trans).reshape(grid)
    direction = (delta @ rot).reshape(grid)
    parallel = np.abs(direction) < PARALLEL_EPS
    inv = 1.0 / np.where(parallel, PARALLEL_STANDIN, direction)
    lam_lo = (-half - start) * inv
    lam_hi = (half - start) * inv
    near = np.minimum(lam_lo, lam_hi)
    if parallel.any():
        near = np.where(parallel & (np.abs(start) >= half), np.inf, near)
    far = np.maximum(lam_lo, lam_hi)
    lam_near = np.maximum(np.maximum(near[..., 0, :], near[..., 1, :]), near[..., 2, :])
    lam_far = np.minimum(np.minimum(far[..., 0, :], far[..., 1, :]), far[..., 2, :])
    lam_near = np.maximum(lam_near, 0.0)
    lam_far = np.minimum(lam_far, 1.0)
    return np.maximum(lam_far - lam_near, 0.0) * length[..., None]


def segments_collide(p_start: np.ndarray, p_end: np.ndarray, boxes: Boxes) -> np.ndarray:
    """Whether any segment of each configuration overlaps any box by a positive length.

    p_start, p_end: (..., S, 3). Returns bool (...,). Touching (a segment grazing an edge,
    ending on a face or lying in one) has zero overlap and is not a collision.
    """
    overlap = segment_box_overlap(p_start, p_end, boxes)
    return np.any(overlap > 0.0, axis=(-2, -1))


def segment_lengths(p_start: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    """L_j of Eq. 3.8. p_start, p_end: (..., S, 3). Returns (..., S)."""
    delta = np.asarray(p_end, dtype=float) - np.asarray(p_start, dtype=float)
    return np.sqrt(np.einsum("...i,...i->...", delta, delta))


def uoar(overlaps: np.ndarray, segment_lengths: np.ndarray) -> np.ndarray:
    """Universal obstacle avoidance reward, Eq. 3.8: -sum_jg l_jg / sum_j L_j.

    overlaps: (..., S, G) from :func:`segment_box_overlap`; segment_lengths: (..., S).
    Returns (...,) in [-G, 0]. A configuration whose segments all have zero length gets 0
    (its overlaps are 0 too).
    """
    overlaps = np.asarray(overlaps, dtype=float)
    total_overlap = overlaps.sum(axis=(-2, -1))
    total_length = np.asarray(segment_lengths, dtype=float).sum(axis=-1)
    safe = np.where(total_length > 0.0, total_length, 1.0)
    return np.where(total_length > 0.0, -total_overlap / safe, 0.0)
