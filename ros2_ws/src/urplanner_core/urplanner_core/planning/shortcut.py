"""Shortcutting of learned joint paths in the parameterized space.

A policy's rollout wanders (it is a sequence of bounded joint increments chosen step by
step); the same start and end are often joined by far fewer straight joint segments. The
greedy shortcut keeps, from each kept waypoint, a far later waypoint that a straight joint
segment reaches with every link segment clear of the expanded boxes (densified to
``check_step`` rad, after a coarse pass): the last waypoint if it can, else one found by
bisection between the next waypoint and the first blocked one (free segments are not
monotone in the index, so this is a fast heuristic, not always the farthest), and repeats
that for ``passes`` passes. Start and end stay exactly
where they were, so the final pose is unchanged. The result is a candidate like any other:
the pipeline times it and verifies the timed samples with the exact check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.env.segments import SegmentChecker

__all__ = ["SegmentChecker", "ShortcutConfig", "shortcut"]


@dataclass(frozen=True)
class ShortcutConfig:
    """Settings of :func:`shortcut`.

    Attributes:
        check_step: joint resolution (rad) of the segment checks.
        passes: greedy passes. A second pass changed 1 of 708 learned paths of the seven
            shipped scenes (seen and unseen goals; 3 mm less TCP path) for ~25-50 % more
            shortcut time, so one is the default.
        coarse_factor: candidates are first checked at ``coarse_factor × check_step``.
    """

    check_step: float = 0.01
    passes: int = 1
    coarse_factor: float = 5.0

    def __post_init__(self) -> None:
        if self.check_step <= 0 or self.passes < 1 or self.coarse_factor < 1:
            raise ValueError(
                "ShortcutConfig: check_step > 0, passes >= 1 and coarse_factor >= 1 needed"
            )


def _greedy_pass(
    checker: SegmentChecker, q: np.ndarray, cfg: ShortcutConfig, ends_blocked: bool = False
) -> np.ndarray:
    """One greedy pass: compiled for the scene's :class:`SegmentChecker` (one call), else
    :func:`_greedy_pass_python` (a test's stand-in checker). ``ends_blocked``: the segment
    from the first to the last waypoint is known to be blocked (a pass before found it so;
    the ends never move) and is not checked again."""
    if isinstance(checker, SegmentChecker):
        coarse = cfg.coarse_factor * cfg.check_step
        return q[checker.greedy_pass(q, coarse, cfg.check_step, ends_blocked)]
    return _greedy_pass_python(checker, q, cfg, ends_blocked)


def _greedy_pass_python(
    checker: SegmentChecker, q: np.ndarray, cfg: ShortcutConfig, ends_blocked: bool = False
) -> np.ndarray:
    """The greedy pass in Python, one :meth:`SegmentChecker.segments_free` call per
    check: the definition the compiled pass is tested against."""
    coarse = cfg.coarse_factor * cfg.check_step

    def free(i: int, j: int, step: float) -> bool:
        return bool(checker.segments_free(q[i], q[j][None], step)[0])

    keep = [0]
    i, last = 0, len(q) - 1
    while i < last:
        # The farthest waypoint reachable in a straight line: the end if it can, else by
        # bisection between the next waypoint (the path's own segment) and a blocked one.
        # Most blocked segments show at the coarse resolution; the full one confirms the
        # candidate, and a candidate it refutes becomes the new blocked end.
        lo, hi = i + 1, last
        known = ends_blocked and i == 0
        if not known and free(i, last, coarse) and free(i, last, cfg.check_step):
            lo = last
        while hi - lo > 1:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if free(i, mid, coarse):
                    lo = mid
                else:
                    hi = mid
            if lo == i + 1 or free(i, lo, cfg.check_step):
                break
            hi, lo = lo, i + 1
        keep.append(lo)
        i = lo
    return q[keep]


def shortcut(
    checker: SegmentChecker, q_path: np.ndarray, config: ShortcutConfig | None = None
) -> np.ndarray:
    """The shortcut ``(T', dof)`` of ``q_path (T, dof)`` (see the module docstring).

    Every segment it introduces is clear of the expanded boxes at ``check_step``; segments
    it keeps from ``q_path`` are as they were. ``T' <= T``; the ends are unchanged.
    """
    cfg = config or ShortcutConfig()
    q = np.asarray(q_path, dtype=float)
    if q.ndim != 2 or len(q) == 0:
        raise ValueError("q_path must be (T, dof) with T >= 1")
    for k in range(cfg.passes):
        if len(q) <= 2:
            break
        # After the first pass the start-to-end segment is known to be blocked: a pass that
        # found it free returned just the two ends.
        shorter = _greedy_pass(checker, q, cfg, ends_blocked=k > 0)
        if len(shorter) == len(q):
            break
        q = shorter
        if len(q) <= 3:  # its one possible shortcut, start to end, was the first tried
            break
    return q.copy()
