"""What a planner worker process builds its pipeline from (:class:`PipelineSpec`).

The replanner publishes at a fixed rate while plans are computed; in one Python process
the planning thread holds the GIL for most of a plan (rollouts are many small numpy and
torch calls) and the rate loop starves (measured: 37 Hz of 50 on two cores). Running the
pipeline in a spawned worker process keeps the caller's threads free: requests and
responses are pickled through a pipe (about a millisecond). The planner service runs
several such workers side by side, the replanner one:
:class:`~urplanner_core.execution.planner_pool.PlannerPool` is both, built from a
:class:`PipelineSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass

from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline
from urplanner_core.scene.scene import load_scene, scene_with_robot


@dataclass(frozen=True)
class PipelineSpec:
    """What a worker process needs to rebuild the caller's pipeline: plain, picklable data
    (the scene, robot and policies are loaded again in the worker, not sent).

    Attributes:
        scene: scene name or YAML path.
        policies: policy file or folder, or ``None`` for the fallback alone.
        config: pipeline settings.
        robot: robot spec name replacing the scene's ("" = the scene's).
        robot_description: URDF text replacing the robot ("" = none), applied after
            ``robot`` (:func:`~urplanner_core.scene.scene.scene_with_robot`).
    """

    scene: str
    policies: str | None
    config: PipelineConfig
    robot: str = ""
    robot_description: str = ""

    def build(self) -> PlanningPipeline:
        """The pipeline, warmed up (:meth:`PlanningPipeline.warm_up`)."""
        scene = scene_with_robot(load_scene(self.scene), self.robot, self.robot_description)
        pipeline = PlanningPipeline(scene, self.policies, self.config)
        pipeline.warm_up()
        return pipeline
