"""``urplanner eval``: a trained policy on seen / unseen goals (Table 7.4.2).

Success is what the planner service accepts (:mod:`~urplanner_core.evaluation.pipeline_eval`:
rollout, terminal stage to the request tolerance, timing within the limits, exact check of
the timed samples, fallback off). The rollout alone, within the scene's training
tolerance, is printed beside it as ``rollout``, with the reasons the pipeline rejected the
rest.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy, load_policy
from urplanner_core.config_fields import bounded
from urplanner_core.errors import UserError
from urplanner_core.evaluation.harness import GENERALIZATION, generalization_goals
from urplanner_core.evaluation.pipeline_eval import evaluate_pipeline
from urplanner_core.planning.learned import SELECTIONS, LearnedPlanner
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import Scene, available_scenes, load_scene

#: CLI names of the goal classes of :data:`GENERALIZATION`.
GOAL_CLASSES = dict(zip(("seen", "unseen5", "unseen10"), GENERALIZATION, strict=True))
#: Most goals per class ``urplanner eval --n`` accepts.
MAX_GOALS = 100_000


def policy_scene(policy: Policy) -> Scene:
    """The shipped scene a policy names. Its ``scene`` field is only ever a name looked up
    in ``models/scenes``, never a path that gets opened (:class:`UserError` otherwise)."""
    name = policy.scene_name
    if name not in available_scenes():
        raise UserError(
            f"policy {policy.name}: its scene {name[:80]!r} is not a shipped scene "
            "(models/scenes); pass --scene with the scene's name or YAML"
        )
    return load_scene(models_dir() / "scenes" / f"{name}.yaml")


def evaluate_policy(
    planner: LearnedPlanner,
    scene: Scene,
    goals: str = "seen",
    n: int = 50,
    seed: int = 1000,
    position_tolerance: float = 0.0,
    orientation_tolerance: float = 0.0,
) -> dict[str, object]:
    """Pipeline and rollout success, TCP length, clearance and cost over ``n`` goals.

    ``success_rate`` is the pipeline's (the one definition of success); the rollout of
    ``planner.select`` alone is ``rollout_success_rate``. Tolerances 0 = the service's
    defaults (1 mm / 0.01 rad).
    """
    label = GOAL_CLASSES[goals]
    goal_list = generalization_goals(scene, n, seed, [label])[label]
    ev = evaluate_pipeline(
        scene,
        planner.policy,
        goal_list,
        position_tolerance=position_tolerance,
        orientation_tolerance=orientation_tolerance,
        rollout_select=planner.select,
        seed=seed,
    )
    ok = ev.successes.any()
    return {
        "goals": float(ev.goals),
        "success_rate": ev.pipeline_success,
        "rollout_success_rate": ev.rollout_success,
        "rejected": ev.reasons,
        "tcp_length_m": float(np.mean(ev.tcp_lengths)) if ok else np.nan,
        "unshortened_tcp_length_m": float(np.mean(ev.unshortened_lengths)) if ok else np.nan,
        "min_clearance_cm": 100.0 * float(np.min(ev.min_clearances)) if ok else np.nan,
        "mean_clearance_cm": 100.0 * float(np.mean(ev.min_clearances)) if ok else np.nan,
        "max_position_error_mm": 1e3 * float(np.max(ev.position_errors)) if ok else np.nan,
        "max_orientation_error_mrad": (
            1e3 * float(np.max(ev.orientation_errors)) if ok else np.nan
        ),
        "generation_cost_ms": 1e3 * float(np.median(ev.planning_times)),
    }


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner eval``."""
    parser = sub.add_parser("eval", help="evaluate a policy on seen/unseen goals")
    parser.add_argument("--policy", type=Path, required=True)
    parser.add_argument("--scene", help="scene name or YAML (default: the policy's scene)")
    parser.add_argument("--goals", choices=tuple(GOAL_CLASSES), default="seen", nargs="+")
    parser.add_argument(
        "--n", type=bounded(int, 1, MAX_GOALS), default=50, help="goals per class"
    )
    parser.add_argument("--select", choices=SELECTIONS, default="actor")
    parser.add_argument("--seed", type=bounded(int, 0, 2**32 - 1), default=1000)
    parser.add_argument(
        "--position-tolerance",
        type=bounded(float, 0),
        default=0.0,
        help="request tolerance (m; 0 = the service's default, 1 mm)",
    )
    parser.add_argument(
        "--orientation-tolerance",
        type=bounded(float, 0),
        default=0.0,
        help="request tolerance (rad; 0 = the service's default, 0.01 rad)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print one line per goal class."""
    policy = load_policy(args.policy)
    scene = load_scene(args.scene) if args.scene else policy_scene(policy)
    policy.check_scene(scene)
    planner = LearnedPlanner(policy, args.select)
    classes = [args.goals] if isinstance(args.goals, str) else args.goals
    print(
        f"{planner.name} on {scene.name}, {args.n} goals per class. 'service': answered by "
        "the planner pipeline (fallback off) within the request tolerance, timed, exact-"
        f"checked; 'rollout': the {args.select} rollout alone within the scene's training "
        "tolerance"
    )
    print(
        f"{'goals':>9} {'service':>8} {'rollout':>8} {'TCP len (m)':>12} {'unshortened':>12} "
        f"{'min clr (cm)':>13} {'max err (mm)':>13} {'p50 (ms)':>9}  rejected"
    )
    for goals in classes:
        r = evaluate_policy(
            planner,
            scene,
            goals,
            args.n,
            args.seed,
            position_tolerance=args.position_tolerance,
            orientation_tolerance=args.orientation_tolerance,
        )
        rejected = ", ".join(f"{v} {k}" for k, v in sorted(r["rejected"].items())) or "-"
        print(
            f"{goals:>9} {100 * r['success_rate']:>7.1f}% {100 * r['rollout_success_rate']:>7.1f}%"
            f" {r['tcp_length_m']:>12.3f} {r['unshortened_tcp_length_m']:>12.3f}"
            f" {r['min_clearance_cm']:>13.2f} {r['max_position_error_mm']:>13.3f}"
            f" {r['generation_cost_ms']:>9.1f}  {rejected}"
        )
    return 0
