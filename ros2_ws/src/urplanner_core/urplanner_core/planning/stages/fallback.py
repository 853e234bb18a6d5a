"""The classical fallback: IK + OMPL RRTConnect when every learned candidate failed (with
``PipelineConfig.fallback``), in the time the learned stages left; for a joint goal,
RRTConnect straight to the goal configuration, no IK. OMPL seeds one process-wide
generator, so the searches of concurrent requests take turns."""

from __future__ import annotations

import threading
from collections.abc import Iterator

from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
from urplanner_core.planning.stages.base import FALLBACK_NAME, Candidate, StageContext


class Fallback:
    """RRTConnect with a search budget of ``time_limit`` (s) within the request's timeout."""

    name = "fallback"

    def __init__(self, time_limit: float) -> None:
        self.planner = OmplPlanner(OmplConfig(algorithm="rrtconnect", time_limit=time_limit))
        self._lock = threading.Lock()

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """The fallback's path (with notes on the learned budget or the fallback off)."""
        cfg = ctx.config
        if (
            ctx.policy is not None
            and ctx.learned_deadline < ctx.deadline
            and ctx.clock() >= ctx.learned_deadline
        ):
            ctx.attempts.append(f"learned: stopped at its {cfg.learned_budget:g} s budget")
        if not cfg.fallback:
            ctx.attempts.append("fallback: disabled")
            return
        if ctx.clock() >= ctx.deadline:
            return
        req = ctx.request
        with self._lock:
            left = ctx.deadline - ctx.clock()
            if req.q_goal is not None:
                result = self.planner.plan_to_configuration(
                    ctx.scene, req.q_goal, req.q_start, ctx.rng, left
                )
            else:
                result = self.planner.plan(ctx.scene, req.base_T_goal, req.q_start, ctx.rng, left)
        ctx.last_status = result.status
        yield Candidate(FALLBACK_NAME, result, None, FALLBACK_NAME)
