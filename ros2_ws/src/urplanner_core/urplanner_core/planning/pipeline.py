"""The planner service's pipeline: validate → candidate stages → finish and verify.

One request goes through these steps, each with the MoveIt error code it can end in:

1. validation of the request (goal pose, scaling, tolerances, timeout, start state) and of
   the goal against the scene (reach, inside an obstacle) — no planning yet
   (:func:`~urplanner_core.planning.request.resolve`);
2. the chain's stages in order (:func:`~urplanner_core.planning.chain.default_chain`, one
   module each in :mod:`urplanner_core.planning.stages`): the policy's direct rollouts, the
   servo from the start, the proxy goal, the upright pose, the legs via the region's centre,
   from home and after backing off, and IK + OMPL RRTConnect last, when every learned
   candidate failed; ``PipelineConfig.stages`` switches the optional ones;
3. each candidate, as its stage yields it, through the response chain
   (:mod:`~urplanner_core.planning.finish`): terminal stage, shortcut, final pose, TOPP-RA
   timing and the exact check (pinocchio + coal, real boxes) of the *timed samples*, the
   unshortened path retried when the shortcut one fails. The first candidate that passes is
   the answer.

A start within the safety margin whose capsules are clear of the obstacles is planned from
the end of its escape line (:mod:`~urplanner_core.scene.escape`), and every candidate gets
that line in front of it before timing and the exact check, so the answer starts where the
robot is.

A joint goal (``PlanningRequest.q_goal``, MoveIt's joint constraints) is validated as a
configuration (limits, collision), planned by the learned stages toward its TCP pose and
finished by the joint servo (:mod:`~urplanner_core.planning.joint_servo`: a checked joint
line onto the goal configuration, from the candidate's end or an earlier waypoint); the
servo stage tries the direct joint line from the start, and the fallback is RRTConnect
straight to the goal configuration, without IK. Its answer ends on ``q_goal``.

The request tolerances are the service's (``PipelineConfig.position_tolerance``, default
1 mm, down to ``min_position_tolerance`` 0.1 mm; the same for orientation, 0.01 rad down to
0.001 rad). The scene's ``tolerances`` are the policy's training target (its reach
radius), not the service's.

The pipeline never returns a trajectory that the exact check finds in contact or that
leaves the joint limits. It is safe to call from several threads at once: rollouts and
timing keep their state per call, the exact checker keeps its work data per thread, and
the OMPL fallback runs under a lock (OMPL seeds one process-wide generator).

The request and response types (:mod:`~urplanner_core.planning.request`) and the settings
(:mod:`~urplanner_core.planning.config`) are importable from here as well.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from urplanner_core.agents.policy import Policy, PolicyError, load_policy_library
from urplanner_core.clearance import ExactClearance
from urplanner_core.demonstrations import DEMOS_FILE, Demonstrations
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.planning import errors, interface
from urplanner_core.planning.cartesian import CartesianRequest, CartesianResponse, plan_cartesian
from urplanner_core.planning.chain import Chain, default_chain
from urplanner_core.planning.config import (
    REQUEST_DEFAULTS,
    STAGES,
    PipelineConfig,
    with_request_defaults,
)
from urplanner_core.planning.evidence import StageEvidence, load_evidence
from urplanner_core.planning.finish import exact_check
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.planning.request import (
    PlanningRequest,
    PlanningResponse,
    Rejected,
    resolve,
)
from urplanner_core.planning.stages.aims import nominal_goal, proxy_goal
from urplanner_core.planning.stages.base import FALLBACK_NAME, Stage, StageContext
from urplanner_core.planning.terminal import terminal_stage
from urplanner_core.planning.timing import TimingError, time_parameterize
from urplanner_core.planning.timing import warm_up as timing_warm_up
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene
from urplanner_core.verify import new_exact_clearance

__all__ = [
    "FALLBACK_NAME",
    "REQUEST_DEFAULTS",
    "STAGES",
    "PipelineConfig",
    "PlanningPipeline",
    "PlanningRequest",
    "PlanningResponse",
    "load_policy_library",
    "with_request_defaults",
]

#: A pair of rollout planners of one policy: μ(s) (``"actor"``) and APE2's (``"ape2"``).
RolloutPlanners = tuple[interface.Planner, interface.Planner]


class PlanningPipeline:
    """Plans verified, timed trajectories in one scene (see the module docstring).

    Args:
        scene: the workcell.
        policies: policies by name, a policy file or library folder, or ``None`` (the
            fallback alone).
        config: settings.
        chain: the stages and finishers (default :func:`default_chain` of ``config``).
        rollout_planners: ``(actor, ape2)`` planners by policy name, replacing those built
            from the policies (a test's fake rollouts; the names must be usable policies).
        clock: the clock of deadlines and budgets (s; default ``time.perf_counter``).
        demos: demonstrations by policy name for the ``demos`` stage, in place of the
            files beside the policies (``POLICIES/<policy>/demos.npz``); training's
            validation passes its expert cache's.
    """

    def __init__(
        self,
        scene: Scene,
        policies: Mapping[str, Policy] | str | Path | None = None,
        config: PipelineConfig | None = None,
        *,
        chain: Chain | None = None,
        rollout_planners: Mapping[str, RolloutPlanners] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        demos: Mapping[str, Demonstrations] | None = None,
    ) -> None:
        self.scene = scene
        self.config = config or PipelineConfig()
        self.chain = chain or default_chain(self.config)
        self.clock = clock
        self.skipped: dict[str, str] = {}
        if policies is None:
            self.policies: dict[str, Policy] = {}
        elif isinstance(policies, str | Path):
            self.policies, self.skipped = load_policy_library(policies)
        else:
            self.policies = dict(policies)
        self.planners: dict[str, RolloutPlanners] = {}
        #: Policies that loaded fine but belong to another robot or scene (a library
        #: folder holds one per workcell): skipped, without being an error.
        self.for_other_scenes: set[str] = set()
        for name, policy in self.policies.items():
            try:
                policy.check_scene(scene)
            except PolicyError as exc:
                self.skipped[name] = str(exc)
                self.for_other_scenes.add(name)
                continue
            stop = {
                "capture_radius": self.config.terminal.capture_radius,
                "stall_progress": self.config.rollout_stall_progress,
            }
            self.planners[name] = (
                LearnedPlanner(policy, select="actor", **stop),
                LearnedPlanner(policy, select="ape2", **stop),
            )
        for name, pair in (rollout_planners or {}).items():
            if name not in self.planners:
                raise ValueError(f"rollout_planners: '{name}' is not a usable policy")
            self.planners[name] = pair
        self.default_policy = self._pick_default()
        #: Stage evidence by policy (:mod:`~urplanner_core.planning.evidence`), and why a
        #: usable policy has none (the chain's order then).
        self.evidence: dict[str, StageEvidence] = {}
        self.evidence_notes: dict[str, str] = {}
        for name in self.planners:
            evidence, note = load_evidence(self.policies[name].path, scene.content_hash)
            if evidence is None:
                self.evidence_notes[name] = note
            else:
                self.evidence[name] = evidence
        #: The fit's demonstrations by policy (``POLICIES/<policy>/demos.npz``, the
        #: ``demos`` stage), and why a usable policy's file did not load.
        self.demos_notes: dict[str, str] = {}
        self.demos: dict[str, Demonstrations] = {
            name: d for name, d in (demos or {}).items() if name in self.planners
        }
        for name in self.planners:
            if name in self.demos:
                continue
            path = self.policies[name].path
            source = None if path is None else path.parent / path.stem / DEMOS_FILE
            if source is None or not source.exists():
                continue
            try:
                self.demos[name] = Demonstrations.load(source, scene)
            except ValueError as exc:
                self.demos_notes[name] = str(exc)
        self._orders: dict[tuple[str, bool], tuple[Chain, tuple[Stage, ...], float | None]] = {}
        # Shared by the request threads: its work data is per thread.
        self.exact: ExactClearance = new_exact_clearance(scene)
        #: The goal acceptance rule the trainer samples its goals through as well.
        self.goal_check = GoalCheck(scene)
        self.segments = SegmentChecker(scene)

    def set_request_defaults(self, **values: float) -> PipelineConfig:
        """Replace some of the :data:`REQUEST_DEFAULTS` (validated as :class:`PipelineConfig`
        does: ``ValueError``, nothing changed); returns the new config.

        Safe while requests run: only the validation reads these fields, from the one
        config it takes at the start of a request, so a request in flight finishes with
        the values it started with and the next one gets the new ones.
        """
        self.config = with_request_defaults(self.config, **values)
        return self.config

    def warm_up(self) -> float:
        """Run every compiled and cached stage once (collision kernel, rollout step, timing,
        exact check), so the first request does not pay for loading them; returns the
        seconds it took. Plans nothing and changes no state."""
        t0 = time.perf_counter()
        robot = self.scene.robot
        q = self.scene.start_configuration
        check = self.config.shortcut_config.check_step
        self.segments.segments_free(q, q[None], check)
        self.segments.greedy_pass(np.stack([q, q]), check, check)  # the compiled shortcut
        self.segments.collides(q[None])  # the evaluation kernel's own entry (joint goals)
        # The request's validation (its compiled pose and goal-rule tests).
        with contextlib.suppress(Rejected):
            resolve(
                PlanningRequest(robot.tcp_pose(q), q),
                self.config, self.scene, self.goal_check, self.exact, self.segments,
            )  # fmt: skip
        # The terminal stage's compiled servo steps, from 0.01 rad off a goal.
        near = robot.clip(q + np.where(q + 0.01 <= robot.upper, 0.01, -0.01))
        terminal_stage(self.scene, near, robot.tcp_pose(q), 1e-3, 1e-2, None, self.segments)
        for pair in self.planners.values():
            for planner in pair:  # μ(s) and APE2: both compiled loops
                planner.plan(self.scene, robot.tcp_pose(q), q, np.random.default_rng(0), 0.5)
            break
        step = np.where(q + 0.01 <= robot.upper, 0.01, -0.01)
        timing_warm_up(robot.dof)
        with contextlib.suppress(TimingError):
            trajectory = time_parameterize(
                robot, np.stack([q, q + step]), 0.25, 0.25, self.config.timing
            )
            exact_check(self.exact, trajectory, self.config.exact_step)
        return time.perf_counter() - t0

    def _pick_default(self) -> str | None:
        """The policy trained for this scene: the one named after it, else ``default``,
        else the first by name."""
        usable = sorted(self.planners)
        for name in (self.scene.name, "default"):
            if name in usable:
                return name
        return usable[0] if usable else None

    def plan(
        self, request: PlanningRequest, rng: np.random.Generator | None = None
    ) -> PlanningResponse:
        """Answer one request (see the module docstring for the stages).

        ``rng`` drives the first rollouts, the later learned stages and the fallback; the
        retries use ``config.seed + i`` so a failing goal is retried the same way every time.
        """
        t0 = self.clock()
        config = self.config
        rng = rng if rng is not None else np.random.default_rng(config.seed)
        try:
            req = resolve(
                request, config, self.scene, self.goal_check, self.exact, self.segments
            )
        except Rejected as exc:
            return self._answer(t0, exc.code, str(exc))
        refusal = self._policy_refusal(request.policy)
        if refusal is not None:
            return self._answer(t0, errors.PLANNING_FAILED, refusal)
        policy = request.policy or self.default_policy
        deadline = t0 + req.timeout
        # The learned stages stop starting rollouts after ``learned_budget`` when the
        # fallback is on, so it keeps the rest of the timeout.
        learned = min(deadline, t0 + config.learned_budget) if config.fallback else deadline
        stages, stop = self._ordered(policy, req.q_goal is not None)
        if stop is not None and config.fallback:
            learned = min(learned, t0 + stop)  # the evidence's stop (planning.evidence)
        ctx = StageContext(
            scene=self.scene,
            config=config,
            request=req,
            clock=self.clock,
            t0=t0,
            deadline=deadline,
            learned_deadline=learned,
            rng=rng,
            segments=self.segments,
            exact=self.exact,
            policy=policy,
            policy_object=None if policy is None else self.policies[policy],
            planners=None if policy is None else self.planners[policy],
            demos=None if policy is None else self.demos.get(policy),
        )
        if req.escape is not None:
            turn = float(np.abs(req.escape[-1] - req.escape[0]).max())
            ctx.attempts.append(
                f"escape: the start is within the safety margin a_r + a_o (exact clearance "
                f"{req.escape_clearance:.4f} m); the answer begins with a {turn:.3f} rad "
                "joint line out of it"
            )
        for stage in stages:
            if req.tight_goal is not None and stage.name != "rollouts":
                break  # a tight goal: the direct rollouts only (request.tight_goal)
            for candidate in stage.candidates(ctx):
                done = self.chain.finishers.finish(candidate, ctx)
                if done is not None:
                    return done
        summary = "; ".join(ctx.attempts)
        if req.tight_goal is not None:
            message = (
                f"{req.tight_goal} (to within IK's tolerances); a pose within the request's "
                f"tolerance may be free, but the policy's direct rollouts reached none: "
                f"{summary}"
            )
            return self._answer(t0, errors.GOAL_IN_COLLISION, message, tuple(ctx.attempts))
        if self.clock() >= deadline:
            message = f"no verified trajectory within {req.timeout:g} s: {summary}"
            return self._answer(t0, errors.TIMED_OUT, message, tuple(ctx.attempts))
        code = (
            errors.NO_IK_SOLUTION
            if ctx.last_status == interface.PlanStatus.NO_IK_SOLUTION
            else errors.PLANNING_FAILED
        )
        message = f"no verified trajectory: {summary}"
        return self._answer(t0, code, message, tuple(ctx.attempts))

    def stages_for(self, policy: str | None, joint_goal: bool = False) -> tuple[Stage, ...]:
        """The chain's stages in the order a request of ``policy`` runs them: its stage
        evidence's order (:meth:`StageEvidence.order`) where it has evidence and
        ``config.stage_order`` is on, else the chain's. A joint goal keeps the chain's
        order (its servo stage, the direct joint line, is measured on no evidence and
        costs about a millisecond)."""
        return self._ordered(policy, joint_goal)[0]

    def _ordered(
        self, policy: str | None, joint_goal: bool
    ) -> tuple[tuple[Stage, ...], float | None]:
        """:meth:`stages_for` and, with the fallback on, when the learned stages stop
        (:meth:`StageEvidence.stop_after`; ``None``: at ``learned_budget``)."""
        chain, config = self.chain, self.config
        evidence = None if policy is None else self.evidence.get(policy)
        if evidence is None or not config.stage_order or joint_goal:
            return chain.stages, None
        key = (policy, config.fallback)
        cached = self._orders.get(key)
        if cached is None or cached[0] is not chain:
            keys, _ = evidence.order(chain.keys, config.fallback)
            stop = evidence.stop_after(keys) if config.fallback else None
            cached = (chain, chain.ordered(keys), stop)
            self._orders[key] = cached
        return cached[1], cached[2]

    def _answer(
        self, t0: float, code: int, message: str, attempts: tuple[str, ...] = ()
    ) -> PlanningResponse:
        """A response without a trajectory."""
        planning_time = self.clock() - t0
        return PlanningResponse(code, message, planning_time=planning_time, attempts=attempts)

    def _policy_refusal(self, name: str) -> str | None:
        """Why the request's policy ``name`` cannot plan here (``None``: it can, or "")."""
        if not name:
            return None
        if name not in self.policies:
            known = ", ".join(sorted(self.planners)) or "none"
            return f"unknown policy '{name}' (policies for this scene: {known})"
        if name not in self.planners:
            return self.skipped[name]
        return None

    def proxy_goal(self, policy: str, base_T_goal: np.ndarray) -> np.ndarray | None:
        """``(4, 4)`` the nearest goal of the space ``policy`` was trained for (base frame;
        see :mod:`~urplanner_core.planning.stages.proxy`), or ``None`` when
        ``base_T_goal`` lies in that space or its proxy is more than ``proxy_max_offset``
        away."""
        offset = self.config.proxy_max_offset
        return proxy_goal(self.scene, self.policies[policy], base_T_goal, offset)

    def nominal_goal(self, policy: str, base_T_goal: np.ndarray) -> np.ndarray | None:
        """``(4, 4)`` the goal's position (clamped like its proxy's) with the region's
        nominal orientation (see :mod:`~urplanner_core.planning.stages.nominal`), or
        ``None`` when there is none."""
        offset = self.config.proxy_max_offset
        return nominal_goal(self.scene, self.policies[policy], base_T_goal, offset)

    def plan_cartesian(self, request: CartesianRequest) -> CartesianResponse:
        """A straight-line tool motion in this pipeline's scene, with its exact checker,
        settings and clock (:func:`~urplanner_core.planning.cartesian.plan_cartesian`)."""
        return plan_cartesian(self.scene, self.exact, request, self.config, self.clock)
