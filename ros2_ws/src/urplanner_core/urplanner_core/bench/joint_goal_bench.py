"""``urplanner bench joint-goals``: MotionBenchMaker's joint-space goals through the service
pipeline vs IK-free RRTConnect.

For the first ``--problems`` problems of each MotionBenchMaker dataset folder
(``sceneNNNN.yaml`` + ``requestNNNN.yaml``, see the data's README), each problem's scene is
imported as ``urplanner scene import-moveit --pregrasp auto`` imports it, named
``{dataset without _panda}_{NNNN}`` (``bookshelf_small_0001``: the name and content of the
shipped scene, so its shipped policy is found by its scene hash), and its request's
joint-space goal goes to

- (a) the service pipeline (:class:`~urplanner_core.planning.pipeline.PlanningPipeline`)
  with the policy library ``--policies``: the learned stages toward the goal's TCP pose, the
  joint servo onto the goal configuration, the direct joint line, and RRTConnect to the goal
  configuration as the fallback (a problem without a policy of its own gets the joint line
  and the fallback only);
- (b) the pipeline without policies or optional stages: IK-free OMPL RRTConnect straight to
  the goal configuration, through the same timing and exact check.

Both answer the same query (scene, start, goal configuration, seed). The table gives per
dataset the success, p50 / p90 planning time, mean TCP path length, the learned share (the
queries (a) answered without the fallback) and what answered them.

MotionBenchMaker's goals are *grasps*: the hand around the can, a few millimetres from it,
which no configuration of the parameterized space (every link a capsule of radius a_r,
plus the safety offset a_o) reaches. ``--goal pregrasp`` (the default) therefore plans to
the grasp's *pre-grasp configuration*: the goal configuration moved continuously (damped
least squares, 5 mm steps, the same arm branch) until its TCP has backed off along its own
tool axis by the import's pre-grasp distance: the configuration whose TCP pose is the
imported scene's target-region centre. ``--goal grasp`` asks for the request's goal itself,
which the service refuses as GOAL_IN_COLLISION: each such problem is reported as skipped.

The safety offset a_o and the target region: the import is tried at each of
``--safety-offsets`` in turn (largest first), as ``import-moveit`` suggests a smaller
``--safety-offset`` when the target region needs one (table_pick's grasps hold the tool
0.104 m above the table, inside the default margin), first with the import's default
10 × 10 cm target region (the shipped scenes' import, so their policies apply), then with
a point region (the goal's pre-grasp pose alone: the bench asks for one goal, and the
import refuses a scene whose whole region the service would not accept). The first try at
which the scene imports and the service accepts the start and the goal configuration is
used. A problem refused at every try is counted and listed as skipped, with the tries and
the last one's reason; it is not dropped.

Times are in-process wall times of ``PlanningPipeline.plan`` after a warm-up (no ROS).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy, load_policy_library
from urplanner_core.bench.env_bench import write_section
from urplanner_core.errors import UserError
from urplanner_core.execution.heap import frozen_heap
from urplanner_core.planning.ik import geometric_jacobian, pose_residual
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.planning.request import PlanningResponse, Rejected, resolve
from urplanner_core.planning.stages.servo import JOINT_LINE_NAME
from urplanner_core.robot.model import RobotModel, load_robot, models_dir
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.moveit import PREGRASP_STEP, import_moveit, read_request_joints
from urplanner_core.scene.scene import Scene, SceneError
from urplanner_core.verify import new_exact_clearance

DATASETS = ("bookshelf_small_panda", "table_pick_panda")
#: The safety offsets a_o (m) the import tries, in order.
SAFETY_OFFSETS = (0.05, 0.04, 0.03, 0.02, 0.01, 0.0)
#: The target-region sizes (m) the import tries, in order: its default (the shipped scenes'
#: import), then a point (the goal's pre-grasp pose alone).
REGION_SIZES = ((0.1, 0.1, 0.0), (0.0, 0.0, 0.0))
GOALS = ("pregrasp", "grasp")
#: What answered a query of the service (``answered_by``).
ANSWERS = ("policy", "joint line", "fallback")


def default_data() -> Path:
    """The MotionBenchMaker folder beside the repository (``../shared/data/motionbenchmaker``)."""
    return models_dir().resolve().parent.parent / "shared" / "data" / "motionbenchmaker"


def scene_name(dataset: str, index: int) -> str:
    """The imported scene's name: ``bookshelf_small_panda``, 1 → ``bookshelf_small_0001``."""
    return f"{dataset.removesuffix('_panda')}_{index:04d}"


def problem_files(data: Path, dataset: str, count: int, first: int = 1) -> list[int]:
    """The indices of ``count`` problems of ``dataset`` from ``first`` on (both files there);
    :class:`UserError` when the folder or a file is missing."""
    folder = data / dataset
    if not folder.is_dir():
        raise UserError(f"bench joint-goals: dataset folder {folder} not found (--data)")
    indices = list(range(first, first + count))
    missing = [
        name
        for i in indices
        for name in (f"scene{i:04d}.yaml", f"request{i:04d}.yaml")
        if not (folder / name).is_file()
    ]
    if missing:
        raise UserError(f"bench joint-goals: {folder} has no {', '.join(missing[:4])}")
    return indices


def backed_off_configuration(
    robot: RobotModel, q_goal: np.ndarray, distance: float, step: float = PREGRASP_STEP
) -> np.ndarray | None:
    """``q_goal`` moved until its TCP has backed off ``distance`` (m) along its own tool (z)
    axis, orientation kept: damped-least-squares steps toward targets ``step`` apart, so the
    configuration moves continuously and stays on ``q_goal``'s arm branch (a joint at its
    limit that a step would push out is held there and the others do the work). ``None``
    when it does not converge to 1 µm / 10 µrad within the joint limits."""
    tcp_idx = robot.chain.frame_index(robot.tcp_frame)
    goal = robot.tcp_pose(np.asarray(q_goal, dtype=float))
    q = robot.clip(np.asarray(q_goal, dtype=float))
    stations = np.linspace(0.0, distance, max(1, math.ceil(distance / step)) + 1)[1:]
    target = goal
    for k, back in enumerate(stations):
        target = goal.copy()
        target[:3, 3] -= back * goal[:3, 2]
        for _ in range(200 if k == len(stations) - 1 else 20):
            e_pos, e_rot, poses = pose_residual(robot, q[None], target, tcp_idx)
            if np.linalg.norm(e_pos[0]) < 1e-7 and np.linalg.norm(e_rot[0]) < 1e-6:
                break
            jac = geometric_jacobian(robot, poses)[0]
            q = np.clip(
                q + _held_step(jac, np.concatenate([e_pos[0], e_rot[0]]), q, robot),
                robot.lower,
                robot.upper,
            )
    e_pos, e_rot, _ = pose_residual(robot, q[None], target, tcp_idx)
    if np.linalg.norm(e_pos[0]) > 1e-6 or np.linalg.norm(e_rot[0]) > 1e-5:
        return None
    return q


def _held_step(jac: np.ndarray, err: np.ndarray, q: np.ndarray, robot: RobotModel) -> np.ndarray:
    """The damped-least-squares step on ``err`` with the joints at a limit that it would push
    out held (taken out of the Jacobian, the step solved again), at most 0.1 rad a joint."""
    free = np.ones(len(q), dtype=bool)
    eye = np.eye(6) * 1e-4
    dq = np.zeros(len(q))
    for _ in range(len(q)):
        j_free = jac * free[None, :]
        dq = j_free.T @ np.linalg.solve(j_free @ j_free.T + eye, err)
        out = ((q <= robot.lower + 1e-12) & (dq < 0)) | ((q >= robot.upper - 1e-12) & (dq > 0))
        if not (out & free).any():
            break
        free &= ~out
    return dq / max(1.0, float(np.abs(dq).max()) / 0.1)


@dataclass(frozen=True)
class Problem:
    """One MotionBenchMaker problem as the bench plans it.

    Attributes:
        dataset, index: which problem (``request{index:04d}.yaml`` of ``dataset``).
        scene: the imported scene (``None`` when skipped).
        q_goal: ``(dof,)`` the goal configuration asked for (``None`` when skipped).
        safety_offset: a_o of the import (m; NaN when skipped).
        pregrasp: the import's pre-grasp distance (m; NaN when skipped).
        region: the imported target region's size (m; ``()`` when skipped).
        skipped: why the problem is not planned (``""``: it is).
    """

    dataset: str
    index: int
    scene: Scene | None = None
    q_goal: np.ndarray | None = None
    safety_offset: float = math.nan
    pregrasp: float = math.nan
    region: tuple[float, ...] = ()
    skipped: str = ""


def load_problem(
    data: Path,
    dataset: str,
    index: int,
    goal: str = "pregrasp",
    offsets: Sequence[float] = SAFETY_OFFSETS,
    config: PipelineConfig | None = None,
) -> Problem:
    """Import problem ``index`` of ``dataset`` and pick its goal configuration (module
    docstring): the first of :data:`REGION_SIZES` and, for each, of ``offsets`` at which
    the scene imports and the service (``config``'s validation) accepts the start and the
    goal; else the problem, skipped."""
    if goal not in GOALS:
        raise ValueError(f"goal must be one of {GOALS}, got {goal!r}")
    config = config or PipelineConfig()
    folder = data / dataset
    scene_path, request_path = (
        folder / f"scene{index:04d}.yaml",
        folder / f"request{index:04d}.yaml",
    )
    robot = load_robot("panda")
    try:
        _, q_request = read_request_joints(request_path, robot.joint_names)
    except SceneError as exc:
        return Problem(dataset, index, skipped=f"request: {exc}")
    refusals: list[tuple[tuple[float, ...], float, str]] = []
    for region, offset in ((r, o) for r in REGION_SIZES for o in offsets):
        try:
            imported = import_moveit(
                scene_path,
                request_path,
                safety_offset=offset,
                region_size=region,
                pregrasp="auto",
                name=scene_name(dataset, index),
            )
        except SceneError as exc:
            refusals.append((region, offset, f"import refused: {_after_path(str(exc))}"))
            continue
        scene = imported.scene
        q_goal: np.ndarray | None = q_request
        if goal == "pregrasp":
            q_goal = backed_off_configuration(scene.robot, q_request, imported.pregrasp)
            if q_goal is None:
                refusals.append(
                    (
                        region,
                        offset,
                        f"the goal configuration does not back off {imported.pregrasp:.3f} m "
                        "along its tool axis within the joint limits",
                    )
                )
                continue
        request = PlanningRequest(None, scene.start_configuration, q_goal=q_goal)
        try:
            resolve(request, config, scene, GoalCheck(scene), new_exact_clearance(scene))
        except Rejected as exc:
            refusals.append((region, offset, str(exc)))
            continue
        return Problem(dataset, index, scene, q_goal, offset, imported.pregrasp, region)
    return Problem(dataset, index, skipped=_skip_reason(refusals, offsets))


def region_text(size: Sequence[float]) -> str:
    """A target region's size for the table: ``point`` or ``0.1 × 0.1 × 0 m``."""
    if not any(size):
        return "point region"
    return " × ".join(f"{v:g}" for v in size) + " m region"


def _skip_reason(
    refusals: Sequence[tuple[tuple[float, ...], float, str]], offsets: Sequence[float]
) -> str:
    """Why a problem is skipped: what was tried, and the last try's reason."""
    if not refusals:
        return "no safety offset to try"
    region, offset, why = refusals[-1]
    last = f"a_o = {offset:g} m, {region_text(region)}"
    if len(refusals) == 1:
        return f"{last}: {why}"
    regions = " and the ".join(dict.fromkeys(region_text(r) for r, _, _ in refusals))
    tried = ", ".join(f"{o:g}" for o in offsets)
    return f"refused at a_o = {tried} m with the {regions}; at {last}: {why}"


def _after_path(message: str) -> str:
    """A scene error without its leading file path (the row names the problem)."""
    head, sep, rest = message.partition(".yaml: ")
    return rest if sep and "/" in head else message


@dataclass
class Outcome:
    """One answer of a query, reduced to what the table reports."""

    success: bool
    error_code: int
    time_s: float
    tcp_length: float
    answered_by: str
    joint_gap: float
    min_clearance: float
    last_attempt: str

    @classmethod
    def of(cls, response: PlanningResponse, q_goal: np.ndarray) -> Outcome:
        """The outcome of ``response`` to a request for ``q_goal``."""
        answered, gap = "", math.nan
        if response.success and response.trajectory is not None:
            gap = float(np.abs(response.trajectory.positions[-1] - q_goal).max())
            if response.used_fallback:
                answered = "fallback"
            elif response.policy_used == JOINT_LINE_NAME:
                answered = "joint line"
            else:
                answered = "policy"
        return cls(
            response.success,
            response.error_code,
            response.planning_time,
            response.path_length,
            answered,
            gap,
            response.min_clearance,
            response.attempts[-1] if response.attempts else response.message,
        )


@dataclass
class Query:
    """One problem's query and both answers (``None`` when the problem was skipped)."""

    dataset: str
    index: int
    scene: str
    safety_offset: float
    pregrasp: float
    policy: str
    region: str = ""
    skipped: str = ""
    service: Outcome | None = None
    rrtconnect: Outcome | None = None


def run_query(
    problem: Problem,
    policies: Mapping[str, Policy],
    config: PipelineConfig,
    seed: int,
) -> Query:
    """Answer ``problem``'s joint goal through the service pipeline and through RRTConnect
    alone (module docstring), the same seed for both."""
    name = scene_name(problem.dataset, problem.index)
    if problem.scene is None or problem.q_goal is None:
        return Query(
            problem.dataset, problem.index, name, math.nan, math.nan, "", skipped=problem.skipped
        )
    scene, q_goal = problem.scene, problem.q_goal
    service = PlanningPipeline(scene, policies, config)
    classical = PlanningPipeline(scene, None, dataclasses.replace(config, stages=()))
    service.warm_up()
    classical.warm_up()
    request = PlanningRequest(None, scene.start_configuration, q_goal=q_goal)
    answers = {}
    for label, pipeline in (("service", service), ("rrtconnect", classical)):
        response = pipeline.plan(request, np.random.default_rng([seed, problem.index]))
        answers[label] = Outcome.of(response, q_goal)
    return Query(
        problem.dataset,
        problem.index,
        name,
        problem.safety_offset,
        problem.pregrasp,
        service.default_policy or "",
        region_text(problem.region),
        service=answers["service"],
        rrtconnect=answers["rrtconnect"],
    )


def _stats(outcomes: Sequence[Outcome]) -> dict[str, float]:
    """Success share, p50 / p90 time (ms) over every query, mean TCP length of successes."""
    if not outcomes:
        return {"success": math.nan, "p50_ms": math.nan, "p90_ms": math.nan, "tcp": math.nan}
    times = np.array([o.time_s for o in outcomes])
    lengths = [o.tcp_length for o in outcomes if o.success]
    return {
        "success": float(np.mean([o.success for o in outcomes])),
        "p50_ms": 1e3 * float(np.percentile(times, 50)),
        "p90_ms": 1e3 * float(np.percentile(times, 90)),
        "tcp": float(np.mean(lengths)) if lengths else math.nan,
    }


def summarize(queries: Sequence[Query]) -> list[dict[str, object]]:
    """One row per dataset (in the order first seen): the counts and statistics of the
    table."""
    rows = []
    for dataset in dict.fromkeys(q.dataset for q in queries):
        mine = [q for q in queries if q.dataset == dataset]
        planned = [q for q in mine if not q.skipped]
        service = [q.service for q in planned if q.service is not None]
        rrt = [q.rrtconnect for q in planned if q.rrtconnect is not None]
        both = [
            q
            for q in planned
            if q.service is not None
            and q.rrtconnect is not None
            and q.service.success
            and q.rrtconnect.success
        ]
        answered = {a: sum(o.answered_by == a for o in service) for a in ANSWERS}
        rows.append(
            {
                "dataset": dataset,
                "problems": len(mine),
                "skipped": len(mine) - len(planned),
                "queries": len(planned),
                "with_policy": sum(bool(q.policy) for q in planned),
                "service": _stats(service),
                "rrtconnect": _stats(rrt),
                "learned_share": (
                    (answered["policy"] + answered["joint line"]) / len(service)
                    if service
                    else math.nan
                ),
                "answered_by": answered,
                "both": len(both),
                "tcp_both_service": _mean([q.service.tcp_length for q in both if q.service]),
                "tcp_both_rrtconnect": _mean(
                    [q.rrtconnect.tcp_length for q in both if q.rrtconnect]
                ),
                "max_joint_gap": max(
                    (o.joint_gap for o in [*service, *rrt] if o.success), default=math.nan
                ),
            }
        )
    return rows


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _pct(share: float) -> str:
    return "-" if math.isnan(share) else f"{100 * share:.0f}%"


def _num(value: float, spec: str) -> str:
    return "-" if math.isnan(value) else format(value, spec)


def table(rows: Sequence[dict[str, object]], queries: Sequence[Query], goal: str) -> str:
    """The Markdown table with its legend, the per-problem lines and the skipped problems."""
    what = (
        "the pre-grasp configuration of the request's joint goal (its TCP backed off along "
        "the tool axis by the import's pre-grasp distance)"
        if goal == "pregrasp"
        else "the request's joint goal itself"
    )
    lines = [
        f"MotionBenchMaker joint-space goals: {what}, from the request's start. Service: the "
        "planning pipeline with the shipped policy library (learned stages toward the "
        "goal's TCP pose + joint servo onto the goal configuration, the direct joint line, "
        "RRTConnect to the goal configuration as the fallback), timing and exact check. "
        "RRTConnect: IK-free OMPL RRTConnect to the same goal configuration through the same "
        "timing and exact check. Learned share: queries the service answered without the "
        "fallback (by a policy's rollout + joint servo, or the direct joint line). Times: "
        "in-process, every query; TCP: mean of the successes; 'both': the queries both "
        "answered.",
        "",
        "| Dataset | Problems | Skipped | Queries (with a policy) | Service success "
        "| Service p50 / p90 (ms) | Service TCP (m) | Learned share "
        "| Answered by policy / joint line / fallback | RRTConnect success "
        "| RRTConnect p50 / p90 (ms) | RRTConnect TCP (m) "
        "| TCP both: service / RRTConnect (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s, c, by = r["service"], r["rrtconnect"], r["answered_by"]
        lines.append(
            f"| {r['dataset']} | {r['problems']} | {r['skipped']} "
            f"| {r['queries']} ({r['with_policy']}) | {_pct(s['success'])} "
            f"| {_num(s['p50_ms'], '.0f')} / {_num(s['p90_ms'], '.0f')} "
            f"| {_num(s['tcp'], '.3f')} | {_pct(r['learned_share'])} "
            f"| {by['policy']} / {by['joint line']} / {by['fallback']} "
            f"| {_pct(c['success'])} | {_num(c['p50_ms'], '.0f')} / {_num(c['p90_ms'], '.0f')} "
            f"| {_num(c['tcp'], '.3f')} | {_num(r['tcp_both_service'], '.3f')} / "
            f"{_num(r['tcp_both_rrtconnect'], '.3f')} ({r['both']}) |"
        )
    planned = [q for q in queries if not q.skipped]
    if planned:
        lines += ["", "Per problem (service | RRTConnect):", ""]
        for q in planned:
            lines.append(
                f"- {q.scene} (a_o {q.safety_offset:g} m, {q.region}, pre-grasp "
                f"{q.pregrasp:.3f} m, policy {q.policy or '-'}): "
                f"{_outcome(q.service)} | {_outcome(q.rrtconnect)}"
            )
    skipped = [q for q in queries if q.skipped]
    if skipped:
        lines += ["", "Skipped:", ""]
        lines += [f"- {q.scene}: {_short(q.skipped, 400)}" for q in skipped]
    return "\n".join(lines)


def _outcome(o: Outcome | None) -> str:
    if o is None:
        return "-"
    if not o.success:
        return f"failed (code {o.error_code}, {1e3 * o.time_s:.0f} ms)"
    return f"{o.answered_by or 'answered'}, {1e3 * o.time_s:.0f} ms, TCP {o.tcp_length:.3f} m"


def _short(text: str, limit: int = 240) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def record(queries: Sequence[Query], rows: Sequence[dict[str, object]], argv: str) -> str:
    """The JSON of a run: its command, the per-dataset rows and every query."""
    return json.dumps(
        {
            "command": argv,
            "datasets": list(rows),
            "queries": [dataclasses.asdict(q) for q in queries],
        },
        indent=2,
        default=float,
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``urplanner bench joint-goals``."""
    parser = sub.add_parser(
        "joint-goals",
        help="MotionBenchMaker joint-space goals: service pipeline vs IK-free RRTConnect",
    )
    parser.add_argument(
        "--data",
        type=Path,
        default=None,
        help="MotionBenchMaker folder (default: "
        "../shared/data/motionbenchmaker beside the repository)",
    )
    parser.add_argument(
        "--datasets", default=",".join(DATASETS), help="comma-separated dataset folders"
    )
    parser.add_argument("--problems", type=int, default=10, help="problems per dataset")
    parser.add_argument("--first", type=int, default=1, help="index of the first problem")
    parser.add_argument(
        "--goal",
        choices=GOALS,
        default="pregrasp",
        help="plan to the grasp's pre-grasp configuration (default) or the grasp itself",
    )
    parser.add_argument(
        "--safety-offsets",
        default=",".join(f"{o:g}" for o in SAFETY_OFFSETS),
        help="a_o values (m) the import tries, in order",
    )
    parser.add_argument(
        "--policies", type=Path, default=None, help="policy library (default models/policies)"
    )
    parser.add_argument("--timeout", type=float, default=5.0, help="per request (s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="Markdown file to write the table into")
    parser.add_argument("--json", type=Path, help="JSON file for every query's record")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Import and answer every problem, print the table, write ``--out`` / ``--json``."""
    if args.problems < 1 or args.first < 1:
        raise UserError("bench joint-goals: --problems and --first must be >= 1")
    if not args.timeout > 0:
        raise UserError("bench joint-goals: --timeout must be > 0 s")
    try:
        offsets = [float(v) for v in args.safety_offsets.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"--safety-offsets: not numbers: {args.safety_offsets!r}") from None
    if not offsets or min(offsets) < 0:
        raise UserError("--safety-offsets: one value >= 0 at least")
    data = args.data or default_data()
    datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
    indices = {d: problem_files(data, d, args.problems, args.first) for d in datasets}
    policies, unreadable = load_policy_library(args.policies or models_dir() / "policies")
    for name, why in unreadable.items():
        print(f"policy {name} skipped: {why}", file=sys.stderr)
    config = PipelineConfig(timeout=args.timeout)
    queries = []
    for dataset in datasets:
        for index in indices[dataset]:
            problem = load_problem(data, dataset, index, args.goal, offsets, config)
            # As the planner service runs: the heap frozen out of full collections.
            with frozen_heap():
                query = run_query(problem, policies, config, args.seed)
            queries.append(query)
            print(
                f"{query.scene}: {_outcome(query.service) if not query.skipped else 'skipped'}",
                flush=True,
            )
    rows = summarize(queries)
    body = table(rows, queries, args.goal)
    print(body)
    command = (
        f"urplanner bench joint-goals --datasets {','.join(datasets)} --problems "
        f"{args.problems} --first {args.first} --goal {args.goal} --safety-offsets "
        f"{','.join(f'{o:g}' for o in offsets)} --timeout {args.timeout:g} --seed {args.seed}"
        + (f" --data {args.data}" if args.data else "")
        + (f" --policies {args.policies}" if args.policies else "")
    )
    if args.out:
        write_section(args.out, "joint-goals", command, body)
        print(f"wrote {args.out}")
    if args.json:
        args.json.write_text(record(queries, rows, command) + "\n")
        print(f"wrote {args.json}")
    return 0
