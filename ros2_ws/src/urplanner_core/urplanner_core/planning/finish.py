"""The response chain: what turns a candidate into a verified, timed answer, or a reason.

In order (:class:`Finishers`, built by :func:`~urplanner_core.planning.chain.default_chain`):

1. :class:`TerminalFinisher`: a learned candidate goes through the terminal stage
   (:mod:`~urplanner_core.planning.terminal`): from where the rollout stopped, the TCP is
   servoed onto the goal to the request's tolerance, each step checked; for a joint goal,
   the joint servo (:mod:`~urplanner_core.planning.joint_servo`) instead: a checked joint
   line onto the goal configuration;
2. :class:`ShortcutFinisher`: the greedy shortcut (:mod:`~urplanner_core.planning.shortcut`)
   straightens a learned path; the unshortened path stays the second alternative;
3. :class:`PoseCheck`: the final pose within the request's tolerances (and, for a joint
   goal, the last point on the goal configuration);
4. for each alternative path in turn (the shortcut one, then *the unshortened retry*):
   :class:`Timing` (TOPP-RA within the scaled limits) and :class:`ExactCheck` (pinocchio +
   coal, real boxes) of the *timed samples*, the spline the controller will follow. The
   first alternative that passes is the answer.

No answer leaves this chain without the exact check: :meth:`Finishers.finish` builds a
response only from a trajectory the last per-path finisher passed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from urplanner_core.clearance import ExactClearance
from urplanner_core.env.space import densify
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning import errors
from urplanner_core.planning.joint_servo import JointServoResult, joint_servo
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.request import PlanningResponse
from urplanner_core.planning.shortcut import shortcut
from urplanner_core.planning.stages.base import Candidate, StageContext
from urplanner_core.planning.terminal import TerminalConfig, terminal_stage
from urplanner_core.planning.timing import TimedTrajectory, TimingError, time_parameterize
from urplanner_core.scene.scene import Scene


@dataclass(frozen=True)
class Clearance:
    """Exact check of a timed trajectory: minimum distance (m), its time (s), the pair."""

    min_distance: float
    time: float
    link: str
    obstacle: str


def exact_check(exact: ExactClearance, trajectory: TimedTrajectory, step: float) -> Clearance:
    """Exact clearance of the timed samples, densified to ``step`` (rad).

    Samples closer together than ``step`` are thinned first (a slow trajectory has many):
    the check then densifies the kept ones back to ``step``, so the resolution along the
    curve is the same at a fraction of the cost.
    """
    q = trajectory.positions
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))])
    bucket = np.floor(travel / step)
    keep = np.concatenate([[True], bucket[1:] != bucket[:-1]])
    keep[-1] = True
    result = exact.min_clearance(q[keep], step)
    at = float(trajectory.times[np.flatnonzero(keep)[result.waypoint]])
    return Clearance(result.min_distance, at, result.link, result.obstacle)


@dataclass
class Draft:
    """A candidate on its way through the finishers.

    Attributes:
        candidate: what the stage proposed (its ``result.path`` is set).
        paths: the alternative joint paths, best first (the shortcut one, the full one).
        unshortened: the learned path before the shortcut (``None``: not shortcut).
        position_error, orientation_error: of the final pose (m, rad).
        trajectory, clearance: of the alternative being verified.
    """

    candidate: Candidate
    paths: list[np.ndarray]
    unshortened: np.ndarray | None = None
    position_error: float = math.nan
    orientation_error: float = math.nan
    trajectory: TimedTrajectory | None = None
    clearance: Clearance | None = None
    notes: list[str] = field(default_factory=list)


class Finisher(Protocol):
    """One step of the response chain: ``None`` when the draft passes, else why not."""

    def __call__(self, draft: Draft, ctx: StageContext) -> str | None:
        """Check or transform ``draft``; the failure message, or ``None``."""
        ...


class PathFinisher(Protocol):
    """A per-alternative step (timing, exact check): ``None`` when ``q_path`` passes."""

    def __call__(self, draft: Draft, ctx: StageContext, q_path: np.ndarray) -> str | None:
        """Check ``q_path`` (setting ``draft``'s trajectory or clearance); why it failed."""
        ...


#: Earlier rollout waypoints the terminal stage is tried from when it refuses from the last
#: one: every :data:`BACKTRACK_STRIDE`-th of those within its capture radius, latest first.
BACKTRACK_TRIES = 4
BACKTRACK_STRIDE = 2


def _backtrack_waypoints(
    scene: Scene, path: np.ndarray, base_T_goal: np.ndarray, config: TerminalConfig
) -> np.ndarray:
    """Indices of the earlier waypoints of ``path`` the terminal stage is tried from after
    it refused from the last one (:data:`BACKTRACK_TRIES`, latest first)."""
    if len(path) < 2:
        return np.zeros(0, dtype=int)
    tcp = scene.robot.tcp_pose(path[:-1])[:, :3, 3]
    near = np.linalg.norm(tcp - base_T_goal[:3, 3], axis=1) <= config.capture_radius
    return np.flatnonzero(near)[::-1][::BACKTRACK_STRIDE][:BACKTRACK_TRIES]


class TerminalFinisher:
    """The terminal stage from a learned candidate's last configuration: the TCP servo onto
    the goal pose (when it refuses there, from up to :data:`BACKTRACK_TRIES` earlier
    waypoints within its capture radius, the rollout cut there), or for a joint goal the
    joint servo onto the goal configuration."""

    def __call__(self, draft: Draft, ctx: StageContext) -> str | None:
        """Append the terminal stage's waypoints; its message when it does not reach."""
        if not draft.candidate.learned:
            return None
        path, req = draft.paths[0], ctx.request
        if req.q_goal is not None:
            servo = joint_servo(
                ctx.segments,
                path,
                req.q_goal,
                ctx.terminal.check_step,
                ctx.config.max_joint_step,
            )
            if servo.path is None:
                return servo.message
            draft.paths = [servo.path]
            draft.notes.append(servo.message)
            return None
        config = draft.candidate.terminal
        terminal = terminal_stage(
            ctx.scene,
            path[-1],
            req.base_T_goal,
            req.position_tolerance,
            req.orientation_tolerance,
            config,
            ctx.segments,
        )
        if terminal.reached:
            draft.paths = [np.vstack([path, terminal.waypoints])]
            return None
        # Refused from the rollout's end (its last steps crowd an obstacle): from an earlier
        # waypoint within the capture radius the servo's way in may be clear.
        for i in _backtrack_waypoints(ctx.scene, path, req.base_T_goal, config):
            earlier = terminal_stage(
                ctx.scene,
                path[i],
                req.base_T_goal,
                req.position_tolerance,
                req.orientation_tolerance,
                config,
                ctx.segments,
            )
            if earlier.reached:
                draft.paths = [np.vstack([path[: i + 1], earlier.waypoints])]
                draft.notes.append(
                    f"terminal stage from waypoint {i} of {len(path) - 1} (from the last: "
                    f"{terminal.message})"
                )
                return None
        # Where the TCP's straight way in crowds an obstacle at every tried waypoint, the
        # goal pose may still be reached in another posture of the arm near the rollout's:
        # a joint line onto the nearest free goal configuration (IK seeded from the end).
        joined = _join_goal_configuration(ctx, path, req.base_T_goal, config)
        if joined is not None:
            draft.paths = [joined.path]
            draft.notes.append(
                f"goal configuration (IK from the rollout's end): {joined.message} (the TCP "
                f"servo: {terminal.message})"
            )
            return None
        return terminal.message


#: IK seeds of the goal-configuration join (:func:`_join_goal_configuration`) besides the
#: rollout's end, and its iterations.
JOIN_IK_SEEDS = 6
JOIN_IK_ITERS = 100
#: Joins tried per request at most: each costs an IK run and a joint servo (~50 ms where it
#: fails). On two generated cage cells (60 calls each) one join per request answered what
#: three and unbounded joins answered; the mean time of the requests cage_0202 misses, per
#: class: unbounded 1.7-2.6 s, three 1.2-1.6 s, one 0.75-1.15 s, none 0.7-1.15 s.
JOIN_TRIES = 1


def _join_goal_configuration(
    ctx: StageContext, path: np.ndarray, base_T_goal: np.ndarray, config: TerminalConfig
) -> JointServoResult | None:
    """The terminal stage's last resort for a pose goal: the collision-free IK solution of
    the goal pose nearest the rollout's last configuration (seeded from it; parameterized
    space, a_r + a_o), joined by :func:`joint_servo` (a checked joint line, after a
    self-motion or from an earlier waypoint where needed). Only from a rollout that ended
    within the capture radius: the policy brought the arm there; ``None`` when no free
    solution or no free line is found, and for a tight goal (its pose has no collision-free
    IK solution, :func:`~urplanner_core.planning.request.tight_goal`)."""
    from urplanner_core.env.space import in_collision
    from urplanner_core.planning.ik import IKConfig, solve_ik

    if ctx.request.tight_goal is not None:
        return None
    scene = ctx.scene
    end = path[-1]
    gap = np.linalg.norm(scene.robot.tcp_pose(end)[:3, 3] - base_T_goal[:3, 3])
    if not gap <= config.capture_radius or ctx.goal_joins >= JOIN_TRIES:
        return None
    ctx.goal_joins += 1
    rng = np.random.default_rng(0)  # the same request gets the same answer
    solved = solve_ik(
        scene.robot,
        base_T_goal,
        rng,
        end,
        IKConfig(seeds=JOIN_IK_SEEDS, max_iters=JOIN_IK_ITERS),
        in_collision=lambda q: in_collision(scene, q),
    )
    q_goal = solved.best_free
    if q_goal is None:
        return None
    servo = joint_servo(
        ctx.segments, path, q_goal, config.check_step, ctx.config.max_joint_step
    )
    return servo if servo.path is not None else None


class ShortcutFinisher:
    """The greedy shortcut of a learned path, the full path kept as the second choice."""

    def __call__(self, draft: Draft, ctx: StageContext) -> str | None:
        """Put the shortcut path first when it is shorter; never fails."""
        if not draft.candidate.learned:
            return None
        full = draft.paths[-1]
        draft.unshortened = full
        short = shortcut(ctx.segments, full, ctx.config.shortcut_config)
        if len(short) < len(full):
            draft.paths = [short, full]
        return None


#: A joint goal's answer ends this close to the goal configuration (rad, every joint).
JOINT_GOAL_TOLERANCE = 1e-6


class PoseCheck:
    """The final pose within the request's tolerances; for a joint goal, the last point on
    the goal configuration as well (within :data:`JOINT_GOAL_TOLERANCE`)."""

    def __call__(self, draft: Draft, ctx: StageContext) -> str | None:
        """Measure the final pose errors; the miss when they are out of tolerance."""
        req = ctx.request
        if req.q_goal is not None:
            gap = float(np.abs(draft.paths[0][-1] - req.q_goal).max())
            if gap > JOINT_GOAL_TOLERANCE:
                return f"final configuration {gap:.2e} rad off the joint goal"
        base_T_tcp = ctx.scene.robot.tcp_pose(draft.paths[0][-1])
        pos_err = float(np.linalg.norm(base_T_tcp[:3, 3] - req.base_T_goal[:3, 3]))
        rot_err = float(rotation_angle(base_T_tcp[:3, :3], req.base_T_goal[:3, :3]))
        draft.position_error, draft.orientation_error = pos_err, rot_err
        if pos_err > req.position_tolerance or rot_err > req.orientation_tolerance:
            return (
                f"final pose off by {pos_err:.4f} m / {rot_err:.4f} rad (tolerance "
                f"{req.position_tolerance:g} m / {req.orientation_tolerance:g} rad)"
            )
        return None


class Timing:
    """TOPP-RA time parameterization within the request's scaled limits."""

    def __call__(self, draft: Draft, ctx: StageContext, q_path: np.ndarray) -> str | None:
        """Time ``q_path`` into ``draft.trajectory``; the timing error if it fails."""
        req = ctx.request
        try:
            draft.trajectory = time_parameterize(
                ctx.scene.robot,
                q_path,
                req.velocity_scaling,
                req.acceleration_scaling,
                ctx.config.timing,
            )
        except TimingError as exc:
            draft.trajectory = None
            return f"time parameterization failed: {exc}"
        return None


class ExactCheck:
    """The exact check (real boxes) of the timed samples."""

    def __call__(self, draft: Draft, ctx: StageContext, q_path: np.ndarray) -> str | None:
        """Check ``draft.trajectory``; the contact when there is one."""
        if draft.trajectory is None:
            return "exact check: no trajectory to check"
        check = exact_check(ctx.exact, draft.trajectory, ctx.config.exact_step)
        draft.clearance = check
        if check.min_distance <= 0.0:
            return f"exact check: {check.link} touches {check.obstacle} at t = {check.time:.2f} s"
        return None


@dataclass(frozen=True)
class Finishers:
    """The response chain: ``shaping`` once per candidate, then ``per_path`` for each
    alternative path until one passes (module docstring). The last of ``per_path`` must
    be the :class:`ExactCheck`."""

    shaping: tuple[Finisher, ...]
    per_path: tuple[PathFinisher, ...]

    def __post_init__(self) -> None:
        if not self.per_path or not isinstance(self.per_path[-1], ExactCheck):
            raise ValueError("Finishers: the last per-path finisher must be the exact check")

    def finish(self, candidate: Candidate, ctx: StageContext) -> PlanningResponse | None:
        """The verified response of ``candidate``, or ``None`` (the reason in
        ``ctx.attempts``)."""
        label, path = candidate.label, candidate.result.path
        if path is None:
            ctx.attempts.append(f"{label}: {candidate.result.message}")
            return None
        draft = Draft(candidate, [path.positions])
        for finisher in self.shaping:
            failure = finisher(draft, ctx)
            if failure is not None:
                ctx.attempts.append(f"{label}: {failure}")
                return None
        escape = ctx.request.escape
        if escape is not None:
            # A start within the margin: the candidates begin at its escape line's end.
            draft.paths = [np.vstack([escape[:-1], p]) for p in draft.paths]
        q_path = self._verified(draft, ctx)
        if q_path is None:
            ctx.attempts.append(f"{label}: " + "; ".join(draft.notes))
            return None
        return self._response(draft, ctx, q_path)

    def _verified(self, draft: Draft, ctx: StageContext) -> np.ndarray | None:
        """The first alternative that every per-path finisher passes (``None``: none); the
        failures of those before it in ``draft.notes``."""
        two = len(draft.paths) == 2
        for k, q_path in enumerate(draft.paths):
            which = "shortcut path" if k == 0 and two else "path"
            draft.trajectory, draft.clearance = None, None
            for finisher in self.per_path:
                failure = finisher(draft, ctx, q_path)
                if failure is not None:
                    draft.notes.append(f"{which}: {failure}")
                    break
            else:
                return q_path
        return None

    def _response(self, draft: Draft, ctx: StageContext, q_path: np.ndarray) -> PlanningResponse:
        """The success response of a verified draft."""
        trajectory, check, candidate = draft.trajectory, draft.clearance, draft.candidate
        path = candidate.result.path
        if trajectory is None or check is None or check.min_distance <= 0.0 or path is None:
            raise RuntimeError("Finishers: a response without a passed exact check")
        robot = ctx.scene.robot
        tcp = robot.tcp_pose(densify(trajectory.positions, ctx.config.tcp_step)[0])
        unshortened = math.nan
        if draft.unshortened is not None:
            # At the rollout's waypoints (steps of at most max_joint_step): cheap, and the
            # arcs between them are nearly straight.
            full_tcp = robot.tcp_pose(draft.unshortened)
            unshortened = float(np.linalg.norm(np.diff(full_tcp[:, :3, 3], axis=0), axis=1).sum())
        notes = f" ({'; '.join(draft.notes)})" if draft.notes else ""
        attempts = ctx.attempts
        attempts.append(f"{candidate.label}: verified{notes}")
        return PlanningResponse(
            errors.SUCCESS,
            "; ".join(attempts[:-1]),
            trajectory=trajectory,
            path=JointPath(path.joint_names, q_path, path.planner, path.planning_time),
            planning_time=ctx.clock() - ctx.t0,
            path_length=float(np.linalg.norm(np.diff(tcp[:, :3, 3], axis=0), axis=1).sum()),
            min_clearance=float(check.min_distance),
            position_error=draft.position_error,
            orientation_error=draft.orientation_error,
            policy_used=candidate.policy_used,
            used_fallback=not candidate.learned,
            attempts=tuple(attempts),
            tcp_path=tcp[:, :3, 3],
            unshortened_length=unshortened,
        )
