"""One definition of success: what the planner service accepts.

A learned answer counts only after the full pipeline of the service
(:class:`~urplanner_core.planning.pipeline.PlanningPipeline` with the fallback off):
rollouts, terminal stage to the request's tolerance, shortcut, time parameterization within
the limits and the exact check of the timed samples. Training validation (what picks
``policy_best.pt``), ``urplanner eval``, ``urplanner bench pipeline`` and the
shipped-policy tests all measure it here. The rollout alone (the policy within the scene's
training tolerance, as the paper's tables count) is reported beside it, labelled as such.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from urplanner_core.agents.policy import Policy
from urplanner_core.evaluation.harness import Goal
from urplanner_core.evaluation.workcell import rollout_answered
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.planning.pipeline import PipelineConfig, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.scene.scene import Scene

#: Why the pipeline rejected a goal, classified from the first rollout's attempt line.
REASONS = (
    ("not reached", r"not reached|capture radius"),
    (
        "refused",
        r"goal position lies|goal pose puts|beyond the arm's reach|below the smallest"
        r"|^start state",
    ),
    ("overlap", r"overlapped"),
    ("terminal stage", r"terminal stage"),
    ("final pose", r"final pose off"),
    ("timing", r"time parameterization"),
    ("exact check", r"exact check"),
    ("timed out", r"timeout|within .* s:"),
)


def failure_reason(message: str) -> str:
    """The :data:`REASONS` class of a failed attempt or response message ("other" if none)."""
    for name, pattern in REASONS:
        if re.search(pattern, message):
            return name
    return "other"


@dataclass(frozen=True)
class PipelineEvaluation:
    """A policy on a goal list, rollout and pipeline side by side.

    Attributes:
        goals: number of goals.
        rollout_success: share the rollout alone reaches within the scene's tolerance,
            collision-free in the parameterized space (not what the service returns).
        pipeline_success: share the service pipeline answers with a learned, verified,
            timed trajectory within the request tolerance (the success).
        reasons: why the pipeline failed the rest, by :data:`REASONS` class.
        position_errors, orientation_errors: ``(n_ok,)`` measured final errors (m, rad).
        planning_times: ``(goals,)`` in-process wall time of each request (s).
        tcp_lengths: ``(n_ok,)`` TCP length of the returned trajectories (m).
        unshortened_lengths: ``(n_ok,)`` TCP length before the shortcut (m).
        min_clearances: ``(n_ok,)`` exact minimum distance along each trajectory (m).
        successes: ``(goals,)`` pipeline success per goal.
        direct: ``(goals,)`` answered by the policy's own rollout, μ(s) or APE2 selection
            plus the terminal stage, no later stage (:func:`rollout_answered`).
        codes: ``(goals,)`` the response's MoveIt error code per goal.
    """

    goals: int
    rollout_success: float
    pipeline_success: float
    reasons: dict[str, int]
    position_errors: np.ndarray
    orientation_errors: np.ndarray
    planning_times: np.ndarray
    tcp_lengths: np.ndarray
    unshortened_lengths: np.ndarray
    min_clearances: np.ndarray
    successes: np.ndarray
    direct: np.ndarray
    codes: np.ndarray

    @property
    def direct_share(self) -> float:
        """Share of the goals the direct rollouts answered (no later stage)."""
        return float(np.mean(self.direct))

    def reasons_text(self) -> str:
        """``"3 not reached, 1 timing"`` (or ``"-"``)."""
        items = sorted(self.reasons.items(), key=lambda kv: -kv[1])
        return ", ".join(f"{n} {k}" for k, n in items) or "-"


def evaluate_pipeline(
    scene: Scene,
    policy: Policy,
    goals: Sequence[Goal],
    *,
    q_start: np.ndarray | None = None,
    config: PipelineConfig | None = None,
    position_tolerance: float = 0.0,
    orientation_tolerance: float = 0.0,
    rollout_select: str = "actor",
    seed: int = 0,
) -> PipelineEvaluation:
    """Run every goal through the rollout alone and through the service pipeline.

    Args:
        scene: the workcell.
        policy: the policy (checked against the scene).
        goals: the goals.
        q_start: start configuration (``None`` = the scene's).
        config: pipeline settings (the fallback is switched off in any case).
        position_tolerance, orientation_tolerance: the request's (0 = the pipeline's
            default, 1 mm / 0.01 rad).
        rollout_select: the rollout the "rollout" column measures (``actor`` = μ(s), what
            the pipeline tries first, or ``ape2``).
        seed: request ``g`` uses ``default_rng([seed, g])`` for both.

    The rollout column runs first; then the pipeline, warmed up, answers the requests back
    to back, as the service's worker does. (Interleaved with the rollout column's 200-step
    APE2 rollouts, which take the caches, a request took ~0.5-1.3 ms longer: Scenario 1's
    p50 5.5-5.8 ms against 4.4-5.1 ms in alternated rounds of the same goals.)
    """
    if not goals:
        raise ValueError("evaluate_pipeline needs at least one goal")
    policy.check_scene(scene)
    pipeline = learned_pipeline(scene, {policy.name: policy}, config)
    rollout = LearnedPlanner(policy, rollout_select)
    start = scene.start_configuration if q_start is None else np.asarray(q_start, float)
    reached, ok, direct, codes = [], [], [], []
    reasons: Counter[str] = Counter()
    pos, rot, times, tcp, unshort, clear = [], [], [], [], [], []
    for g, goal in enumerate(goals):
        plain = rollout.plan(scene, goal.in_base(scene), start, np.random.default_rng([seed, g]))
        reached.append(plain.success)
    pipeline.warm_up()
    for g, goal in enumerate(goals):
        response = pipeline.plan(
            PlanningRequest(
                goal.in_base(scene),
                start,
                policy=policy.name,
                position_tolerance=position_tolerance,
                orientation_tolerance=orientation_tolerance,
            ),
            np.random.default_rng([seed, g]),
        )
        times.append(response.planning_time)
        ok.append(response.success)
        direct.append(rollout_answered(response))
        codes.append(response.error_code)
        if response.success:
            pos.append(response.position_error)
            rot.append(response.orientation_error)
            tcp.append(response.path_length)
            unshort.append(response.unshortened_length)
            clear.append(response.min_clearance)
        else:
            tried = [a for a in response.attempts if not a.startswith("escape: ")]
            first = tried[0].split(": ", 1)[-1] if tried else ""
            reasons[failure_reason(first or response.message)] += 1
    return PipelineEvaluation(
        goals=len(goals),
        rollout_success=float(np.mean(reached)),
        pipeline_success=float(np.mean(ok)),
        reasons=dict(reasons),
        position_errors=np.array(pos),
        orientation_errors=np.array(rot),
        planning_times=np.array(times),
        tcp_lengths=np.array(tcp),
        unshortened_lengths=np.array(unshort),
        min_clearances=np.array(clear),
        successes=np.array(ok, dtype=bool),
        direct=np.array(direct, dtype=bool),
        codes=np.array(codes, dtype=int),
    )
