"""``urplanner bench pipeline``: learned answers through the service pipeline vs RRTConnect.

Per scene, the same seen goals (from the scene's start, drawn as ``urplanner eval`` draws
them, refused goals redrawn) go to

- the service pipeline with the scene's default policy and the fallback off: a goal counts
  only when a learned trajectory passes the terminal stage (to the request tolerance), the
  time parameterization within the limits and the exact check of the timed samples; the
  policy's rollout alone (within the scene's training tolerance) is reported beside it;
- the service pipeline with no policy: IK + OMPL RRTConnect with OMPL's simplification,
  through the same timing and exact check (the classical baseline, in the same run).

Times are in-process wall times of ``PlanningPipeline.plan`` (no ROS round trip).

Goals the service refuses before planning (the goal rules of
:mod:`~urplanner_core.scene.goals`: beyond reach, inside an obstacle or its margin, or a
pose that puts the hand in an obstacle) are counted with their latency, and so are tight
goals (:func:`~urplanner_core.planning.request.tight_goal`: the pose itself has no
collision-free IK solution), which the service answers GOAL_IN_COLLISION after its first
rollout misses; each is then given to IK + OMPL RRTConnect directly, without the service's
rules, and one it answers is a false refusal.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.errors import UserError
from urplanner_core.evaluation.harness import generalization_goals
from urplanner_core.evaluation.pipeline_eval import evaluate_pipeline
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning import errors
from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
)
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

DEFAULT_SCENES = "default,scenario1_kuka,scenario2_panda_simple,scenario3_panda_complex"
#: The codes of a goal refused before planning or, tight, after its first rollout (with the
#: fallback off, no other stage gives them).
REFUSAL_CODES = (errors.GOAL_IN_COLLISION, errors.NO_IK_SOLUTION)


def bench_scene(
    scene_name: str,
    goals: int,
    seed: int,
    position_tolerance: float,
    orientation_tolerance: float,
    policies: Path,
    rollout_select: str = "ape2",
) -> dict[str, object]:
    """One row: learned (service, fallback off) and RRTConnect on the same goals."""
    scene = load_scene(scene_name)
    library = learned_pipeline(scene, policies)
    if library.default_policy is None:
        raise UserError(f"no policy for scene '{scene.name}' in {policies}")
    policy = library.policies[library.default_policy]
    goal_list = generalization_goals(scene, goals, seed, ["seen"])["seen"]
    learned = evaluate_pipeline(
        scene,
        policy,
        goal_list,
        position_tolerance=position_tolerance,
        orientation_tolerance=orientation_tolerance,
        rollout_select=rollout_select,
        seed=seed,
    )
    classical = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    rrt_ok, rrt_len, rrt_time = [], [], []
    for g, goal in enumerate(goal_list):
        response = classical.plan(
            PlanningRequest(
                goal.in_base(scene),
                scene.start_configuration,
                position_tolerance=position_tolerance,
                orientation_tolerance=orientation_tolerance,
            ),
            np.random.default_rng([seed, g]),
        )
        rrt_ok.append(response.success)
        rrt_len.append(response.path_length)
        rrt_time.append(response.planning_time)
    rrt_ok_arr, rrt_len_arr = np.array(rrt_ok), np.array(rrt_len)
    refused = np.isin(learned.codes, REFUSAL_CODES)
    # Each refused goal to IK + RRTConnect itself, past the service's goal rules.
    direct_rrt = OmplPlanner(OmplConfig(algorithm="rrtconnect"))
    false_refusals = 0
    for g in np.flatnonzero(refused):
        result = direct_rrt.plan(
            scene, goal_list[g].in_base(scene), scene.start_configuration,
            np.random.default_rng([seed, int(g)]),
        )
        false_refusals += int(result.success)
    times = learned.planning_times
    reachable = learned.successes | rrt_ok_arr
    learned_len = np.full(len(goal_list), np.nan)
    learned_len[learned.successes] = learned.tcp_lengths
    both = learned.successes & rrt_ok_arr
    return {
        "scene": scene.name,
        "policy": library.default_policy,
        "goals": len(goal_list),
        "learned": learned,
        "rrt_success": float(rrt_ok_arr.mean()),
        "reachable": int(reachable.sum()),
        "direct_of_reachable": float(learned.direct[reachable].mean())
        if reachable.any()
        else np.nan,
        "learned_of_reachable": float(learned.successes[reachable].mean())
        if reachable.any()
        else np.nan,
        "answer_ms": 1e3 * times[learned.successes] if learned.successes.any() else None,
        "refused": int(refused.sum()),
        "refused_p95_ms": 1e3 * float(np.percentile(times[refused], 95))
        if refused.any()
        else np.nan,
        "false_refusals": false_refusals,
        "rrt_reaches": int(rrt_ok_arr.sum()) + false_refusals,
        "rrt_p50_ms": 1e3 * float(np.median(rrt_time)),
        "rrt_tcp": float(np.mean(rrt_len_arr[rrt_ok_arr])) if rrt_ok_arr.any() else np.nan,
        "both": int(both.sum()),
        "learned_tcp_both": float(np.mean(learned_len[both])) if both.any() else np.nan,
        "rrt_tcp_both": float(np.mean(rrt_len_arr[both])) if both.any() else np.nan,
        "shorter_share": float(np.mean(learned_len[both] <= rrt_len_arr[both]))
        if both.any()
        else np.nan,
    }


def table(
    rows: list[dict[str, object]], position_tolerance: float, rot_tol: float, select: str
) -> str:
    """The Markdown table and its legend."""
    lines = [
        f"Request tolerance {1e3 * position_tolerance:g} mm / {rot_tol:g} rad, seen goals from "
        "the scene's start, fallback off for the learned rows. Learned: the service pipeline "
        "(rollout, terminal stage, shortcut, TOPP-RA timing, exact check of the timed "
        f"samples); rollout: the {select} rollout alone within the scene's training tolerance "
        "(not what the service returns). RRTConnect: IK + OMPL RRTConnect + OMPL "
        "simplification through the same timing and exact check. TCP lengths are of the "
        "timed trajectories; 'both' compares the goals both answered. Reachable: goals the "
        "learned or RRTConnect answered. Direct: answered by the policy's own rollout (μ(s) "
        "or APE2 selection + terminal stage), no later stage (of all goals, and in brackets "
        "of the reachable ones). p50 / p90 are of the learned "
        "answers. Refused: goals the service refused before planning (goal rules) or after its "
        "first rollout (a tight goal: the pose itself has no collision-free IK solution), "
        "their p95 latency, and how many of them IK + RRTConnect answers without those rules "
        "(false refusals, of the goals RRTConnect reaches).",
        "",
        "| Scene | Policy | Goals | Learned success | Of reachable | Direct | Rollout "
        "| Rejected | Max error (mm / mrad) | p50 / p90 (ms) | Refused: goals, p95 (ms), false "
        "| TCP before → after shortcut (m) | Min clearance (cm) "
        "| RRTConnect success | RRTConnect p50 (ms) | TCP both: learned / RRTConnect (m) "
        "| Learned ≤ RRTConnect |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ev = r["learned"]
        ok = ev.successes.any()
        err = (
            f"{1e3 * ev.position_errors.max():.3f} / {1e3 * ev.orientation_errors.max():.2f}"
            if ok
            else "-"
        )
        answers = r["answer_ms"]
        speed = (
            "{:.1f} / {:.1f}".format(*np.percentile(answers, [50, 90]))
            if answers is not None
            else "-"
        )
        refused = (
            f"{r['refused']}, {r['refused_p95_ms']:.1f}, "
            f"{r['false_refusals']} of {r['rrt_reaches']}"
            if r["refused"]
            else f"0, -, 0 of {r['rrt_reaches']}"
        )
        tcp = (
            f"{np.mean(ev.unshortened_lengths):.3f} → {np.mean(ev.tcp_lengths):.3f}" if ok else "-"
        )
        clear = f"{100 * ev.min_clearances.min():.2f}" if ok else "-"
        lines.append(
            f"| {r['scene']} | {r['policy']} | {r['goals']} | {100 * ev.pipeline_success:.1f}% "
            f"| {100 * r['learned_of_reachable']:.1f}% ({r['reachable']}) "
            f"| {100 * ev.direct_share:.1f}% ({100 * r['direct_of_reachable']:.1f}%) "
            f"| {100 * ev.rollout_success:.1f}% | {ev.reasons_text()} | {err} "
            f"| {speed} | {refused} | {tcp} | {clear} | {100 * r['rrt_success']:.1f}% "
            f"| {r['rrt_p50_ms']:.1f} | {r['learned_tcp_both']:.3f} / {r['rrt_tcp_both']:.3f} "
            f"({r['both']} goals) | {100 * r['shorter_share']:.0f}% |"
        )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench pipeline``."""
    parser = sub.add_parser(
        "pipeline", help="learned answers through the service pipeline vs RRTConnect"
    )
    parser.add_argument("--scenes", default=DEFAULT_SCENES, help="comma-separated scenes")
    parser.add_argument("--goals", type=int, default=50, help="seen goals per scene")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--position-tolerance", type=float, default=1e-3, help="m")
    parser.add_argument("--orientation-tolerance", type=float, default=0.01, help="rad")
    parser.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    parser.add_argument(
        "--rollout-select",
        choices=("actor", "ape2"),
        default="ape2",
        help="the rollout of the 'rollout' column (the paper evaluates APE2's selection)",
    )
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every scene, print the table, write it into ``--out``."""
    if args.goals < 1:
        raise UserError("--goals must be >= 1")
    if not (args.position_tolerance > 0 and args.orientation_tolerance > 0):
        raise UserError("--position-tolerance and --orientation-tolerance must be > 0")
    policies = args.policies or models_dir() / "policies"
    rows = []
    for name in [s.strip() for s in args.scenes.split(",") if s.strip()]:
        # As the planner service runs: the heap frozen out of full collections.
        with frozen_heap():
            rows.append(
                bench_scene(
                    name,
                    args.goals,
                    args.seed,
                    args.position_tolerance,
                    args.orientation_tolerance,
                    policies,
                    args.rollout_select,
                )
            )
        print(f"{name}: done", flush=True)
    body = table(rows, args.position_tolerance, args.orientation_tolerance, args.rollout_select)
    print(body)
    if args.out:
        command = (
            f"urplanner bench pipeline --scenes {args.scenes} --goals {args.goals} "
            f"--seed {args.seed} --position-tolerance {args.position_tolerance:g} "
            f"--orientation-tolerance {args.orientation_tolerance:g} "
            f"--rollout-select {args.rollout_select}"
            + (f" --policies {args.policies}" if args.policies else "")
            + f" --out {args.out}"
        )
        write_section(args.out, "pipeline", command, body)
        print(f"wrote {args.out}")
    return 0
