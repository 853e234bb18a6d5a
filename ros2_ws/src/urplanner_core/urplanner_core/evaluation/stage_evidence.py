"""``urplanner stages measure``: the stage evidence of a scene's policy, measured through the
service pipeline (:mod:`~urplanner_core.planning.evidence` says what it is for).

The workcell call classes (:data:`MEASURE_CLASSES`, :func:`~urplanner_core.evaluation.
workcell.run_class`, fallback off, 1 mm / 0.01 rad) are drawn and answered as ``bench
workcell`` does; every call is then planned again by the direct rollouts alone, and each
call they miss by every later stage alone (the chain's own finishers: terminal stage,
shortcut, timing, exact check), each with the call's own generator. A class without
feasible goals in the cell (``rotated`` where the region's orientations leave none) is
left out, and the evidence names the classes measured. A tight goal
(answered ``GOAL_IN_COLLISION`` by the direct rollouts) is no miss: the pipeline runs no
later stage for it. ``urplanner fit`` measures it after it installs a policy.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from urplanner_core.errors import UserError
from urplanner_core.evaluation.workcell import CLASSES, run_class
from urplanner_core.planning import errors
from urplanner_core.planning.chain import Chain, stage_key
from urplanner_core.planning.evidence import (
    FIRST,
    LAST,
    MIN_MISSES,
    Miss,
    StageEvidence,
    evidence_path,
    file_sha256,
    write_evidence,
)
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.scene.scene import Scene

#: The call classes measured: those a workcell's service answers from its start, its
#: previous answers, a moved start, a turned goal and a moved basket.
MEASURE_CLASSES = ("seen", "sequence", "jittered", "rotated", "moving")
#: Calls per class.
MEASURE_CALLS = 15


def measure_stages(
    pipeline: PlanningPipeline,
    n: int = MEASURE_CALLS,
    seed: int = 0,
    classes: Sequence[str] = MEASURE_CLASSES,
    progress: Callable[[], None] | None = None,
) -> StageEvidence:
    """The evidence of ``pipeline``'s default policy (module docstring). ``pipeline``
    must have the fallback off; its chain is restored when this returns."""
    if pipeline.config.fallback:
        raise ValueError("measure_stages: the pipeline's fallback must be off")
    policy = pipeline.default_policy
    if policy is None:
        raise UserError(f"no policy for scene '{pipeline.scene.name}'")
    path = pipeline.policies[policy].path
    if path is None:
        raise UserError(f"policy '{policy}' has no file to store its evidence beside")
    scene = pipeline.scene
    full = pipeline.chain
    alone = {stage_key(s): Chain((s,), full.finishers) for s in full.stages}
    later = [k for k in full.keys if k not in (FIRST, LAST)]
    missed: list[Miss] = []
    calls = direct = 0
    try:
        queries, measured = [], []
        for label in classes:
            try:
                queries += run_class(scene, label, n, pipeline, None, seed)
            except ValueError as exc:  # a class without feasible goals in this cell
                if "no feasible" not in str(exc):
                    raise
                continue
            measured.append(label)
        if not queries:
            raise UserError(f"scene '{scene.name}': no feasible goal of {', '.join(classes)}")
        for i, call in enumerate(queries):
            request = PlanningRequest(call.base_T_goal, call.q_start)
            pipeline.chain = alone[FIRST]
            t0 = time.perf_counter()
            first = pipeline.plan(request, np.random.default_rng([seed, i]))
            direct_s = time.perf_counter() - t0
            if progress is not None:
                progress()
            if first.error_code == errors.GOAL_IN_COLLISION:
                continue  # a tight goal: no later stage runs for it
            calls += 1
            if first.success:
                direct += 1
                continue
            runs: dict[str, tuple[bool, float]] = {}
            for key in later:
                pipeline.chain = alone[key]
                t0 = time.perf_counter()
                response = pipeline.plan(request, np.random.default_rng([seed, i]))
                runs[key] = (bool(response.success), time.perf_counter() - t0)
            missed.append(Miss(direct_s, runs))
    finally:
        pipeline.chain = full
    return StageEvidence(
        file_sha256(path), scene.content_hash, calls, direct, tuple(missed), tuple(measured), seed
    )


def table(evidence: StageEvidence, keys: Sequence[str]) -> str:
    """The Markdown table of ``evidence`` in the order a request runs the stages."""
    _, skipped = evidence.order(keys, fallback=True)
    without, _ = evidence.order(keys, fallback=False)
    lines = [
        f"{evidence.calls} calls ({', '.join(evidence.classes)}; seed {evidence.seed}): the "
        f"direct rollouts answered {evidence.direct}, missed {evidence.misses}.",
    ]
    if evidence.misses < MIN_MISSES:
        lines.append(f"Fewer than {MIN_MISSES} misses: the chain's order stays.")
    else:
        order, _ = evidence.order(keys, fallback=True)
        stop = evidence.stop_after(order)
        latest = evidence.answered_by(order)
        lines.append(
            "With the fallback on, the learned stages stop "
            + (
                "at the learned budget (no later stage answered a miss)."
                if stop is None
                else f"after {1e3 * stop:.0f} ms (the latest answer came at "
                f"{1e3 * latest:.0f} ms)."  # type: ignore[operator]
            )
        )
    lines += [
        "",
        "| # | Stage | Answers / tries | ms per try | Expected ms to an answer | Fallback on |",
        "|---|---|---|---|---|---|",
    ]
    records = evidence.stages
    for rank, key in enumerate([k for k in without if k not in (FIRST, LAST)], 1):
        rec = records.get(key)
        if rec is None:
            lines.append(f"| {rank} | {key} | – | – | – | runs |")
            continue
        per_try = 1e3 * rec.seconds / max(rec.tries, 1)
        note = "skipped" if key in skipped else "runs"
        lines.append(
            f"| {rank} | {key} | {rec.answers} / {rec.tries} | {per_try:.1f} | "
            f"{1e3 * rec.expected_cost:.1f} | {note} |"
        )
    return "\n".join(lines)


def measure_and_store(
    scene: Scene,
    policies: Path,
    n: int = MEASURE_CALLS,
    seed: int = 0,
    classes: Sequence[str] = MEASURE_CLASSES,
    progress: Callable[[], None] | None = None,
) -> tuple[StageEvidence, Path, str]:
    """Measure the scene's policy in ``policies`` and write its ``stages.json``; returns
    the evidence, the file and its table."""
    pipeline = learned_pipeline(scene, policies, PipelineConfig(fallback=False))
    pipeline.warm_up()
    evidence = measure_stages(pipeline, n, seed, classes, progress)
    policy = pipeline.policies[str(pipeline.default_policy)]
    target = write_evidence(evidence_path(policy.path), evidence)  # type: ignore[arg-type]
    return evidence, target, table(evidence, pipeline.chain.keys)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner stages``."""
    parser = sub.add_parser(
        "stages", help="stage evidence: which later stage answers a policy's misses"
    )
    inner = parser.add_subparsers(dest="stages_command", required=True)
    measure = inner.add_parser(
        "measure",
        help="measure the scene's policy through the service pipeline and write "
        "POLICIES/<policy>/stages.json",
    )
    measure.add_argument("--scene", required=True, help="scene name or YAML file")
    measure.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    measure.add_argument("--n", type=int, default=MEASURE_CALLS, help="calls per class")
    measure.add_argument("--seed", type=int, default=0)
    measure.add_argument(
        "--classes",
        default=",".join(MEASURE_CLASSES),
        help=f"comma-separated call classes (of {', '.join(CLASSES)})",
    )
    measure.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """``urplanner stages measure``."""
    from tqdm import tqdm

    from urplanner_core.robot.model import models_dir
    from urplanner_core.scene.scene import load_scene

    classes = tuple(c for c in args.classes.split(",") if c)
    unknown = sorted(set(classes) - set(CLASSES))
    if unknown or not classes:
        raise UserError(f"--classes: unknown {unknown} (of {', '.join(CLASSES)})")
    if args.n < 1:
        raise UserError("--n must be >= 1")
    scene = load_scene(args.scene)
    policies = args.policies or models_dir() / "policies"
    with tqdm(total=args.n * len(classes), desc="calls", unit="call") as bar:
        evidence, target, text = measure_and_store(
            scene, policies, args.n, args.seed, classes, bar.update
        )
    print(text)
    print(f"wrote {target}")
    return 0
