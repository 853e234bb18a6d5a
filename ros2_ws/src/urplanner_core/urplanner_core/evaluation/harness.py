"""Side-by-side planner evaluation on shared goals and seeds (Sec. VII-C).

Every planner answers the same queries: trial ``k`` of goal ``g`` gives each planner a fresh
``numpy`` generator seeded ``[seed, g, k]``, so a rerun reproduces every path and planners
differ only in what they do with the same randomness.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from urplanner_core.evaluation.metrics import (
    ALL_CRITERIA,
    PlannerSummary,
    ScoreInputs,
    TrialMetrics,
    evaluate_trial,
    paper_score,
    summarize,
)
from urplanner_core.planning.interface import Planner
from urplanner_core.planning.path import JointPath
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene

GOAL_SETS = ("fixed", "points3", "random50")
#: Safety offsets a_o (m) of the sweep in Sec. VII-C.
SAFETY_OFFSETS = (0.0, 0.025, 0.05, 0.08)
#: Generalization classes: distance (m) of the goals outside the region along y.
GENERALIZATION = {"seen": None, "unseen <= 5 cm": (0.0, 0.05), "unseen 5-10 cm": (0.05, 0.10)}
#: Spacing of the three goals of ``points3`` (m), as in Table 7.8.2.
POINT_SPACING = 0.10


@dataclass(frozen=True)
class Goal:
    """A TCP goal in the world frame.

    Attributes:
        label: name in tables.
        position: ``(3,)`` (m).
        rotation: ``(3, 3)``.
    """

    label: str
    position: np.ndarray
    rotation: np.ndarray

    def in_base(self, scene: Scene) -> np.ndarray:
        """``base_T_goal (4, 4)``."""
        return scene.goal_in_base(self.position, self.rotation)


def goal_set(scene: Scene, kind: str, seed: int = 0) -> list[Goal]:
    """The goals of a named set.

    ``fixed``: the target-region centre (Table 7.7). ``points3``: the centre and the points
    ``POINT_SPACING`` either side of it along y (Table 7.8.2). ``random50``: 50 goals drawn
    from the region with ``default_rng(seed)``.
    """
    region = scene.target_region
    if kind == "fixed":
        return [Goal("centre", region.center.copy(), region.rotation)]
    if kind == "points3":
        dy = np.array([0.0, POINT_SPACING, 0.0])
        points = (region.center - dy, region.center, region.center + dy)
        return [Goal(f"point {i + 1}", p, region.rotation) for i, p in enumerate(points)]
    if kind == "random50":
        pos, rot = region.sample(np.random.default_rng(seed), 50)
        return [Goal(f"random {i}", pos[i], rot[i]) for i in range(50)]
    raise ValueError(f"unknown goal set '{kind}'; known: {', '.join(GOAL_SETS)}")


def generalization_goals(
    scene: Scene, per_class: int, seed: int = 0, labels: Sequence[str] | None = None
) -> dict[str, list[Goal]]:
    """Goals inside the region (seen) and outside it along y by 0–5 cm and 5–10 cm.

    Unseen goals keep a uniform x inside the region and leave it on a random side in y.
    Only goals the planner service accepts are kept (the same rule the trainer samples
    by); with no refusals the goals are those of the plain draws. ``labels`` picks the
    classes returned (default all); the others are still drawn, so a class's goals do not
    depend on which are asked for, and one the cell cannot pose (e.g. walls right beside
    the region) fails only when it is asked for.
    """
    if per_class < 1:
        raise ValueError("per_class must be >= 1")
    region = scene.target_region
    rng = np.random.default_rng(seed)
    check = GoalCheck(scene)
    out: dict[str, list[Goal]] = {}
    for label, band in GENERALIZATION.items():
        goals: list[Goal] = []
        # Goals the planner service refuses before planning (goals.py) are redrawn: they
        # say nothing about a planner. Draws come in blocks; a mostly refused class fails.
        for _ in range(100):
            pos, rot = region.sample(rng, per_class)
            if band is not None:
                side = np.where(rng.random(per_class) < 0.5, -1.0, 1.0)
                beyond = rng.uniform(band[0], band[1], per_class)
                pos[:, 1] = region.center[1] + side * (0.5 * region.size[1] + beyond)
            p_base = pos @ scene.base_T_world[:3, :3].T + scene.base_T_world[:3, 3]
            for i in np.flatnonzero(check.accepts(p_base)):
                if len(goals) < per_class:
                    goals.append(Goal(f"{label} {len(goals)}", pos[i], rot[i]))
            if len(goals) == per_class:
                break
        else:
            if labels is None or label in labels:
                raise ValueError(
                    f"scene '{scene.name}': too few '{label}' goals the planner service accepts"
                )
            continue
        out[label] = goals
    return out if labels is None else {k: v for k, v in out.items() if k in labels}


@dataclass(frozen=True)
class Trial:
    """One planner's answer to one query, with its metrics."""

    planner: str
    goal: int
    trial: int
    metrics: TrialMetrics
    path: JointPath | None


def run_trials(
    scene: Scene,
    planners: Sequence[Planner],
    goals: Sequence[Goal],
    trials: int,
    seed: int = 0,
    timeout: float | None = None,
    progress: bool = True,
    desc: str = "",
) -> dict[str, list[Trial]]:
    """Every planner × goal × trial from the scene's start configuration.

    Returns the trials per planner name, in goal-then-trial order.
    """
    if trials < 1:
        raise ValueError("trials must be >= 1")
    names = [p.name for p in planners]
    if len(set(names)) != len(names):
        raise ValueError(f"planner names must be distinct: {names}")
    out: dict[str, list[Trial]] = {name: [] for name in names}
    bar = tqdm(
        total=len(planners) * len(goals) * trials, desc=desc or scene.name, disable=not progress
    )
    with bar:
        for g, goal in enumerate(goals):
            base_T_goal = goal.in_base(scene)
            for k in range(trials):
                for planner in planners:
                    rng = np.random.default_rng([seed, g, k])
                    result = planner.plan(
                        scene, base_T_goal, scene.start_configuration, rng, timeout
                    )
                    metrics = evaluate_trial(scene, result, base_T_goal)
                    out[planner.name].append(Trial(planner.name, g, k, metrics, result.path))
                    bar.update(1)
    return out


def summarize_all(
    planners: Sequence[Planner], results: dict[str, list[Trial]], goal: int | None = None
) -> list[PlannerSummary]:
    """One summary per planner (over all goals, or only goal index ``goal``)."""
    rows = []
    for p in planners:
        trials = [t.metrics for t in results[p.name] if goal is None or t.goal == goal]
        rows.append(summarize(p.name, trials, p.training_cost_s, p.ik_free, p.platform_agnostic))
    return rows


def scores(rows: Sequence[PlannerSummary], criteria: Sequence[str] = ALL_CRITERIA) -> np.ndarray:
    """The paper's score of each summary, normalized across ``rows``: ``(P,)``."""
    return paper_score([ScoreInputs.of(r) for r in rows], criteria)
