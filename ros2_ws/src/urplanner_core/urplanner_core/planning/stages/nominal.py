"""The nominal orientation: a goal turned away from the region's nominal orientation is also
approached through the pose at the same (clamped) position with the nominal orientation,
and the terminal stage turns the wrist the rest of the way. The nominal orientation is where
every policy's goals centre (a policy saved for a wider orientation range than its network
learned, or one whose rollouts toward a turned goal collide, still reaches it upright). The
later legs are tried toward that pose as well (``via+nominal``, ``home+nominal``, ...)."""

from __future__ import annotations

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import LearnedStage, StageContext


class Nominal(LearnedStage):
    """Rollouts from the start toward the upright pose (module docstring)."""

    name = "nominal"
    suffix = "nominal"

    def __init__(self) -> None:
        super().__init__("nominal")

    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """A rollout to the upright pose."""
        return planner.plan(ctx.scene, target, ctx.request.q_start, rng, ctx.learned_time_left())
