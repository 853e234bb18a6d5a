"""Micro-benchmark of the UOAR path (segment_box_overlap + uoar), used by ``urplanner bench``.

Compare with the paper's Table (Sec. VII-B1): 300 interactions take 0.776 s for UOAR there,
but that includes the agent; this times the reward geometry alone.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from urplanner_core.geometry.boxes import Boxes, quat_xyzw_to_matrix
from urplanner_core.geometry.slab import segment_box_overlap, segment_lengths, uoar


def random_boxes(rng: np.random.Generator, count: int) -> Boxes:
    """``count`` randomly posed boxes (sides 5-30 cm) within a 1.6 m cube around the base."""
    quats = rng.normal(size=(count, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    world_T_box = np.tile(np.eye(4), (count, 1, 1))
    world_T_box[:, :3, :3] = quat_xyzw_to_matrix(quats)
    world_T_box[:, :3, 3] = rng.uniform(-0.8, 0.8, size=(count, 3))
    names = tuple(f"box{g}" for g in range(count))
    return Boxes(names, world_T_box, rng.uniform(0.025, 0.15, size=(count, 3)))


def time_uoar(
    n_calls: int = 300,
    batch: int = 8,
    segments: int = 5,
    obstacles: Sequence[int] = (4, 8, 16, 64),
    seed: int = 0,
) -> list[dict]:
    """Time ``n_calls`` of segment_box_overlap + uoar on (batch, segments) random chains.

    Returns one dict per obstacle count: obstacles, n_calls, batch, segments, total_s,
    per_call_us. Inputs are drawn up front so only the reward computation is timed.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for count in obstacles:
        boxes = random_boxes(rng, count)
        chains = rng.uniform(-1.0, 1.0, size=(n_calls, batch, segments + 1, 3))
        starts = np.ascontiguousarray(chains[:, :, :-1])
        ends = np.ascontiguousarray(chains[:, :, 1:])
        lengths = segment_lengths(starts, ends)
        segment_box_overlap(starts[0], ends[0], boxes)  # warm-up
        tic = time.perf_counter()
        for k in range(n_calls):
            uoar(segment_box_overlap(starts[k], ends[k], boxes), lengths[k])
        total = time.perf_counter() - tic
        rows.append(
            {
                "obstacles": count,
                "n_calls": n_calls,
                "batch": batch,
                "segments": segments,
                "total_s": total,
                "per_call_us": 1e6 * total / n_calls,
            }
        )
    return rows
