"""The small interface every planner implements, so the harness and the service treat the
classical baseline and the learned planners alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np

from urplanner_core.planning.path import JointPath
from urplanner_core.scene.scene import Scene


class PlanStatus(StrEnum):
    """Outcome of a planner query (:class:`PlanResult`): a string, never an error code.

    The service maps it to the integer MoveItErrorCodes of
    :mod:`~urplanner_core.planning.errors` with :func:`~urplanner_core.planning.errors.
    from_status`; the two share member names (``PLANNING_FAILED``, ...), not types.
    """

    SUCCESS = "success"
    START_INVALID = "start_invalid"
    NO_IK_SOLUTION = "no_ik_solution"
    TIMED_OUT = "timed_out"
    PLANNING_FAILED = "planning_failed"


@dataclass(frozen=True)
class PlanResult:
    """What a planner returns for one query.

    Attributes:
        path: the joint path, or ``None`` on failure.
        message: human-readable explanation (empty on success).
        planning_time: wall time of the whole query (s), failures included.
        status: the outcome (:class:`PlanStatus`).
    """

    path: JointPath | None
    message: str
    planning_time: float
    status: PlanStatus = PlanStatus.SUCCESS

    def __post_init__(self) -> None:
        try:
            # A status string ("timed_out") is taken as its PlanStatus.
            object.__setattr__(self, "status", PlanStatus(self.status))
        except ValueError:
            raise ValueError(f"PlanResult: unknown status '{self.status}'") from None
        if (self.path is None) == (self.status == PlanStatus.SUCCESS):
            raise ValueError("PlanResult: a path goes with status 'success', and only then")

    @property
    def success(self) -> bool:
        """A path was produced."""
        return self.path is not None


@runtime_checkable
class Planner(Protocol):
    """A motion planner for goal poses in a scene's parameterized space.

    Attributes:
        name: label in tables and plots (e.g. ``rrtconnect``, ``urplanner:ed2``).
        training_cost_s: training wall time (s); 0 for classical planners, ``None`` unknown.
        ik_free: plans without inverse kinematics.
        platform_agnostic: plans from the parameterized space alone, no simulator.
    """

    name: str
    training_cost_s: float | None
    ik_free: bool
    platform_agnostic: bool

    def plan(
        self,
        scene: Scene,
        base_T_goal: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None = None,
    ) -> PlanResult:
        """Plan from ``q_start (dof,)`` to the TCP goal ``base_T_goal (4, 4)``.

        Every random draw comes from ``rng``; ``timeout`` (s) bounds the wall time of the
        query, ``None`` leaves it to the planner's configuration.
        """
        ...
