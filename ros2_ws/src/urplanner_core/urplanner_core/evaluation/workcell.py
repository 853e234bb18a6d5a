"""The calls a workcell's planner service answers, by class, through the service pipeline.

Classes (:data:`CLASSES`), every goal feasible (see :class:`Feasibility`):

- ``seen``: a goal of the target region (its orientation spread included) from the scene's
  start configuration: the paper's case.
- ``sequence``: goals of the region, each planned from where the previous answer ended
  (what a task executive does); the first from the scene's start.
- ``jittered``: goals of the region from the scene's start moved uniformly by up to
  :data:`JITTER` rad per joint (within the limits, collision-free).
- ``unseen5`` / ``unseen10``: goals 0–5 / 5–10 cm outside the region along y, from the start.
- ``rotated``: goals of the region turned about the tool axis by
  ``[½, 1] × max(yaw range, 45°)`` either way, from the start.
- ``moving``: the replanner's call: plan to a goal of the region, take the state halfway
  through that trajectory, move the goal 2–5 cm horizontally (a basket) and plan again from
  there; the second plan is the query.

Every query goes to the learned service pipeline (fallback off) and to the classical
pipeline (no policy: IK + RRTConnect with simplification, the same timing and exact check)
with the same start and goal; chains (``sequence``) continue from the learned answer, or the
classical one where the learned failed (what the service with fallback on would have done).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from urplanner_core.env.space import in_collision
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.planning.pipeline import (
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
    PlanningResponse,
)
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene, rpy_matrix

CLASSES = ("seen", "sequence", "jittered", "unseen5", "unseen10", "rotated", "moving")
#: Half-width (rad per joint) of the ``jittered`` class's start perturbation.
JITTER = 0.25
#: Basket motion of the ``moving`` class: horizontal displacement range (m).
MOVE = (0.02, 0.05)
#: ``unseen`` bands: distance outside the region along y (m).
BANDS = {"unseen5": (0.0, 0.05), "unseen10": (0.05, 0.10)}


class Feasibility:
    """A goal is feasible when the service accepts it (:class:`GoalCheck`) and IK finds a
    configuration within the limits that is collision-free in the parameterized space
    (24 random seeds plus the scene's start, damped least squares)."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.check = GoalCheck(scene)
        self.ik = IKConfig(seeds=24)

    def __call__(self, base_T_goal: np.ndarray, rng: np.random.Generator) -> bool:
        """Whether ``base_T_goal (4, 4)`` (base frame) is feasible."""
        if not self.check.accepts(base_T_goal[None, :3, 3])[0]:
            return False
        result = solve_ik(
            self.scene.robot,
            base_T_goal,
            rng,
            self.scene.start_configuration,
            self.ik,
            lambda q: in_collision(self.scene, q),
        )
        return result.best_free is not None


def _draw(
    scene: Scene,
    label: str,
    rng: np.random.Generator,
    feasible: Feasibility,
    rotate: tuple[float, float] | None = None,
) -> np.ndarray:
    """One feasible goal of a class (``(4, 4)``, base frame)."""
    region = scene.target_region
    for _ in range(200):
        pos, rot = region.sample(rng, 1)
        pos, rot = pos[0], rot[0]
        if label in BANDS:
            lo, hi = BANDS[label]
            side = 1.0 if rng.random() < 0.5 else -1.0
            pos[1] = region.center[1] + side * (0.5 * region.size[1] + rng.uniform(lo, hi))
        if rotate is not None:
            yaw = rng.uniform(*rotate) * (1.0 if rng.random() < 0.5 else -1.0)
            rot = region.rotation @ rpy_matrix(np.array([[0.0, 0.0, yaw]]))[0]
        goal = scene.goal_in_base(pos, rot)
        if feasible(goal, rng):
            return goal
    raise ValueError(f"scene '{scene.name}': no feasible '{label}' goal in 200 draws")


def rotated_band(scene: Scene, top: float | None = None) -> tuple[float, float]:
    """The ``rotated`` class's yaw band (rad): ``[½, 1] × top``, ``top`` by default
    ``max(yaw range, 45°)``."""
    if top is None:
        top = max(float(scene.target_region.orientation_range[2]), np.pi / 4)
    if not 0 < top <= np.pi:
        raise ValueError(f"rotated yaw must be in (0, 180] degrees, got {np.degrees(top):g}")
    return 0.5 * top, top


def jittered_start(scene: Scene, rng: np.random.Generator) -> np.ndarray:
    """The scene's start moved by up to :data:`JITTER` per joint, collision-free."""
    robot = scene.robot
    margin = 0.01
    for _ in range(200):
        q = scene.start_configuration + rng.uniform(-JITTER, JITTER, robot.dof)
        q = np.clip(q, robot.lower + margin, robot.upper - margin)
        if not in_collision(scene, q[None])[0]:
            return q
    raise ValueError(f"scene '{scene.name}': no collision-free jittered start in 200 draws")


def moved_goal(
    scene: Scene, goal: np.ndarray, rng: np.random.Generator, feasible: Feasibility
) -> np.ndarray:
    """``goal`` moved :data:`MOVE` horizontally (world frame) to a feasible pose."""
    for _ in range(200):
        angle = rng.uniform(0, 2 * np.pi)
        step = rng.uniform(*MOVE) * np.array([np.cos(angle), np.sin(angle), 0.0])
        moved = goal.copy()
        moved[:3, 3] += scene.base_T_world[:3, :3] @ step
        if feasible(moved, rng):
            return moved
    raise ValueError(f"scene '{scene.name}': no feasible moved goal in 200 draws")


@dataclass(frozen=True)
class Call:
    """One query and both answers.

    Attributes:
        label: class.
        q_start: ``(dof,)`` start configuration.
        base_T_goal: ``(4, 4)`` goal, base frame.
        learned: the learned service pipeline's answer (fallback off).
        classical: IK + RRTConnect through the same pipeline (``None`` when not run).
    """

    label: str
    q_start: np.ndarray
    base_T_goal: np.ndarray
    learned: PlanningResponse
    classical: PlanningResponse | None


def _end(response: PlanningResponse) -> np.ndarray | None:
    return None if response.trajectory is None else response.trajectory.positions[-1].copy()


def _middle(response: PlanningResponse) -> np.ndarray | None:
    if response.trajectory is None:
        return None
    traj = response.trajectory
    i = int(np.searchsorted(traj.times, 0.5 * traj.duration))
    return traj.positions[min(i, len(traj.times) - 1)].copy()


def run_class(
    scene: Scene,
    label: str,
    n: int,
    learned: PlanningPipeline,
    classical: PlanningPipeline | None,
    seed: int = 0,
    position_tolerance: float = 0.0,
    orientation_tolerance: float = 0.0,
    progress: Callable[[], None] | None = None,
    rotated_yaw: float | None = None,
) -> list[Call]:
    """``n`` calls of class ``label`` (see the module doc), answered by both pipelines.

    ``classical=None`` runs the learned pipeline alone (training validation); chains then
    continue from the scene's start where the learned answer failed. ``rotated_yaw``: the
    top of the ``rotated`` band (rad; default :func:`rotated_band`'s).
    """
    if label not in CLASSES:
        raise ValueError(f"unknown call class '{label}' (one of {', '.join(CLASSES)})")
    rng = np.random.default_rng([seed, CLASSES.index(label)])
    feasible = Feasibility(scene)
    rotate = rotated_band(scene, rotated_yaw) if label == "rotated" else None
    start = scene.start_configuration.copy()
    calls: list[Call] = []

    def ask(
        q0: np.ndarray, goal: np.ndarray, pipeline: PlanningPipeline, g: int
    ) -> PlanningResponse:
        request = PlanningRequest(
            goal,
            q0,
            position_tolerance=position_tolerance,
            orientation_tolerance=orientation_tolerance,
        )
        return pipeline.plan(request, np.random.default_rng([seed, g]))

    for g in range(n):
        goal = _draw(scene, "seen" if label in ("sequence", "jittered", "moving") else label,
                     rng, feasible, rotate)
        q0 = start
        if label == "jittered":
            q0 = jittered_start(scene, rng)
        elif label == "moving":
            # The first leg as the service answers it (learned, else the fallback), then
            # the re-plan from its halfway state toward the moved goal.
            first = ask(start, goal, learned, g)
            if not first.success and classical is not None:
                first = ask(start, goal, classical, g)
            mid = _middle(first)
            q0 = start if mid is None else mid
            goal = moved_goal(scene, goal, rng, feasible)
        answer = ask(q0, goal, learned, g)
        other = ask(q0, goal, classical, g) if classical is not None else None
        calls.append(Call(label, q0, goal, answer, other))
        if label == "sequence":
            nxt = _end(answer)
            if nxt is None and other is not None:
                nxt = _end(other)
            start = nxt if nxt is not None else start
        if progress is not None:
            progress()
    return calls


def classical_pipeline(scene: Scene) -> PlanningPipeline:
    """IK + RRTConnect (simplified) through the service pipeline: the baseline."""
    return PlanningPipeline(scene, None, PipelineConfig(fallback=True))


def rollout_answered(response: PlanningResponse) -> bool:
    """Whether the policy's own rollout answered: μ(s) (``urplanner:<policy>``) or the APE2
    selection (``urplanner:<policy>+ape2``) plus the terminal stage, no later stage (proxy,
    nominal, via, servo, home, retreat: their candidates are labelled
    ``<planner>+<stage>``) and not the fallback. The verified
    candidate is the last of ``attempts``."""
    if not response.success or response.used_fallback or not response.attempts:
        return False
    label = response.attempts[-1].split(": ", 1)[0]
    label = label.removesuffix("+ape2")  # the APE2-selection rollout (LearnedPlanner.name)
    return label.startswith("urplanner:") and "+" not in label


def summarize(calls: list[Call]) -> dict[str, float]:
    """Per-class numbers: learned success (fallback off), the share the policy's own
    rollout answered (:func:`rollout_answered`), fallback share (the learned failed and the
    fallback answered), planning time p50/p95, TCP p50/p90 of both on the queries both
    answered, the per-query TCP ratio p90, largest final errors."""
    ok = np.array([c.learned.success for c in calls])
    times = np.array([c.learned.planning_time for c in calls])
    out: dict[str, float] = {
        "queries": float(len(calls)),
        "learned_success": float(ok.mean()),
        "rollout_share": float(np.mean([rollout_answered(c.learned) for c in calls])),
        "p50_ms": 1e3 * float(np.median(times)),
        "p95_ms": 1e3 * float(np.percentile(times, 95)),
    }
    with_classical = [c for c in calls if c.classical is not None]
    if with_classical:
        rrt_ok = np.array([c.classical.success for c in with_classical])
        learned_ok = np.array([c.learned.success for c in with_classical])
        out["fallback_share"] = float(np.mean(~learned_ok & rrt_ok))
        out["classical_success"] = float(rrt_ok.mean())
        out["classical_p50_ms"] = 1e3 * float(
            np.median([c.classical.planning_time for c in with_classical])
        )
        both = [c for c in with_classical if c.learned.success and c.classical.success]
        out["both"] = float(len(both))
        if both:
            lt = np.array([c.learned.path_length for c in both])
            rt = np.array([c.classical.path_length for c in both])
            out.update(
                tcp_p50=float(np.median(lt)),
                tcp_p90=float(np.percentile(lt, 90)),
                classical_tcp_p50=float(np.median(rt)),
                classical_tcp_p90=float(np.percentile(rt, 90)),
                tcp_ratio_p90=float(np.percentile(lt / np.maximum(rt, 1e-6), 90)),
            )
    good = [c.learned for c in calls if c.learned.success]
    if good:
        out["max_position_error_mm"] = 1e3 * max(r.position_error for r in good)
        out["max_orientation_error_mrad"] = 1e3 * max(r.orientation_error for r in good)
    return out
