"""A :class:`~urplanner_core.planning.pipeline.PlanningPipeline` in a child process.

The replanner publishes at a fixed rate while plans are computed; in one Python process
the planning thread holds the GIL for most of a plan (rollouts are many small numpy and
torch calls) and the rate loop starves (measured: 37 Hz of 50 on two cores). Running the
pipeline in a spawned worker process keeps the caller's threads free: requests and
responses are pickled through a pipe (about a millisecond).

The planner service runs several such workers side by side
(:class:`~urplanner_core.execution.planner_pool.PlannerPool`, built from the same
:class:`PipelineSpec`).

The worker ignores SIGINT (a terminal's Ctrl-C reaches the whole process group; the parent
decides when to stop) and exits when the parent closes it or dies.
"""

from __future__ import annotations

import atexit
import multiprocessing
import signal
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
    PlanningResponse,
)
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


_PIPELINE: PlanningPipeline | None = None


def _init(spec: PipelineSpec) -> None:
    global _PIPELINE
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _PIPELINE = spec.build()
    # The worker lives as long as its pool: its heap stays frozen (see frozen_heap) until
    # the interpreter exits.
    heap = frozen_heap()
    heap.__enter__()
    atexit.register(heap.__exit__, None, None, None)


def _describe() -> tuple[str | None, dict[str, str]]:
    return _PIPELINE.default_policy, dict(_PIPELINE.skipped)


def _plan(request: PlanningRequest) -> PlanningResponse:
    return _PIPELINE.plan(request)


class PlannerProcess:
    """Plans in a child process; :meth:`submit` returns a future of the response.

    Args:
        scene: scene name or YAML path (loaded in the worker).
        policies: policy file or folder, or ``None`` for the fallback alone.
        config: pipeline settings.
        robot_description: URDF text replacing the scene's robot
            (:func:`~urplanner_core.robot.model.robot_from_description`); "" = the scene's.

    The constructor waits until the worker has loaded the scene and the policies, so the
    first plan is not slowed by start-up; :attr:`default_policy` and :attr:`skipped`
    report what it loaded.
    """

    def __init__(
        self,
        scene: str,
        policies: str | None,
        config: PipelineConfig,
        robot_description: str = "",
    ) -> None:
        spec = PipelineSpec(scene, policies, config, robot_description=robot_description)
        self._pool = ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init,
            initargs=(spec,),
        )
        self.default_policy, self.skipped = self._pool.submit(_describe).result()

    def submit(self, request: PlanningRequest) -> Future[PlanningResponse]:
        """Queue one request (answered in order)."""
        return self._pool.submit(_plan, request)

    def close(self) -> None:
        """Cancel queued requests, finish the running one and stop the worker."""
        self._pool.shutdown(wait=True, cancel_futures=True)
