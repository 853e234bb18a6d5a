"""``urplanner eval``: a trained policy on seen / unseen goals (Table 7.4.2).

Every reported success is verified by the exact clearance check (``evaluate_trial``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import load_policy
from urplanner_core.evaluation.harness import GENERALIZATION, generalization_goals, run_trials
from urplanner_core.planning.learned import SELECTIONS, LearnedPlanner
from urplanner_core.scene.scene import Scene, load_scene

#: CLI names of the goal classes of :data:`GENERALIZATION`.
GOAL_CLASSES = dict(zip(("seen", "unseen5", "unseen10"), GENERALIZATION, strict=True))


def evaluate_policy(
    planner: LearnedPlanner,
    scene: Scene,
    goals: str = "seen",
    n: int = 50,
    seed: int = 1000,
    progress: bool = False,
) -> dict[str, float]:
    """Success rate, TCP length, exact clearance and steps over ``n`` goals of a class."""
    label = GOAL_CLASSES[goals]
    goal_list = generalization_goals(scene, n, seed)[label]
    trials = run_trials(scene, [planner], goal_list, 1, seed, progress=progress, desc=goals)
    rows = trials[planner.name]
    ok = [t for t in rows if t.metrics.success]
    return {
        "goals": float(len(rows)),
        "success_rate": len(ok) / len(rows),
        "tcp_length_m": float(np.mean([t.metrics.trajectory_length for t in ok]))
        if ok
        else np.nan,
        "min_clearance_cm": float(np.min([t.metrics.min_distance_cm for t in ok]))
        if ok
        else np.nan,
        "mean_clearance_cm": (
            float(np.mean([t.metrics.min_distance_cm for t in ok])) if ok else np.nan
        ),
        "steps": float(np.mean([len(t.path) - 1 for t in ok])) if ok else np.nan,
        "generation_cost_ms": 1e3 * float(np.mean([t.metrics.generation_cost for t in rows])),
    }


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner eval``."""
    parser = sub.add_parser("eval", help="evaluate a policy on seen/unseen goals")
    parser.add_argument("--policy", type=Path, required=True)
    parser.add_argument("--scene", help="scene name or YAML (default: the policy's scene)")
    parser.add_argument("--goals", choices=tuple(GOAL_CLASSES), default="seen", nargs="+")
    parser.add_argument("--n", type=int, default=50, help="goals per class")
    parser.add_argument("--select", choices=SELECTIONS, default="actor")
    parser.add_argument("--seed", type=int, default=1000)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print one line per goal class."""
    policy = load_policy(args.policy)
    scene = load_scene(args.scene or policy.scene_name)
    policy.check_scene(scene)
    planner = LearnedPlanner(policy, args.select)
    classes = [args.goals] if isinstance(args.goals, str) else args.goals
    print(f"{planner.name} on {scene.name} ({args.n} goals per class, exact-check verified)")
    print(
        f"{'goals':>9} {'success':>8} {'TCP len (m)':>12} {'min clr (cm)':>13} "
        f"{'mean clr (cm)':>14} {'steps':>6} {'GC (ms)':>8}"
    )
    for goals in classes:
        r = evaluate_policy(planner, scene, goals, args.n, args.seed)
        print(
            f"{goals:>9} {100 * r['success_rate']:>7.1f}% {r['tcp_length_m']:>12.3f} "
            f"{r['min_clearance_cm']:>13.2f} {r['mean_clearance_cm']:>14.2f} "
            f"{r['steps']:>6.1f} {r['generation_cost_ms']:>8.1f}"
        )
    return 0
