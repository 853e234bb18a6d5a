"""``urplanner bench updates``: the cost of a live scene update, and of planning after it.

For each size N, :meth:`~urplanner_core.library.live.LivePlanner.update` adds N small boxes
(2 cm, 1.5–4 m from the base: out of reach, inside the workspace bound) to the scene, one
request is planned in the updated scene beside the same request in the scene as it was
(the baseline, in the same run), and a second update removes the boxes again. Wall time
and this thread's CPU time of each update are reported (the CPU time is the work itself,
whatever else the machine runs).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.config_fields import bounded
from urplanner_core.errors import UserError
from urplanner_core.library.live import LivePlanner
from urplanner_core.library.updates import ObstacleUpdate, SceneUpdateError
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.scene.scene import Scene, load_scene


def far_boxes(n: int, seed: int, tag: str = "far") -> list[ObstacleUpdate]:
    """``n`` 2 cm boxes 1.5–4 m from the world origin, 0–2 m high (seeded)."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    radius = rng.uniform(1.5, 4.0, n)
    height = rng.uniform(0.0, 2.0, n)
    return [
        ObstacleUpdate(
            "add",
            f"{tag}{i}",
            "box",
            (0.02, 0.02, 0.02),
            (
                float(radius[i] * np.cos(angle[i])),
                float(radius[i] * np.sin(angle[i])),
                float(height[i]),
            ),
        )
        for i in range(n)
    ]


def _timed(call: object) -> tuple[object, float, float]:
    wall, cpu = time.perf_counter(), time.thread_time()
    result = call()  # type: ignore[operator]
    return result, time.perf_counter() - wall, time.thread_time() - cpu


def run_sizes(scene: Scene, sizes: list[int], seed: int) -> list[dict[str, float]]:
    """One row per size: update/removal times and a plan's time before and after."""
    planner = LivePlanner(scene, None, PipelineConfig(retries=0))
    planner.pipeline.warm_up()
    positions, rotations = scene.target_region.sample(np.random.default_rng(seed), 1)
    request = PlanningRequest(
        scene.goal_in_base(positions, rotations)[0], scene.start_configuration
    )
    rows = []
    for n in sizes:
        before = planner.plan(request)
        boxes = far_boxes(n, seed + n)
        try:
            _, wall, cpu = _timed(lambda b=boxes: planner.update(b))
        except SceneUpdateError as exc:
            raise UserError(f"{n} boxes: {exc}") from None
        after = planner.plan(request)
        removal = [ObstacleUpdate("remove", u.name) for u in boxes]
        _, removal_wall, _ = _timed(lambda r=removal: planner.update(r))
        rows.append(
            {
                "boxes": n,
                "update_wall": wall,
                "update_cpu": cpu,
                "removal_wall": removal_wall,
                "plan_before": before.planning_time,
                "plan_after": after.planning_time,
                "success_before": float(before.success),
                "success_after": float(after.success),
            }
        )
    return rows


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench updates``."""
    parser = sub.add_parser("updates", help="cost of live scene updates and plans after them")
    parser.add_argument("--scene", default="default", help="scene name or YAML path")
    parser.add_argument(
        "--sizes", default="1000,3000,10000", help="comma-separated box counts (each ≥ 1)"
    )
    parser.add_argument("--seed", type=bounded(int, 0, 2**32 - 1), default=0)
    parser.add_argument("--out", type=Path, help="Markdown file for the result section")
    parser.set_defaults(func=run)


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--sizes: expected comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 1 or max(sizes) > 1_000_000:
        raise UserError(f"--sizes: every size must be in 1..1000000, got {text!r}")
    return sizes


def run(args: argparse.Namespace) -> int:
    """Time the updates and print the table."""
    sizes = _sizes(args.sizes)
    scene = load_scene(args.scene)
    rows = run_sizes(scene, sizes, args.seed)
    lines = [
        f"Scene `{scene.name}` ({scene.obstacles.count} obstacles); each size adds that many "
        "2 cm boxes out of reach in one update, plans one request (the same before and "
        "after, in-process, the full pipeline with its fallback) and removes the boxes "
        "again. CPU = this thread's time in the update.",
        "",
        "| boxes added | update wall | update CPU | removal wall | plan before | plan after |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['boxes']} | {r['update_wall']:.2f} s | {r['update_cpu']:.2f} s | "
            f"{r['removal_wall']:.2f} s | {1e3 * r['plan_before']:.1f} ms"
            f"{'' if r['success_before'] else ' (failed)'} | {1e3 * r['plan_after']:.1f} ms"
            f"{'' if r['success_after'] else ' (failed)'} |"
        )
    body = "\n".join(lines)
    print(body)
    if args.out is not None:
        command = "urplanner bench updates " + " ".join(sys.argv[3:])
        write_section(args.out, "bench updates", command.strip(), body)
    return 0
