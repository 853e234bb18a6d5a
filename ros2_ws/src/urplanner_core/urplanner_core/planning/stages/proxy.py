"""The proxy goal: a goal outside the space the policy was trained for (the target region
grown by the policy's ``goal_margin``, orientations within ``orientation_range``) is first
approached through its *proxy*, the nearest pose of that space (position clamped into the
grown region, roll/pitch/yaw relative to the region's orientation clamped into the range).
The rollout stays in its training distribution, and the terminal stage covers the rest (a
wrist turn, a few centimetres), its capture radius widened by the proxy's offset. The later
legs (``via``, ``home``, ``retreat``) aim at the proxy too."""

from __future__ import annotations

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import LearnedStage, StageContext


class Proxy(LearnedStage):
    """Rollouts from the start toward the goal's proxy (module docstring)."""

    name = "proxy"

    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """A rollout to the proxy; ``None`` when the goal has none."""
        if ctx.proxy is None:
            return None
        return planner.plan(ctx.scene, target, ctx.request.q_start, rng, ctx.learned_time_left())
