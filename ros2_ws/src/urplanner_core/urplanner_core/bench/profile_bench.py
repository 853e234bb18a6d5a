"""``urplanner bench profile``: where one request's time goes, part by part.

The scene's seen goals (as ``bench pipeline`` draws them) go through the service pipeline
(its default policy, fallback off, 1 mm / 0.01 rad) built with a timed copy of its own
chain: every stage's candidates and every finisher are wrapped in a stopwatch, so the parts
are the pipeline's own steps, not a sampling profiler's guess. The rest of a request's wall
time (validation, the goal rules, the stages' bookkeeping, the response) is "validation and
the rest". In-process times; a ROS request adds its round trip (``urplanner bench
service``).
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urplanner_core.bench.env_bench import write_section
from urplanner_core.errors import UserError
from urplanner_core.evaluation.harness import generalization_goals
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning.chain import Chain, default_chain, stage_key
from urplanner_core.planning.finish import Draft, ExactCheck, Finishers
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.planning.stages.base import Candidate, Stage, StageContext
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

#: What each finisher class is called in the table.
PART_NAMES = {
    "TerminalFinisher": "terminal stage",
    "ShortcutFinisher": "shortcut",
    "PoseCheck": "final pose check",
    "Timing": "TOPP-RA timing",
    "TimedExactCheck": "exact check",
}


class Stopwatch:
    """Seconds and calls per part, summed over the requests."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    def add(self, part: str, seconds: float) -> None:
        """Count one call of ``part`` that took ``seconds``."""
        self.seconds[part] += seconds
        self.calls[part] += 1


class TimedStage:
    """A stage whose candidates are timed (the time to produce each, not to finish it)."""

    def __init__(self, stage: Stage, watch: Stopwatch) -> None:
        self.stage, self.watch, self.name = stage, watch, stage.name
        self.key = stage_key(stage)

    def candidates(self, ctx: StageContext) -> Iterator[Candidate]:
        """The stage's candidates, each timed under ``stage <name>``."""
        source = self.stage.candidates(ctx)
        while True:
            t0 = time.perf_counter()
            try:
                candidate = next(source)
            except StopIteration:
                self.watch.add(f"stage {self.name}", time.perf_counter() - t0)
                return
            self.watch.add(f"stage {self.name}", time.perf_counter() - t0)
            yield candidate


class TimedFinisher:
    """A shaping or per-path finisher, timed under its :data:`PART_NAMES` name."""

    def __init__(self, finisher: object, watch: Stopwatch) -> None:
        self.finisher, self.watch = finisher, watch
        kind = type(finisher).__name__
        self.part = PART_NAMES.get(kind, kind)

    def __call__(self, draft: Draft, ctx: StageContext, *path: np.ndarray) -> str | None:
        """The finisher's answer, timed."""
        t0 = time.perf_counter()
        try:
            return self.finisher(draft, ctx, *path)  # type: ignore[operator]
        finally:
            self.watch.add(self.part, time.perf_counter() - t0)


class TimedExactCheck(ExactCheck):
    """The exact check, timed (it stays an :class:`ExactCheck`, as the chain requires)."""

    def __init__(self, watch: Stopwatch) -> None:
        self.watch = watch

    def __call__(self, draft: Draft, ctx: StageContext, q_path: np.ndarray) -> str | None:
        """:meth:`ExactCheck.__call__`, timed."""
        t0 = time.perf_counter()
        try:
            return super().__call__(draft, ctx, q_path)
        finally:
            self.watch.add("exact check", time.perf_counter() - t0)


@dataclass(frozen=True)
class TimedFinishers(Finishers):
    """The response chain with the success response's assembly timed."""

    watch: Stopwatch | None = None

    def _response(self, draft, ctx, q_path):  # noqa: ANN001, ANN202 (Finishers' signature)
        t0 = time.perf_counter()
        try:
            return super()._response(draft, ctx, q_path)
        finally:
            if self.watch is not None:
                self.watch.add("response (TCP path, lengths)", time.perf_counter() - t0)


def timed_chain(chain: Chain, watch: Stopwatch) -> Chain:
    """``chain`` with every stage and finisher timed into ``watch``."""
    stages = tuple(TimedStage(s, watch) for s in chain.stages)
    shaping = tuple(TimedFinisher(f, watch) for f in chain.finishers.shaping)
    per_path = tuple(TimedFinisher(f, watch) for f in chain.finishers.per_path[:-1])
    finishers = TimedFinishers(shaping, (*per_path, TimedExactCheck(watch)), watch)
    return Chain(stages, finishers)


def profile_scene(
    scene_name: str, goals: int, seed: int, policies: Path
) -> tuple[dict[str, float], Stopwatch, np.ndarray, int]:
    """Profile ``goals`` seen goals of ``scene_name``: the parts, the watch, every
    request's wall time (s), and how many were answered."""
    scene = load_scene(scene_name)
    config = PipelineConfig(fallback=False)
    watch = Stopwatch()
    library = learned_pipeline(scene, policies, config)
    if library.default_policy is None:
        raise UserError(f"no policy for scene '{scene.name}' in {policies}")
    library.chain = timed_chain(default_chain(library.config), watch)
    library.warm_up()
    goal_list = generalization_goals(scene, goals, seed, ["seen"])["seen"]
    walls, answered = [], 0
    with frozen_heap():
        for g, goal in enumerate(goal_list):
            request = PlanningRequest(goal.in_base(scene), scene.start_configuration)
            t0 = time.perf_counter()
            response = library.plan(request, np.random.default_rng([seed, g]))
            walls.append(time.perf_counter() - t0)
            answered += int(response.success)
    wall = np.array(walls)
    parts = dict(watch.seconds)
    parts["validation and the rest"] = float(wall.sum()) - sum(parts.values())
    return parts, watch, wall, answered


def table(scene: str, parts: dict[str, float], watch: Stopwatch, wall: np.ndarray,
          answered: int) -> str:
    """The Markdown table of one scene."""
    n = len(wall)
    total = float(wall.sum())
    lines = [
        f"Scene `{scene}`: {n} seen goals, {answered} answered; request wall time p50 "
        f"{1e3 * np.median(wall):.1f} ms, mean {1e3 * total / n:.1f} ms (in process).",
        "",
        "| Part | Calls per request | Mean per request (ms) | Share |",
        "|---|---|---|---|",
    ]
    for part, seconds in sorted(parts.items(), key=lambda kv: -kv[1]):
        calls = watch.calls.get(part, n) / n
        lines.append(
            f"| {part} | {calls:.2f} | {1e3 * seconds / n:.2f} | {100 * seconds / total:.0f}% |"
        )
    return "\n".join(lines)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench profile``."""
    parser = sub.add_parser("profile", help="where a request's time goes, part by part")
    parser.add_argument("--scenes", default="default", help="comma-separated scenes")
    parser.add_argument("--goals", type=int, default=50, help="seen goals per scene")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    parser.add_argument("--out", type=Path, help="Markdown file to write the tables into")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Profile every scene, print the tables, write them into ``--out``."""
    if args.goals < 1:
        raise UserError("--goals must be >= 1")
    policies = args.policies or models_dir() / "policies"
    bodies = []
    for name in [s.strip() for s in args.scenes.split(",") if s.strip()]:
        parts, watch, wall, answered = profile_scene(name, args.goals, args.seed, policies)
        bodies.append(table(name, parts, watch, wall, answered))
        print(bodies[-1] + "\n", flush=True)
    if args.out:
        command = (
            f"urplanner bench profile --scenes {args.scenes} --goals {args.goals} "
            f"--seed {args.seed}" + (f" --policies {args.policies}" if args.policies else "")
            + f" --out {args.out}"
        )
        write_section(args.out, "profile", command, "\n\n".join(bodies))
    return 0
