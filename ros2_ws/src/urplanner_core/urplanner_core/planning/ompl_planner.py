"""The classical baseline: IK for the goal pose, then OMPL RRT / RRT* / RRTConnect in joint
space (Sec. VII-C's traditional planners; what MoveIt's OMPL pipeline does).

The search runs in the same parameterized space URPlanner trains on: a state is valid when
no link segment overlaps an expanded box and the joints are in their limits
(:func:`urplanner_core.env.space.in_collision`). Motions are checked by one vectorized call
over the densified segment, not state by state through Python.

OMPL's random numbers come from one process-wide seed generator; each query reseeds it from
the injected ``numpy`` generator, so a query is reproducible but queries must not run in
parallel threads.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.planning.interface import PlanResult, PlanStatus
from urplanner_core.planning.path import JointPath
from urplanner_core.scene.scene import Scene

ALGORITHMS = ("rrt", "rrtstar", "rrtconnect")
_PLANNERS = {"rrt": og.RRT, "rrtstar": og.RRTstar, "rrtconnect": og.RRTConnect}


@dataclass(frozen=True)
class OmplConfig:
    """Settings of the IK + OMPL baseline.

    Attributes:
        algorithm: ``rrt``, ``rrtstar`` or ``rrtconnect``.
        time_limit: search budget (s); 4 s as in Sec. VII-C. RRT* always spends all of it
            (it keeps improving its solution); RRT and RRTConnect stop at the first.
        simplify: shortcut + B-spline smoothing of the solution (``og.PathSimplifier``).
            ``None`` = on for RRT and RRTConnect, off for RRT* — the paper's RRT* GC is the
            time limit exactly, and RRT* optimizes path length itself.
        simplify_time: budget of the simplifier (s), on top of ``time_limit``.
        goal_bias: probability of sampling the goal (RRT, RRT*).
        range: longest tree extension (rad); 0 = OMPL's default (0.2 × the space extent).
        motion_step: largest joint step (rad) between the states checked along a motion;
            0.01 rad moves a point 1 m from the axis by 1 cm, well inside a_o.
        final_check_step: resolution (rad) of the last check of the returned path. A step
            finer than ``motion_step`` rejects paths that graze an expanded box between
            the checked states (harmless inside the a_r + a_o margin, but not what the
            search verified).
        ik: IK settings for the goal configuration.
    """

    algorithm: str = "rrtconnect"
    time_limit: float = 4.0
    simplify: bool | None = None
    simplify_time: float = 0.5
    goal_bias: float = 0.05
    range: float = 0.0
    motion_step: float = 0.01
    final_check_step: float = 0.01
    ik: IKConfig = field(default_factory=IKConfig)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"OmplConfig: algorithm must be one of {ALGORITHMS}")
        if self.time_limit <= 0 or self.simplify_time < 0:
            raise ValueError("OmplConfig: time_limit must be > 0 and simplify_time >= 0")
        if not 0.0 <= self.goal_bias <= 1.0:
            raise ValueError("OmplConfig: goal_bias must be in [0, 1]")
        if self.range < 0:
            raise ValueError("OmplConfig: range must be >= 0")
        if min(self.motion_step, self.final_check_step) <= 0:
            raise ValueError("OmplConfig: motion_step and final_check_step must be > 0")

    @property
    def simplifies(self) -> bool:
        """Whether solutions are simplified (``simplify`` with its default resolved)."""
        return self.algorithm != "rrtstar" if self.simplify is None else self.simplify


class _SegmentMotionValidator(ob.MotionValidator):
    """Checks a straight joint motion with batched ``in_collision`` calls.

    As OMPL assumes, the first state is valid already; the rest of the motion is densified
    to ``step`` rad per joint. Every ``COARSE``-th state goes first, in one call, so most
    invalid motions cost a fraction of a full check; the other states follow in a second.
    """

    COARSE = 4

    def __init__(self, si: ob.SpaceInformation, scene: Scene, step: float) -> None:
        super().__init__(si)
        self._scene = scene
        self._step = step
        self._dof = scene.robot.dof

    def checkMotion(self, s1: ob.State, s2: ob.State) -> bool:  # noqa: N802 (OMPL's name)
        a = np.array([s1[i] for i in range(self._dof)])
        b = np.array([s2[i] for i in range(self._dof)])
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / self._step)))
        t = np.arange(n, 0, -1)[:, None] / n
        q = a + t * (b - a)
        coarse = np.zeros(n, dtype=bool)
        coarse[:: self.COARSE] = True
        if np.any(in_collision(self._scene, q[coarse])):
            return False
        return n <= 1 or not bool(np.any(in_collision(self._scene, q[~coarse])))


class OmplPlanner:
    """IK to a collision-free goal configuration closest to the start, then OMPL.

    Implements :class:`urplanner_core.planning.interface.Planner`.
    """

    training_cost_s: float | None = 0.0
    ik_free = False
    platform_agnostic = False

    def __init__(self, config: OmplConfig | None = None) -> None:
        self.config = config or OmplConfig()
        self.name = self.config.algorithm

    def plan(
        self,
        scene: Scene,
        base_T_goal: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None = None,
    ) -> PlanResult:
        """Plan ``q_start (dof,)`` → a configuration reaching ``base_T_goal (4, 4)``.

        ``timeout`` (s) bounds the whole query: IK, then the search (at most
        ``config.time_limit``) and the simplifier share what is left of it.
        """
        t0 = time.perf_counter()
        cfg = self.config
        robot = scene.robot
        q_start = np.asarray(q_start, dtype=float)
        if q_start.shape != (robot.dof,):
            raise ValueError(f"q_start must be ({robot.dof},), got {q_start.shape}")

        def fail(status: PlanStatus, message: str) -> PlanResult:
            return PlanResult(None, message, time.perf_counter() - t0, status)

        if in_collision(scene, q_start[None])[0]:
            return fail(PlanStatus.START_INVALID, "start configuration in collision or limits")
        ik = solve_ik(
            robot, base_T_goal, rng, q_start, cfg.ik, in_collision=lambda q: in_collision(scene, q)
        )
        q_goal = ik.best_free
        if q_goal is None:
            return fail(PlanStatus.NO_IK_SOLUTION, "no collision-free IK solution")
        return self._search_from(scene, q_start, q_goal, rng, timeout, t0)

    def plan_to_configuration(
        self,
        scene: Scene,
        q_goal: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None = None,
    ) -> PlanResult:
        """Plan ``q_start (dof,)`` → the goal configuration ``q_goal (dof,)`` itself: the
        search of :meth:`plan` without its IK (a joint-space goal, as MoveIt's joint
        constraints give it). The path's last state is ``q_goal``."""
        t0 = time.perf_counter()
        robot = scene.robot
        q_start = np.asarray(q_start, dtype=float)
        q_goal = np.asarray(q_goal, dtype=float)
        for label, q in (("q_start", q_start), ("q_goal", q_goal)):
            if q.shape != (robot.dof,):
                raise ValueError(f"{label} must be ({robot.dof},), got {q.shape}")
        if in_collision(scene, q_start[None])[0]:
            return PlanResult(
                None,
                "start configuration in collision or limits",
                time.perf_counter() - t0,
                PlanStatus.START_INVALID,
            )
        if in_collision(scene, q_goal[None])[0]:
            return PlanResult(
                None,
                "goal configuration in collision or limits",
                time.perf_counter() - t0,
                PlanStatus.PLANNING_FAILED,
            )
        return self._search_from(scene, q_start, q_goal, rng, timeout, t0)

    def _search_from(
        self,
        scene: Scene,
        q_start: np.ndarray,
        q_goal: np.ndarray,
        rng: np.random.Generator,
        timeout: float | None,
        t0: float,
    ) -> PlanResult:
        """The search ``q_start`` → ``q_goal`` (both valid) in what is left of ``timeout``
        after ``t0``, its path finally checked."""
        cfg = self.config
        robot = scene.robot

        def fail(status: PlanStatus, message: str) -> PlanResult:
            return PlanResult(None, message, time.perf_counter() - t0, status)

        deadline = None if timeout is None else t0 + timeout
        budget = cfg.time_limit
        if deadline is not None:
            budget = min(budget, deadline - time.perf_counter())
            if budget <= 0:
                return fail(PlanStatus.TIMED_OUT, "IK used the whole timeout")
        seed = int(rng.integers(1, 2**31 - 1))
        states = _search(scene, q_start, q_goal, cfg, budget, seed, deadline)
        if states is None:
            return fail(PlanStatus.TIMED_OUT, f"no path within {budget:g} s")
        if not path_is_free(scene, states, cfg.final_check_step):
            return fail(PlanStatus.PLANNING_FAILED, "path failed the final check")
        elapsed = time.perf_counter() - t0
        path = JointPath(robot.joint_names, states, self.name, elapsed)
        return PlanResult(path, "", elapsed)


def _search(
    scene: Scene,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    cfg: OmplConfig,
    budget: float,
    seed: int,
    deadline: float | None = None,
) -> np.ndarray | None:
    """OMPL query start → goal: ``(T, dof)`` states, ``None`` without an exact solution.

    The unsimplified path is kept when the simplified one fails the fine check.
    """
    robot = scene.robot
    dof = robot.dof
    level = ou.getLogLevel()
    # Reseeding after the first draw makes OMPL log an error although the planner, sampler
    # and simplifier created below all draw from the new seed (the tests check this).
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(seed)
        space = ob.RealVectorStateSpace(dof)
        bounds = ob.RealVectorBounds(dof)
        for i in range(dof):
            bounds.setLow(i, float(robot.lower[i]))
            bounds.setHigh(i, float(robot.upper[i]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(
            lambda s: not bool(in_collision(scene, np.array([[s[i] for i in range(dof)]]))[0])
        )
        si.setMotionValidator(_SegmentMotionValidator(si, scene, cfg.motion_step))
        si.setup()
        start, goal = si.allocState(), si.allocState()
        for i in range(dof):
            start[i] = float(q_start[i])
            goal[i] = float(q_goal[i])
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(start, goal)
        planner = _PLANNERS[cfg.algorithm](si)
        if cfg.range > 0:
            planner.setRange(cfg.range)
        if cfg.algorithm != "rrtconnect":
            planner.setGoalBias(cfg.goal_bias)
        planner.setProblemDefinition(pdef)
        planner.setup()
        # RRT* keeps optimizing until the budget is spent; RRT/RRTConnect stop when exact.
        planner.solve(ob.timedPlannerTerminationCondition(budget))
        if not pdef.hasExactSolution():
            return None
        path = pdef.getSolutionPath()
        raw = _states(path, dof)
        simplify_time = cfg.simplify_time
        if deadline is not None:
            simplify_time = min(simplify_time, deadline - time.perf_counter())
        if cfg.simplifies and simplify_time > 0:
            og.PathSimplifier(si).simplify(path, simplify_time)
            simplified = _states(path, dof)
            if path_is_free(scene, simplified, cfg.final_check_step):
                return simplified
        return raw
    finally:
        ou.setLogLevel(level)


def _states(path: og.PathGeometric, dof: int) -> np.ndarray:
    """``(T, dof)`` array of a geometric path's states."""
    return np.array([[s[i] for i in range(dof)] for s in path.getStates()])
