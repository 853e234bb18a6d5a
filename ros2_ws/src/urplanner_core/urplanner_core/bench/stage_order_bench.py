"""``urplanner bench stage-order``: the later stages in the chain's order vs the order of
the policy's stage evidence (:mod:`~urplanner_core.planning.evidence`), side by side.

Per scene, the workcell call classes (:func:`~urplanner_core.evaluation.workcell.run_class`,
fallback off, 1 mm / 0.01 rad) go to two learned pipelines in the same run: one with
``stage_order`` off (the chain's order) and one with it on. The classes' queries are drawn
alike from the seed (``sequence`` and ``moving`` continue from each pipeline's own answers).
Measure the evidence with another seed (``urplanner stages measure`` uses 0; this bench
2000), so the queries compared are not those it was measured on.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.bench.workcell_bench import parse_classes
from urplanner_core.errors import UserError
from urplanner_core.evaluation.stage_evidence import MEASURE_CLASSES
from urplanner_core.evaluation.workcell import CLASSES, rollout_answered, run_class
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene


def _row(calls: list) -> tuple[float, float, float, float, float]:
    ok = np.array([c.learned.success for c in calls])
    ms = 1e3 * np.array([c.learned.planning_time for c in calls])
    direct = np.mean([rollout_answered(c.learned) for c in calls])
    return ok.mean(), float(direct), np.median(ms), np.percentile(ms, 90), ms.mean()


def bench_scene(
    scene_name: str, classes: list[str], n: int, seed: int, policies: Path
) -> tuple[list[str], str]:
    """Table rows of one scene, and a note on its evidence."""
    scene = load_scene(scene_name)
    pipes: dict[bool, PlanningPipeline] = {}
    for on in (False, True):
        pipes[on] = learned_pipeline(scene, policies, PipelineConfig(stage_order=on))
        pipes[on].warm_up()
    policy = pipes[True].default_policy
    if policy is None:
        raise UserError(f"no policy for scene '{scene.name}' in {policies}")
    evidence = pipes[True].evidence.get(policy)
    if evidence is None:
        note = f"`{scene.name}`: no evidence ({pipes[True].evidence_notes.get(policy, '')})"
    else:
        keys = [getattr(s, "key", s.name) for s in pipes[True].stages_for(policy)]
        note = (
            f"`{scene.name}`: evidence of {evidence.calls} calls, {evidence.misses} misses; "
            f"order {', '.join(keys[1:-1])}"
        )
    rows = []
    totals: dict[bool, list] = {False: [], True: []}
    for label in classes:
        cells = {}
        for on in (False, True):
            calls = run_class(scene, label, n, pipes[on], None, seed)
            totals[on] += calls
            cells[on] = _row(calls)
        rows.append(_line(scene.name, label, cells))
    rows.append(_line(scene.name, "**all**", {on: _row(totals[on]) for on in (False, True)}))
    return rows, note


def _line(scene: str, label: str, cells: dict[bool, tuple]) -> str:
    a, b = cells[False], cells[True]
    return (
        f"| {scene} | {label} | {100 * a[0]:.0f} / {100 * b[0]:.0f} | "
        f"{100 * a[1]:.0f} / {100 * b[1]:.0f} | {a[2]:.1f} / {b[2]:.1f} | "
        f"{a[3]:.1f} / {b[3]:.1f} | {a[4]:.1f} / {b[4]:.1f} |"
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench stage-order``."""
    parser = sub.add_parser(
        "stage-order", help="later stages in the chain's order vs the stage evidence's"
    )
    parser.add_argument("--scenes", required=True, help="comma-separated scenes")
    parser.add_argument(
        "--classes",
        default=",".join(MEASURE_CLASSES),
        help=f"comma-separated ({', '.join(CLASSES)})",
    )
    parser.add_argument("--n", type=int, default=20, help="queries per class")
    parser.add_argument("--seed", type=int, default=2000)
    parser.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.add_argument("--section", default="stage-order", help="section of --out")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run every scene, print the table, write it into ``--out``."""
    if args.n < 1:
        raise UserError("--n must be >= 1")
    classes = parse_classes(args.classes)
    policies = args.policies or models_dir() / "policies"
    rows, notes = [], []
    for name in [s.strip() for s in args.scenes.split(",") if s.strip()]:
        with frozen_heap():
            scene_rows, note = bench_scene(name, classes, args.n, args.seed, policies)
        rows += scene_rows
        notes.append(note)
    body = "\n".join(
        [
            f"{args.n} queries per class, fallback off, 1 mm / 0.01 rad; each cell: chain's "
            "order / evidence order, same run (in process). Rollout: the share the policy's "
            "own rollout answered.",
            "",
            "| Scene | Class | Success % | Rollout % | p50 ms | p90 ms | mean ms |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
            *[f"- {note}" for note in notes],
        ]
    )
    print(body)
    if args.out:
        command = (
            f"urplanner bench stage-order --scenes {args.scenes} --classes {','.join(classes)} "
            f"--n {args.n} --seed {args.seed}"
            + (f" --policies {args.policies}" if args.policies else "")
            + f" --out {args.out} --section {args.section}"
        )
        write_section(args.out, args.section, command, body)
        print(f"wrote {args.out}")
    return 0
