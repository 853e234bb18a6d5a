"""The proxy goal: a goal outside the space the policy was trained for (the target region
grown by the policy's ``goal_margin``, orientations within ``orientation_range``) is first
approached through its *proxy*, the nearest pose of that space (position clamped into the
grown region, roll/pitch/yaw relative to the region's orientation clamped into the range).
The rollout stays in its training distribution, and the terminal stage covers the rest (a
wrist turn, a few centimetres), its capture radius widened by the proxy's offset. The later
legs (``via``, ``home``, ``retreat``) aim at the proxy too.

With ``PipelineConfig.proxy_first`` (the default) the direct rollouts already aimed at the
proxy (:mod:`.rollouts`); this stage then tries the goal itself, as the direct rollouts
would without a proxy, so a goal the policy reaches beyond its space keeps that answer."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import Candidate, LearnedStage, StageContext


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

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """One candidate per first rollout planner: toward the proxy, or with
        ``proxy_first`` toward the goal itself (the request's terminal settings)."""
        if not ctx.config.proxy_first:
            yield from super().candidates(ctx)
            return
        if ctx.proxy is None or ctx.policy is None:
            return
        req = ctx.request
        for planner, rng in ctx.firsts:
            left = ctx.learned_time_left()
            if left <= 0:
                return
            result = planner.plan(ctx.scene, req.base_T_goal, req.q_start, rng, left)
            yield Candidate(f"{planner.name}+{self.suffix}", result, ctx.terminal, ctx.policy)
