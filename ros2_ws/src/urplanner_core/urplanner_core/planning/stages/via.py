"""Through the region's centre: two learned legs, from the start to the target region's
centre (its nominal orientation), and from where that leg stopped to the goal (or its
proxy). Both are rollouts of the same policy (trained from the scene's start and from goal
configurations), so a start or a goal the policy does not reach directly can still be
answered by it; the shortcut then removes the detour where it can."""

from __future__ import annotations

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import LearnedStage, StageContext


class Via(LearnedStage):
    """start → the region's centre → the target (module docstring)."""

    name = "via"

    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """The joined legs, or a failure naming the leg."""
        t0 = ctx.clock()
        region = ctx.scene.target_region
        base_T_via = ctx.scene.goal_in_base(region.center, region.rotation)
        first = ctx.rollout(planner, base_T_via, ctx.request.q_start, rng, t0)
        if first.path is None:
            return ctx.failed(f"leg to the region's centre: {first.message}", t0)
        second = ctx.rollout(planner, target, first.path.end, rng, ctx.clock())
        if second.path is None:
            return ctx.failed(f"leg from the region's centre: {second.message}", t0)
        parts = (first.path.positions, second.path.positions[1:])
        return ctx.joined(first.path, planner, "via", t0, *parts)
