"""The servo from the start: a goal within ``PipelineConfig.servo_radius`` of the start's
TCP is tried by the terminal stage's checked servo from the start itself (a short move, e.g.
toward a basket that moved a few centimetres, or out of a start beside a wall that the
rollouts' first steps collide from)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.stages.base import Candidate, StageContext


class Servo:
    """The start alone as a "rollout", finished with the capture radius widened to
    ``servo_radius`` (module docstring)."""

    name = "servo"

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """The start as a candidate when the goal is within ``servo_radius`` of its TCP."""
        if ctx.planners is None or ctx.policy is None:
            return
        radius = ctx.config.servo_radius
        robot, req = ctx.scene.robot, ctx.request
        gap = float(np.linalg.norm(robot.tcp_pose(req.q_start)[:3, 3] - req.base_T_goal[:3, 3]))
        if gap > radius:
            return
        path = JointPath(robot.joint_names, req.q_start[None], "servo", 0.0)
        wide = dataclasses.replace(ctx.terminal, capture_radius=radius)
        label = f"{ctx.planners[0].name}+servo"
        yield Candidate(label, interface.PlanResult(path, "", 0.0), wide, ctx.policy)
