"""Back to the trained start: a straight joint line from the start to the scene's start
configuration (checked like every step) and the policy's rollouts from there, the state
every policy is trained from. Answers starts the policy does not reach from (a changed
cell, a start far from any trained one). When that line is blocked, the flange joint alone
is turned to its home value instead (a start that the terminal stage's unwind left a full
turn from where rollouts go)."""

from __future__ import annotations

import numpy as np

from urplanner_core.env.segments import SegmentChecker
from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import LearnedStage, StageContext
from urplanner_core.scene.scene import Scene


def home_start(
    scene: Scene, segments: SegmentChecker, q_start: np.ndarray, step: float
) -> np.ndarray | None:
    """Where the rollouts of the home stage start from ``q_start``: the scene's start
    configuration, or (the joint line there blocked) ``q_start`` with the flange joint at
    its home value; ``None`` when both lines are blocked or the start is there already."""
    home = scene.start_configuration
    if not segments.segments_free(q_start, home[None], step)[0]:
        home = q_start.copy()
        home[-1] = scene.start_configuration[-1]
        if not segments.segments_free(q_start, home[None], step)[0]:
            return None
    if np.abs(q_start - home).max() < 1e-3:
        return None
    return home


class Home(LearnedStage):
    """A joint line home, then a rollout from there (module docstring)."""

    name = "home"

    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """The joined path; ``None`` when there is no line home."""
        t0 = ctx.clock()
        q0 = ctx.request.q_start
        step = ctx.config.shortcut_config.check_step
        home = home_start(ctx.scene, ctx.segments, q0, step)
        if home is None:
            return None
        leg = ctx.rollout(planner, target, home, rng, t0)
        if leg.path is None:
            return ctx.failed(f"rollout from the scene's start: {leg.message}", t0)
        return ctx.joined(leg.path, planner, "home", t0, q0[None], leg.path.positions)
