"""The planner service's learned answers: the one learned-only adapter.

:func:`learned_pipeline` is the service's pipeline with the fallback off (what the policy
answers itself: every learned stage, terminal stage, shortcut, timing, exact check), for the
validations, benches and tests; :class:`ServicePlanner` puts it behind the small
:class:`~urplanner_core.planning.interface.Planner` interface (``urplanner bench planners``
rows, the demonstrations of a policy), so a policy counts what the service returns, not the
rollout alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.demonstrations import Demonstrations
from urplanner_core.planning.interface import PlanResult, PlanStatus
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.scene.scene import Scene


def service_config(config: PipelineConfig | None = None) -> PipelineConfig:
    """The pipeline settings of the service with the fallback off (learned answers only)."""
    return replace(config or PipelineConfig(), fallback=False)


def learned_pipeline(
    scene: Scene,
    policies: Mapping[str, Policy] | str | Path | None,
    config: PipelineConfig | None = None,
    demos: Mapping[str, Demonstrations] | None = None,
) -> PlanningPipeline:
    """The service's pipeline in ``scene`` with the fallback off (``config``'s other
    settings): learned answers only; ``demos`` as :class:`PlanningPipeline` takes them."""
    return PlanningPipeline(scene, policies, service_config(config), demos=demos)


class ServicePlanner:
    """A :class:`~urplanner_core.planning.interface.Planner` that answers as the service
    does with the fallback off: the returned path is the timed trajectory's samples (or,
    ``timed=False``, the verified joint path that was timed), and a goal counts only when
    the pipeline verified it.

    Args:
        policy: the policy.
        config: pipeline settings (fallback switched off).
        position_tolerance, orientation_tolerance: per request (0 = pipeline defaults).
        timed: answer the timed samples (``False``: the verified joint path).
    """

    ik_free = True
    platform_agnostic = True

    def __init__(
        self,
        policy: Policy,
        config: PipelineConfig | None = None,
        position_tolerance: float = 0.0,
        orientation_tolerance: float = 0.0,
        timed: bool = True,
    ) -> None:
        self.policy = policy
        self.timed = timed
        self.config = service_config(config)
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.name = f"urplanner:{policy.name}"
        self.training_cost_s = policy.metadata.get("training_time_s")
        self._pipelines: dict[int, PlanningPipeline] = {}

    def plan(
        self,
        scene: Scene,
        base_T_goal: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None = None,
    ) -> PlanResult:
        """The pipeline's answer as a :class:`PlanResult` (path = the timed samples)."""
        pipeline = self._pipelines.get(id(scene))
        if pipeline is None or pipeline.scene is not scene:
            pipeline = learned_pipeline(scene, {self.policy.name: self.policy}, self.config)
            self._pipelines = {id(scene): pipeline}
        response = pipeline.plan(
            PlanningRequest(
                base_T_goal,
                q_start,
                policy=self.policy.name,
                position_tolerance=self.position_tolerance,
                orientation_tolerance=self.orientation_tolerance,
                timeout=0.0 if timeout is None or math.isinf(timeout) else timeout,
            ),
            rng,
        )
        if not response.success:
            return PlanResult(
                None, response.message, response.planning_time, PlanStatus.PLANNING_FAILED
            )
        positions = response.trajectory.positions if self.timed else response.path.positions
        path = JointPath(scene.robot.joint_names, positions, self.name, response.planning_time)
        return PlanResult(path, response.message, response.planning_time)
