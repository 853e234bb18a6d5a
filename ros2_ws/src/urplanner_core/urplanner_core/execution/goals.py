"""Goal poses for the demo: goals from a scene's target region and a moving basket."""

from __future__ import annotations

import numpy as np

from urplanner_core.scene.scene import Scene


def region_goals(scene: Scene, n: int, seed: int = 0, feasible: bool = True) -> np.ndarray:
    """``(n, 4, 4)`` base_T_goal drawn uniformly from the scene's target region (its
    orientation range included).

    ``feasible``: only goals some collision-free configuration reaches (the workcell
    benchmark's :class:`~urplanner_core.evaluation.workcell.Feasibility`): a task executive
    asks for grasps of parts that are there to be grasped, and a hand turned 45° beside a
    bin wall may have none. ``ValueError`` when 50 × ``n`` draws give fewer.
    """
    if n < 1:
        raise ValueError("region_goals: n must be >= 1")
    rng = np.random.default_rng(seed)
    if not feasible:
        positions, rotations = scene.target_region.sample(rng, n)
        return scene.goal_in_base(positions, rotations)
    from urplanner_core.evaluation.workcell import Feasibility

    check = Feasibility(scene)
    goals: list[np.ndarray] = []
    for _ in range(50 * n):
        position, rotation = scene.target_region.sample(rng, 1)
        goal = scene.goal_in_base(position[0], rotation[0])
        if check(goal, rng):
            goals.append(goal)
            if len(goals) == n:
                return np.stack(goals)
    raise ValueError(f"region_goals: only {len(goals)} of {n} feasible goals in {50 * n} draws")


def basket_goal(scene: Scene, t: float, period: float = 12.0, fraction: float = 0.8) -> np.ndarray:
    """``(4, 4)`` base_T_goal of a basket circling in the target region at time ``t`` (s).

    The basket moves on the ellipse inscribed in ``fraction`` of the region's x–y extent, at
    the region's centre height and goal orientation, one lap per ``period`` seconds.
    """
    if period <= 0 or not 0.0 <= fraction <= 1.0:
        raise ValueError("basket_goal: period must be > 0 and fraction in [0, 1]")
    region = scene.target_region
    phase = 2.0 * np.pi * t / period
    offset = 0.5 * fraction * region.size * np.array([np.cos(phase), np.sin(phase), 0.0])
    return scene.goal_in_base(region.center + offset, region.rotation)
