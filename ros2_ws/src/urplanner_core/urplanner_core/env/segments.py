"""The compiled parameterized-space segment check the terminal stage, the shortcut and the
planning stages share."""

from __future__ import annotations

import numpy as np

from urplanner_core.env import kernels
from urplanner_core.geometry.rewards import RewardConfig
from urplanner_core.scene.scene import Scene


class SegmentChecker:
    """Compiled parameterized-space collision test of one scene's robot (read-only state).

    ``collides(q)`` is ``in_collision`` without the joint-limit part, through the compiled
    UOAR kernel (~1 µs per configuration instead of ~25 µs).
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._data = kernels.KernelData.of(
            scene.robot, scene.expanded_obstacles, RewardConfig(), False
        )
        self._goal = np.eye(4)

    @property
    def kernel_data(self) -> kernels.KernelData:
        """The robot and expanded-box constants of the compiled tests (read-only)."""
        return self._data

    def collides(self, q: np.ndarray) -> np.ndarray:
        """``(B,)`` True where a link segment of ``q (B, dof)`` overlaps an expanded box."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if len(q) == 0 or self.scene.expanded_obstacles.count == 0:
            return np.zeros(len(q), dtype=bool)
        before = np.zeros(len(q), dtype=bool)
        return kernels.evaluate_uoar(self._data, q, self._goal, before)[5]

    def segments_free(self, q_from: np.ndarray, q_to: np.ndarray, step: float) -> np.ndarray:
        """``(K,)`` True where the straight joint segment ``q_from (dof,)`` → ``q_to[k]``
        (``q_to (K, dof)``), densified to ``step`` rad, is clear of the expanded boxes."""
        q_to = np.atleast_2d(np.asarray(q_to, dtype=float))
        if len(q_to) == 0 or self.scene.expanded_obstacles.count == 0:
            return np.ones(len(q_to), dtype=bool)
        return kernels.segments_free(self._data, np.asarray(q_from, dtype=float), q_to, step)

    def greedy_pass(
        self, q_path: np.ndarray, coarse: float, fine: float, ends_blocked: bool = False
    ) -> np.ndarray:
        """The waypoint indices one greedy shortcut pass over ``q_path (T, dof)`` keeps
        (:func:`~urplanner_core.env.kernels.greedy_shortcut_pass`), its segments checked
        at ``coarse`` then ``fine`` rad (``ends_blocked``: the first-to-last segment is
        known to be blocked)."""
        q_path = np.asarray(q_path, dtype=float)
        if len(q_path) <= 1:
            return np.zeros(min(len(q_path), 1), dtype=np.int64)
        if self.scene.expanded_obstacles.count == 0:
            return np.array([0, len(q_path) - 1])
        return kernels.greedy_shortcut_pass(self._data, q_path, coarse, fine, ends_blocked)

    def segments_free_batched(
        self, q_from: np.ndarray, q_to: np.ndarray, step: float
    ) -> np.ndarray:
        """:meth:`segments_free` by one batched :meth:`collides` of every densified
        configuration (its reference definition in the tests)."""
        q_to = np.atleast_2d(q_to)
        delta = q_to - q_from
        n = np.maximum(1, np.ceil(np.abs(delta).max(axis=1) / step - 1e-12).astype(int))
        owner = np.repeat(np.arange(len(q_to)), n)
        first = np.cumsum(n) - n
        frac = (np.arange(owner.size) - np.repeat(first, n) + 1) / np.repeat(n, n)
        dense = q_from + frac[:, None] * delta[owner]
        hit = self.collides(dense)
        blocked = np.zeros(len(q_to), dtype=bool)
        np.logical_or.at(blocked, owner, hit)
        return ~blocked
