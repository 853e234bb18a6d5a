"""The fit's demonstrations as experience: a checked joint line onto a verified RRTConnect
demonstration toward a goal near the request's, the demonstration from there, and the
terminal stage onto the goal.

``urplanner fit``'s expert rung plans ``k`` demonstrations per sub-area of the target region
with IK + RRTConnect (verified by the slab test and the exact check, from the scene's start,
sharing one route through the cell: :mod:`~urplanner_core.diffusion.demos`); they are the
expert memory the policy was trained and cloned from, and the fit installs them beside the
policy (``POLICIES/<policy>/demos.npz``). Where the policy's own rollouts miss (a start the
clone drifts from, a goal under a cage's bars), the stage takes the ``DEMO_TRIES``
demonstrations whose goals are nearest the request's goal (within the terminal stage's
capture radius), and joins each from the request's start: of the demonstration's
configurations whose straight joint line from the start is clear of the expanded boxes
(checked at the shortcut's resolution), the one that makes the joined path shortest. The
shortcut then straightens the join, and the timed samples pass the exact check like every
answer. Nothing here plans at request time: no IK, no search; a policy without
demonstrations gets no candidate.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.stages.base import Candidate, StageContext

#: Demonstrations tried per request, nearest goal first.
DEMO_TRIES = 3


class Demos:
    """Joined demonstrations (module docstring)."""

    name = "demos"

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """One candidate per joinable demonstration near the goal, while the learned
        budget lasts."""
        demos = ctx.demos
        if demos is None or ctx.policy is None or ctx.planners is None:
            return
        if ctx.request.q_goal is not None:
            return  # a joint goal: the joint servo and the direct joint line
        scene, req = ctx.scene, ctx.request
        world_goal = scene.world_T_base @ req.base_T_goal
        gap = np.linalg.norm(demos.goals - world_goal[:3, 3], axis=1)
        near = np.flatnonzero(gap <= ctx.terminal.capture_radius)
        step = ctx.config.shortcut_config.check_step
        label = f"{ctx.planners[0].name}+demos"
        for d in near[np.argsort(gap[near], kind="stable")][:DEMO_TRIES]:
            if ctx.clock() >= ctx.learned_deadline:
                return
            t0 = ctx.clock()
            path = join(ctx, np.asarray(demos.trajectories[d], dtype=float), step)
            if path is None:
                ctx.attempts.append(f"{label}: no clear joint line onto demonstration {d}")
                continue
            elapsed = ctx.clock() - t0
            joint = JointPath(scene.robot.joint_names, path, label, elapsed)
            result = interface.PlanResult(joint, "", elapsed)
            yield Candidate(label, result, ctx.terminal, ctx.policy)


def join(ctx: StageContext, demo: np.ndarray, step: float) -> np.ndarray | None:
    """``(T, dof)`` the request's start, then ``demo (N, dof)`` from the configuration
    whose clear joint line from the start gives the shortest joined path (summed joint
    steps, the largest joint change each); ``None`` when no line is clear."""
    q0 = ctx.request.q_start
    free = ctx.segments.segments_free(q0, demo, step)
    if not free.any():
        return None
    steps = np.abs(np.diff(demo, axis=0)).max(axis=1)
    rest = np.concatenate([np.cumsum(steps[::-1])[::-1], [0.0]])  # from k to the end
    cost = np.abs(demo - q0).max(axis=1) + rest
    k = int(np.flatnonzero(free)[np.argmin(cost[free])])
    return np.vstack([q0[None], demo[k:]])
