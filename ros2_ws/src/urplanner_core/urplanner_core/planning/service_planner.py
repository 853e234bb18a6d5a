"""The planner service's answer as a :class:`~urplanner_core.planning.interface.Planner`.

``urplanner bench planners`` compares planners through that small interface; this adapter
makes a policy's row count what the service returns (the pipeline with the fallback off:
terminal stage, shortcut, timing, exact check), not the rollout alone.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.planning.interface import PlanResult, PlanStatus
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.scene.scene import Scene


def service_config(config: PipelineConfig | None = None) -> PipelineConfig:
    """The pipeline settings of the service with the fallback off (learned answers only)."""
    return replace(config or PipelineConfig(), fallback=False)


class ServicePlanner:
    """A :class:`~urplanner_core.planning.interface.Planner` that answers as the service
    does with the fallback off: the returned path is the timed trajectory's samples, and a
    goal counts only when the pipeline verified it (``urplanner bench planners`` rows).

    Args:
        policy: the policy.
        config: pipeline settings (fallback switched off).
        position_tolerance, orientation_tolerance: per request (0 = pipeline defaults).
    """

    ik_free = True
    platform_agnostic = True

    def __init__(
        self,
        policy: Policy,
        config: PipelineConfig | None = None,
        position_tolerance: float = 0.0,
        orientation_tolerance: float = 0.0,
    ) -> None:
        self.policy = policy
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
            pipeline = PlanningPipeline(scene, {self.policy.name: self.policy}, self.config)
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
        path = JointPath(
            scene.robot.joint_names,
            response.trajectory.positions,
            self.name,
            response.planning_time,
        )
        return PlanResult(path, response.message, response.planning_time)
