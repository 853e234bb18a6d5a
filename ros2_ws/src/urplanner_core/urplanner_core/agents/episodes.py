"""Capture the joint path and goal of each training episode without changing the trainer.

:class:`EpisodeTap` wraps an environment's ``reset`` and ``step`` (on that instance only)
to keep the latest episode's configurations; the trainer node records sample episodes from
it. The wrapped methods return exactly what the originals return.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from urplanner_core.env.reach_env import ReachEnv, StepResult


class EpisodeTap:
    """Keeps ``path (T, dof)`` and ``base_T_goal (4, 4)`` of the episode in progress."""

    def __init__(self, env: ReachEnv) -> None:
        self.env = env
        self._path: list[np.ndarray] = []
        self.base_T_goal = np.eye(4)
        reset: Callable[..., np.ndarray] = env.reset
        step: Callable[[np.ndarray], StepResult] = env.step

        def tapped_reset(*args: object, **kwargs: object) -> np.ndarray:
            obs = reset(*args, **kwargs)
            self._path = [env.q.copy()]
            self.base_T_goal = env.base_T_goal.copy()
            return obs

        def tapped_step(action: np.ndarray) -> StepResult:
            result = step(action)
            self._path.append(env.q.copy())
            return result

        env.reset = tapped_reset  # type: ignore[method-assign]
        env.step = tapped_step  # type: ignore[method-assign]

    @property
    def path(self) -> np.ndarray:
        """``(T, dof)`` configurations of the current (or just finished) episode."""
        return np.array(self._path)
