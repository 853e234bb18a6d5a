"""Backing off first: the TCP backs off along its tool axis by ``distance`` (the way a grasp
is left: up, for a top-down grasp), with the terminal stage's checked servo, and the
policy's rollouts start from there. Answers starts next to an obstacle (the end of a
previous plan at a goal beside a wall), where the first step of a rollout enters the
expanded box. The chain holds one stage per ``PipelineConfig.retreat_distances`` entry."""

from __future__ import annotations

import dataclasses

import numpy as np

from urplanner_core.planning import interface
from urplanner_core.planning.stages.base import LearnedStage, StageContext
from urplanner_core.planning.terminal import terminal_stage


class Retreat(LearnedStage):
    """Back off ``distance`` (m), then a rollout (module docstring)."""

    name = "retreat"

    def __init__(self, distance: float, aim: str = "goal") -> None:
        super().__init__(aim)
        if distance <= 0:
            raise ValueError("Retreat: distance must be > 0")
        self.distance = distance

    @property
    def key(self) -> str:
        """``retreat <distance>`` (``+nominal`` toward the upright pose): one per distance."""
        return f"retreat {self.distance:g}" + ("+nominal" if self.aim_form == "nominal" else "")

    def attempt(
        self,
        ctx: StageContext,
        planner: interface.Planner,
        rng: np.random.Generator,
        target: np.ndarray,
    ) -> interface.PlanResult | None:
        """The joined path; ``None`` when the servo cannot back off (blocked, limits)."""
        t0 = ctx.clock()
        q0 = ctx.request.q_start
        base_T_tcp = ctx.scene.robot.tcp_pose(q0)
        back = base_T_tcp.copy()
        back[:3, 3] -= self.distance * base_T_tcp[:3, 2]
        servo = dataclasses.replace(ctx.terminal, capture_radius=self.distance + 0.01)
        off = terminal_stage(ctx.scene, q0, back, 0.005, 0.05, servo, ctx.segments)
        if not off.reached or len(off.waypoints) == 0:
            return None
        leg = ctx.rollout(planner, target, off.waypoints[-1], rng, t0)
        if leg.path is None:
            return ctx.failed(f"rollout after backing off {self.distance:g} m: {leg.message}", t0)
        parts = (q0[None], off.waypoints, leg.path.positions[1:])
        return ctx.joined(leg.path, planner, "retreat", t0, *parts)
