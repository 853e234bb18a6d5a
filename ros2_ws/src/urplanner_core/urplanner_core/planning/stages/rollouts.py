"""The direct rollouts: the policy's closed-loop rollouts from the start to the goal.

In ``PipelineConfig.rollout_order``: μ(s) alone (``"actor"``, what the paper's planner
executes, ~0.3 ms a step), then APE2's hybrid action selection (``"ape2"``, the best of the
M×N+1 candidates by V_HPE, more goals at ~2× the cost), then ``retries`` APE2 rollouts
seeded ``seed + i``, so a failing goal is retried the same way every time.

A tight goal (:func:`~urplanner_core.planning.request.tight_goal`) gets the first rollout
only: of the 17 such bench goals (default, Scenario 3, shelf_cell; 500 each) the first
(μ(s)) rollout answered 2 and nothing after it answered one (APE2's rollout took up to
~70 ms there before it was compiled).

A goal outside the space the policy was trained for (``PipelineConfig.proxy_first``, the
``proxy`` stage on) is approached through its proxy, the nearest pose of that space
(:mod:`.proxy`): the rollouts observe a goal of their training distribution, and the
terminal stage, its capture radius widened by the proxy's offset, turns the wrist or moves
the last centimetres. A policy's network answers the poses it learned; asked a goal turned
beyond its orientation range it extrapolates (a cage cell trained for ±5.5° of yaw, goals
turned 22–45°: every μ(s) and APE2 rollout toward the goal itself overlapped a wall within
3–23 steps, while rollouts toward the proxy answered).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from urplanner_core.planning.interface import Planner
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.planning.stages.base import Candidate, StageContext


class Rollouts:
    """The direct rollouts (module docstring); with no policy, a note and nothing."""

    name = "rollouts"

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """One candidate per rollout while the learned budget lasts."""
        if ctx.planners is None or ctx.policy is None:
            ctx.attempts.append("learned: no policy trained for this scene")
            return
        ape2 = ctx.planners[1]
        req = ctx.request
        # The retries' generators (seeded ``seed + i``) are made when a retry runs: most
        # requests end at the first rollout.
        retries = [(ape2, ctx.config.seed + i) for i in range(ctx.config.retries)]
        # The first rollouts stop when they stall near the goal; the retries explore to
        # the step cap (PipelineConfig.rollout_stall_steps).
        stall = ctx.config.rollout_stall_steps
        rollouts: list[tuple[Planner, np.random.Generator | int, int]] = [
            (p, rng, stall) for p, rng in ctx.firsts
        ] + [(p, seed, 0) for p, seed in retries]
        if req.tight_goal is not None:
            rollouts = rollouts[:1]  # a tight goal: the first rollout only (module docstring)
        aim = ctx.proxy if ctx.config.proxy_first else None
        target = req.base_T_goal if aim is None else aim
        terminal = ctx.widened(aim)
        for planner, rng, steps in rollouts:
            left = ctx.learned_time_left()
            if left <= 0:
                return
            if not isinstance(rng, np.random.Generator):
                rng = np.random.default_rng(rng)
            if isinstance(planner, LearnedPlanner):
                result = planner.plan(ctx.scene, target, req.q_start, rng, left, stall_steps=steps)
            else:  # another planner in the policy's place (a test's stand-in)
                result = planner.plan(ctx.scene, target, req.q_start, rng, left)
            yield Candidate(planner.name, result, terminal, ctx.policy)
