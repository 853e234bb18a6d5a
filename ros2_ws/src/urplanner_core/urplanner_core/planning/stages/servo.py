"""The servo from the start: a goal within ``PipelineConfig.servo_radius`` of the start's
TCP is tried by the terminal stage's checked servo from the start itself (a short move, e.g.
toward a basket that moved a few centimetres, or out of a start beside a wall that the
rollouts' first steps collide from).

For a joint goal the terminal stage is the joint servo
(:mod:`~urplanner_core.planning.joint_servo`), so the servo from the start is the *direct
joint line*: one straight, checked joint line from the start to the goal configuration.
It is tried whatever the distance (a line check costs about a millisecond) and with no
policy for the scene too (nothing in it is learned), so a goal that a straight joint move
reaches is answered before the later learned stages and the fallback spend their rollouts
and search.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.stages.base import Candidate, StageContext

#: The label and ``policy_used`` of the direct joint line's answers (joint goals).
JOINT_LINE_NAME = "joint line"


class Servo:
    """The start alone as a "rollout", finished with the capture radius widened to
    ``servo_radius``; for a joint goal, the direct joint line (module docstring)."""

    name = "servo"

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """The start as a candidate when the goal is within ``servo_radius`` of its TCP
        (a joint goal: always)."""
        robot, req = ctx.scene.robot, ctx.request
        path = JointPath(robot.joint_names, req.q_start[None], "servo", 0.0)
        start = interface.PlanResult(path, "", 0.0)
        if req.q_goal is not None:
            if ctx.clock() < ctx.deadline:
                yield Candidate(JOINT_LINE_NAME, start, ctx.terminal, JOINT_LINE_NAME)
            return
        if ctx.planners is None or ctx.policy is None:
            return
        radius = ctx.config.servo_radius
        gap = float(np.linalg.norm(robot.tcp_pose(req.q_start)[:3, 3] - req.base_T_goal[:3, 3]))
        if gap > radius:
            return
        wide = dataclasses.replace(ctx.terminal, capture_radius=radius)
        label = f"{ctx.planners[0].name}+servo"
        yield Candidate(label, start, wide, ctx.policy)
