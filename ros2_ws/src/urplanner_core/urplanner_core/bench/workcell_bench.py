"""``urplanner bench workcell``: the calls a workcell's service answers, class by class.

Per scene and class (:mod:`urplanner_core.evaluation.workcell`: seen, sequence, jittered,
unseen5, unseen10, rotated, moving), the same feasible queries go to the service pipeline
with the scene's default policy (fallback off) and to IK + RRTConnect with OMPL's
simplification through the same timing and exact check, in the same run. Reported: learned
success, the share the fallback would answer, planning time p50/p95 (in process, no ROS
round trip), TCP length p90 of both on the queries both answered and the per-query ratio
p90, and the largest final errors.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from urplanner_core.bench.env_bench import write_section
from urplanner_core.errors import UserError
from urplanner_core.evaluation.workcell import CLASSES, classical_pipeline, run_class, summarize
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning.config import STAGES as PIPELINE_STAGES
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline
from urplanner_core.planning.service_planner import service_config
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

DEFAULT_SCENES = "default,scenario1_kuka,scenario2_panda_simple,scenario3_panda_complex"
#: The learned pipeline's optional stages (all on in the service; ``PipelineConfig.stages``).
STAGES = frozenset(PIPELINE_STAGES)


def learned_config(stages: frozenset[str] = STAGES, proxy_first: bool = True) -> PipelineConfig:
    """The service's pipeline with the fallback off and only ``stages`` of :data:`STAGES`
    on (an ablation of the stages; the service runs them all); ``proxy_first=False``: the
    direct rollouts aim at the goal itself (``PipelineConfig.proxy_first``'s ablation)."""
    unknown = sorted(set(stages) - STAGES)
    if unknown:
        raise ValueError(f"unknown pipeline stages {unknown} (of {', '.join(sorted(STAGES))})")
    on = tuple(s for s in PIPELINE_STAGES if s in stages)
    return service_config(PipelineConfig(stages=on, proxy_first=proxy_first))


def bench_scene(
    scene_name: str,
    classes: list[str],
    n: int,
    seed: int,
    policies: Path,
    position_tolerance: float = 0.0,
    orientation_tolerance: float = 0.0,
    progress: bool = True,
    baseline: bool = True,
    rotated_yaw: float | None = None,
    stages: frozenset[str] = STAGES,
    proxy_first: bool = True,
) -> tuple[str, dict[str, dict[str, float | str]]]:
    """``(policy name, {class: summary})`` of one scene (``baseline=False``: the learned
    pipeline alone, no RRTConnect columns; ``stages``, ``proxy_first``: the learned
    pipeline's optional stages that are on and where its direct rollouts aim, see
    :func:`learned_config`)."""
    scene = load_scene(scene_name)
    learned = PlanningPipeline(scene, policies, learned_config(stages, proxy_first))
    if learned.default_policy is None:
        raise UserError(f"no policy for scene '{scene.name}' in {policies}")
    classical = classical_pipeline(scene) if baseline else None
    learned.warm_up()  # compiled kernels and caches, as the service does at start
    out: dict[str, dict[str, float | str]] = {}
    with tqdm(total=n * len(classes), desc=scene.name, disable=not progress) as bar:
        for label in classes:
            try:
                calls = run_class(
                    scene,
                    label,
                    n,
                    learned,
                    classical,
                    seed,
                    position_tolerance,
                    orientation_tolerance,
                    progress=lambda: bar.update(1),
                    rotated_yaw=rotated_yaw,
                )
            except ValueError as exc:  # a class with no feasible goal in this cell
                out[label] = {"queries": 0.0, "note": str(exc)}
                continue
            out[label] = summarize(calls)
    return learned.default_policy, out


def _pct(row: dict[str, float], key: str) -> str:
    return f"{100 * row[key]:.0f}%" if key in row else "-"


def _num(row: dict[str, float], key: str, fmt: str = ".2f") -> str:
    return format(row[key], fmt) if key in row else "-"


def table(results: list[tuple[str, str, dict[str, dict[str, float | str]]]], n: int) -> str:
    """The Markdown table and its legend."""
    lines = [
        f"{n} feasible queries per class (the service accepts the goal and IK finds a "
        "collision-free configuration for it). Learned: the service pipeline with the "
        "scene's default policy, fallback off (request tolerance 1 mm / 0.01 rad); "
        "rollout: the share the policy's own rollout answered (μ(s) / APE2 selection + "
        "terminal stage, no later stage); fallback: the share the service with fallback on "
        "would answer by RRTConnect; "
        "RRTConnect: IK + OMPL RRTConnect + simplification through the same timing and "
        "exact check, same queries. TCP p90 over the queries both answered; ratio: p90 of "
        "learned / RRTConnect TCP per query.",
        "",
        "| Scene | Policy | Class | Learned | Rollout | Fallback | p50 / p95 (ms) | RRTConnect "
        "| RRTConnect p50 (ms) | TCP p90 learned / RRTConnect (m) | TCP ratio p90 "
        "| Max error (mm / mrad) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, policy, rows in results:
        for label, r in rows.items():
            if not r["queries"]:
                lines.append(f"| {scene} | {policy} | {label} | no feasible goals: {r['note']} |")
                continue
            err = (
                f"{r['max_position_error_mm']:.2f} / {r['max_orientation_error_mrad']:.1f}"
                if "max_position_error_mm" in r
                else "-"
            )
            lines.append(
                f"| {scene} | {policy} | {label} | {_pct(r, 'learned_success')} "
                f"| {_pct(r, 'rollout_share')} | {_pct(r, 'fallback_share')} "
                f"| {r['p50_ms']:.1f} / {r['p95_ms']:.1f} "
                f"| {_pct(r, 'classical_success')} | {_num(r, 'classical_p50_ms', '.0f')} "
                f"| {_num(r, 'tcp_p90')} / {_num(r, 'classical_tcp_p90')} "
                f"| {_num(r, 'tcp_ratio_p90')} | {err} |"
            )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench workcell``."""
    parser = sub.add_parser(
        "workcell", help="learned vs RRTConnect on the calls a workcell's service answers"
    )
    parser.add_argument("--scenes", default=DEFAULT_SCENES, help="comma-separated scenes")
    parser.add_argument(
        "--classes", default=",".join(CLASSES), help=f"comma-separated ({', '.join(CLASSES)})"
    )
    parser.add_argument("--n", type=int, default=50, help="queries per class")
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.add_argument(
        "--section", default="workcell", help="name of the --out section to replace"
    )
    parser.add_argument(
        "--rotated-yaw",
        type=float,
        help="top of the rotated class's yaw band (degrees; default max(the scene's range, 45))",
    )
    parser.add_argument(
        "--no-baseline", action="store_true", help="learned only (no IK + RRTConnect runs)"
    )
    parser.add_argument(
        "--stages",
        default=",".join(sorted(STAGES)),
        help="the learned pipeline's optional stages that are on (comma-separated of "
        f"{', '.join(sorted(STAGES))}, or 'none'; default all, as the service)",
    )
    parser.add_argument(
        "--no-proxy-first",
        action="store_true",
        help="the direct rollouts aim at a goal outside the policy's trained space itself, "
        "and the proxy stage at its proxy (the ablation; the service aims at the proxy first)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=run)


def parse_classes(text: str) -> list[str]:
    """The ``--classes`` list: comma-separated of :data:`CLASSES` (``UserError`` else)."""
    classes = [c.strip() for c in text.split(",") if c.strip()]
    unknown = [c for c in classes if c not in CLASSES]
    if unknown or not classes:
        raise UserError(f"--classes: unknown {unknown} (choose from {', '.join(CLASSES)})")
    return classes


def run(args: argparse.Namespace) -> int:
    """Run every scene, print the table, write it into ``--out``."""
    if args.n < 1:
        raise UserError("--n must be >= 1")
    classes = parse_classes(args.classes)
    if args.rotated_yaw is not None and not 0 < args.rotated_yaw <= 180:
        raise UserError("--rotated-yaw must be in (0, 180] degrees")
    stages = frozenset(x.strip() for x in args.stages.split(",") if x.strip()) - {"none"}
    if stages - STAGES:
        raise UserError(
            f"--stages: unknown {sorted(stages - STAGES)} (of {', '.join(sorted(STAGES))})"
        )
    policies = args.policies or models_dir() / "policies"
    results = []
    for name in [s.strip() for s in args.scenes.split(",") if s.strip()]:
        with frozen_heap():
            policy, rows = bench_scene(
                name,
                classes,
                args.n,
                args.seed,
                policies,
                progress=not args.no_progress,
                baseline=not args.no_baseline,
                rotated_yaw=None if args.rotated_yaw is None else np.radians(args.rotated_yaw),
                stages=stages,
                proxy_first=not args.no_proxy_first,
            )
        results.append((name, policy, rows))
    body = table(results, args.n)
    print(body)
    if args.out:
        command = (
            f"urplanner bench workcell --scenes {args.scenes} --classes {','.join(classes)} "
            f"--n {args.n} --seed {args.seed}"
            + (f" --policies {args.policies}" if args.policies else "")
            + (" --no-baseline" if args.no_baseline else "")
            + (f" --rotated-yaw {args.rotated_yaw:g}" if args.rotated_yaw is not None else "")
            + (f" --stages {','.join(sorted(stages)) or 'none'}" if stages != STAGES else "")
            + (" --no-proxy-first" if args.no_proxy_first else "")
            + f" --out {args.out} --section {args.section}"
        )
        write_section(args.out, args.section, command, body)
        print(f"wrote {args.out}")
    return 0
