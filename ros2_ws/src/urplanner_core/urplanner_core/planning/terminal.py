"""The terminal stage: from where the policy stops to the request's tolerance.

A policy reaches the goal only to its training tolerance (the scene's ``tolerances``, e.g.
2 cm / 0.1 rad: its capture radius); a task executive asks for millimetres. From the
policy's last configuration this stage servoes the TCP onto the goal pose in closed loop,
with damped-least-squares steps on the pose error (Jacobian of the same batched FK the
policy uses), each step bounded to ``step_limit`` rad per joint, kept inside the joint
limits (a joint at its limit that the step would push further out is clamped: taken out
of the Jacobian and the step solved again) and checked in the parameterized space (every
link segment against the expanded boxes, densified to ``check_step``) before it is taken.
It computes no goal configuration
up front: the planner stays IK-free in the sense of the paper; the stage is the last few
millimetres of the same closed-loop reaching.

A step that would enter an expanded obstacle is moved along the Jacobian's null space
(a redundant arm keeps the TCP's motion and swings its elbow or wrist clear); when no such
move is free it refuses, with a message naming the obstacle. It stops when joint limits
leave it no progress.

Before the servo, the last joint (the flange's turn) is *unwound* when the turn the goal
asks of it ends past its limit but the same turn the other way round ends inside: a goal
turned about the tool axis, reached by a policy that arrives with that joint near its limit
(an iiwa's ±175° A7), is otherwise only approached by contorting the other joints, and the
servo does not converge. The unwind is a joint line of that joint alone, checked like
every step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from urplanner_core.env import kernels
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.env.space import densify, overlaps
from urplanner_core.planning.ik import geometric_jacobian, pose_residual
from urplanner_core.robot.model import RobotModel
from urplanner_core.scene.scene import Scene

#: A first-order flange turn ending this close to a limit (rad) triggers the unwind search.
UNWIND_BAND = 0.3


@dataclass(frozen=True)
class TerminalConfig:
    """Settings of :func:`terminal_stage`.

    Attributes:
        capture_radius: the stage starts only from a TCP this close to the goal (m); a
            policy stopped farther away has not reached the goal. 0.1 m, within the servo
            stage's 0.15 m: on a generated cage cell whose clone hovers 5-6 cm short of goals
            under the cage's roof, 0.05 m answered unseen5 13 and moving 15 of 20 calls, and
            0.1 m 20 and 20, every step checked as before.
        capture_angle: ... and at most this rotation away from the goal orientation (rad).
            The default, π, accepts any orientation: with the TCP within the capture
            radius, what is left is mostly a turn of the wrist, which the servo makes step
            by step, every step checked (with 0.5 rad, a policy that arrives 0.7–1.2 rad
            off a goal turned about the tool axis counted as not reached).
        target_fraction: the stage aims at this fraction of the request's tolerances, so
            the final pose is inside them with margin.
        max_iters: servo steps at most.
        step_limit: largest joint change per step (rad).
        damping: λ of the damped least squares ``Jᵀ(JJᵀ + λ²I)⁻¹ e``.
        orientation_weight: weight of the rotation error (m/rad) in the stacked error.
        check_step: joint resolution (rad) of the parameterized-space check of each step.
        limit_margin: steps keep the joints this far inside the position limits (rad).
            Tighter than the environment's 0.01 rad (``EnvConfig.limit_margin``): a goal
            whose posture puts a joint within 0.01 rad of its limit is still reached (with
            0.01, 2 of 30 bookshelf goals stalled 1–3 mm short), and the timing keeps the
            spline within the limits (PCHIP where the cubic would overshoot).
        escape_samples: a step that would enter an expanded box is retried moved along the
            Jacobian's null space (same TCP motion, another posture of a redundant arm),
            this many random directions at three lengths; 0 refuses at once.
        limit_recoveries: when no step lowers the error (joints at their limits, a
            singularity), up to this many null-space steps move the joints toward the middle
            of their ranges with the TCP held, and the servo goes on from there.
        unwind: unwind the last joint first when the goal's turn would carry it past a
            limit and the turn the other way round keeps it inside (module docstring).
        stall_steps: the servo stops when this many steps in a row have not lowered the
            weighted error below 0.9 × the best so far (escapes around a box and limit
            recoveries that circle without converging), reached if it is within the
            request's tolerances then (as after the last of ``max_iters``); 0 never. A
            converging servo lowers it by more than that in nearly every step. On a
            generated cage cell the misses' terminal stages had run all 100 steps (~140 ms
            each, up to 15 per request): with 10, the same 59 of 80 calls were answered at
            a mean 96 ms per call instead of 351 ms; on the shipped default, Scenario 1
            and 3 and shelf scenes and generated cage, tote and under-table cells (100-150
            calls each) every call answered before was answered.
    """

    capture_radius: float = 0.1
    capture_angle: float = math.pi
    target_fraction: float = 0.5
    max_iters: int = 100
    step_limit: float = 0.05
    damping: float = 0.01
    orientation_weight: float = 0.3
    check_step: float = 0.01
    limit_margin: float = 0.002
    escape_samples: int = 16
    limit_recoveries: int = 10
    unwind: bool = True
    stall_steps: int = 10

    def __post_init__(self) -> None:
        if self.escape_samples < 0 or self.limit_recoveries < 0 or self.stall_steps < 0:
            raise ValueError(
                "TerminalConfig: escape_samples, limit_recoveries and stall_steps must be >= 0"
            )
        if min(self.capture_radius, self.capture_angle, self.step_limit, self.check_step) <= 0:
            raise ValueError("TerminalConfig: capture radius/angle and steps must be > 0")
        if not 0.0 < self.target_fraction <= 1.0:
            raise ValueError("TerminalConfig: target_fraction must be in (0, 1]")
        if self.max_iters < 1 or self.damping < 0 or self.limit_margin < 0:
            raise ValueError("TerminalConfig: max_iters >= 1, damping and limit_margin >= 0")


@dataclass(frozen=True)
class TerminalResult:
    """Outcome of :func:`terminal_stage`.

    Attributes:
        waypoints: ``(n, dof)`` configurations after the start one (empty if none needed).
        position_error: final TCP position error (m).
        orientation_error: final rotation angle to the goal (rad).
        reached: both errors within the requested tolerances.
        message: why it did not reach (empty when it did).
    """

    waypoints: np.ndarray
    position_error: float
    orientation_error: float
    reached: bool
    message: str = ""


def terminal_stage(
    scene: Scene,
    q_start: np.ndarray,
    base_T_goal: np.ndarray,
    position_tolerance: float,
    orientation_tolerance: float,
    config: TerminalConfig | None = None,
    checker: SegmentChecker | None = None,
    compiled: bool = True,
) -> TerminalResult:
    """Servo the TCP from ``q_start (dof,)`` onto ``base_T_goal (4, 4)`` (module docstring).

    Args:
        scene: the workcell (its expanded obstacles bound every step).
        q_start: where the policy stopped; must be collision-free.
        base_T_goal: the goal TCP pose in the base frame.
        position_tolerance, orientation_tolerance: the request's tolerances (m, rad).
        config: settings.
        checker: the scene's compiled segment test (built here when not given).
        compiled: take the plain descent steps in one compiled call
            (:func:`~urplanner_core.env.kernels.servo_steps`); every other branch (the
            unwind, escapes, recoveries, stops) stays in Python. False: every step in
            Python, the definition the compiled steps are tested against.
    """
    cfg = config or TerminalConfig()
    checker = checker or SegmentChecker(scene)
    robot = scene.robot
    tcp_idx = robot.chain.frame_index(robot.tcp_frame)
    goal = np.asarray(base_T_goal, dtype=float)
    lo, hi = robot.lower + cfg.limit_margin, robot.upper - cfg.limit_margin
    weight = np.array([1.0, 1.0, 1.0] + [cfg.orientation_weight] * 3)
    eye = np.eye(6) * cfg.damping**2
    q = np.asarray(q_start, dtype=float).copy()
    path: list[np.ndarray] = []
    # The escapes' directions, seeded: the same answer every time (made at the first escape;
    # most calls need none).
    rng: np.random.Generator | None = None
    recoveries = 0

    def errors_at(qq: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
        e_pos, e_rot, poses = pose_residual(robot, qq[None], goal, tcp_idx)
        err = np.concatenate([e_pos[0], e_rot[0]])
        return err, float(np.linalg.norm(e_pos[0])), float(np.linalg.norm(e_rot[0])), poses

    def result(reached: bool, message: str = "") -> TerminalResult:
        waypoints = np.array(path) if path else np.zeros((0, robot.dof))
        return TerminalResult(waypoints, pos_err, rot_err, reached, message)

    err, pos_err, rot_err, poses = errors_at(q)
    if pos_err > cfg.capture_radius or rot_err > cfg.capture_angle:
        return result(
            False,
            f"the policy stopped {pos_err:.4f} m / {rot_err:.3f} rad from the goal, outside "
            f"the terminal stage's capture radius {cfg.capture_radius:g} m / "
            f"{cfg.capture_angle:g} rad",
        )
    aim_pos = cfg.target_fraction * position_tolerance
    aim_rot = cfg.target_fraction * orientation_tolerance
    if cfg.unwind and not (pos_err <= aim_pos and rot_err <= aim_rot):
        unwound = _unwind_if_past_limit(robot, q, err, poses, goal, tcp_idx, lo, hi, cfg, checker)
        if unwound is not None:
            q = unwound
            err, pos_err, rot_err, poses = errors_at(q)
            path.append(q.copy())
    best, since_best = math.inf, 0
    plain = None
    if compiled and isinstance(checker, SegmentChecker):  # (a test's stand-in: Python)
        plain = _PlainSteps(robot, checker, goal, lo, hi, aim_pos, aim_rot, cfg)
    it = 0
    while it < cfg.max_iters:
        if plain is not None:
            steps, best, since_best = plain(q, best, since_best, cfg.max_iters - it)
            if len(steps):
                path.extend(steps)
                q = steps[-1].copy()
                err, pos_err, rot_err, poses = errors_at(q)
                it += len(steps)
                if it >= cfg.max_iters:
                    break
        it += 1
        if pos_err <= aim_pos and rot_err <= aim_rot:
            return result(True)
        cost = float((err * weight) @ (err * weight))
        if cost < 0.9 * best:
            best, since_best = cost, 0
        else:
            since_best += 1
            if cfg.stall_steps and since_best >= cfg.stall_steps:
                # Within the request's tolerances (not the aimed fraction): reached, as
                # at the last of max_iters steps.
                if pos_err <= position_tolerance and rot_err <= orientation_tolerance:
                    return result(True)
                return result(False, _stalled(cfg.stall_steps, pos_err, rot_err))
        jac = geometric_jacobian(robot, poses)[0] * weight[:, None]
        # A joint already inside the margin band (a start on its limit) is not pushed in.
        low, high = np.minimum(lo, q), np.maximum(hi, q)
        step = _descent(jac, err, weight, q, low, high, eye, cfg.step_limit, errors_at)
        if step is None:
            # No step lowers the error: joints at their limits (clamped out of the
            # Jacobian) or a singularity. A redundant arm can move those joints back
            # toward the middle of their range along the full Jacobian's null space (the
            # TCP stays), and try again from there.
            moved = None
            if recoveries < cfg.limit_recoveries:
                recoveries += 1
                moved = _null_space_recenter(jac, q, robot.lower, robot.upper, low, high, cfg)
            if moved is not None and checker.segments_free(q, moved[None], cfg.check_step)[0]:
                q = moved
                err, pos_err, rot_err, poses = errors_at(q)
                path.append(q.copy())
                continue
            return result(False, _no_progress(pos_err, rot_err))
        q_new, (err_new, pos_new, rot_new, poses_new) = step
        if not checker.segments_free(q, q_new[None], cfg.check_step)[0]:
            rng = np.random.default_rng(0) if rng is None else rng
            escaped = _null_space_escape(jac, q, q_new, low, high, cfg, checker, rng)
            if escaped is None:
                return result(False, _refusal(scene, q, q_new, cfg.check_step, pos_err, rot_err))
            q_new = escaped
            err_new, pos_new, rot_new, poses_new = errors_at(q_new)
        q, err, pos_err, rot_err, poses = q_new, err_new, pos_new, rot_new, poses_new
        path.append(q.copy())
    reached = pos_err <= position_tolerance and rot_err <= orientation_tolerance
    return result(reached, "" if reached else _not_converged(cfg.max_iters, pos_err, rot_err))


_Errors = tuple[np.ndarray, float, float, np.ndarray]


class _PlainSteps:
    """The servo's plain descent steps from a configuration, compiled
    (:func:`~urplanner_core.env.kernels.servo_steps`): ``(steps (n, dof), best,
    since_best)`` with the stall bookkeeping as the Python loop keeps it. It stops before
    any step the Python loop takes another branch for, which then takes it."""

    def __init__(
        self,
        robot: RobotModel,
        checker: SegmentChecker,
        goal: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        aim_pos: float,
        aim_rot: float,
        cfg: TerminalConfig,
    ) -> None:
        self._data = checker.kernel_data
        self._axes = np.ascontiguousarray(robot.chain.axes, dtype=float)
        self._goal = goal
        self._limits = np.stack([lo, hi])
        self._settings = np.array(
            [
                cfg.damping**2, cfg.step_limit, aim_pos, aim_rot, cfg.check_step,
                float(cfg.stall_steps), cfg.orientation_weight, 0.0,
            ]
        )  # fmt: skip
        self._out = np.empty((cfg.max_iters, robot.dof))

    def __call__(
        self, q: np.ndarray, best: float, since_best: int, max_steps: int
    ) -> tuple[np.ndarray, float, int]:
        self._settings[7] = max_steps
        progress = np.array([best, float(since_best)])
        n, _ = kernels.servo_steps(
            self._data, self._axes, q, self._goal, self._limits, self._settings, progress,
            self._out,
        )  # fmt: skip
        return self._out[:n].copy(), float(progress[0]), int(progress[1])


def _descent(
    jac: np.ndarray,
    err: np.ndarray,
    weight: np.ndarray,
    q: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    eye: np.ndarray,
    step_limit: float,
    errors_at: Callable[[np.ndarray], _Errors],
) -> tuple[np.ndarray, _Errors] | None:
    """The next configuration and its errors: the clamped step, halved until it lowers the
    weighted error (a full step can overshoot far from the goal, where the linearization is
    poor); ``None`` when ten halvings do not."""
    e_w = err * weight
    dq = _clamped_step(jac, e_w, q, low, high, eye, step_limit)
    cost = float(e_w @ e_w)
    for _ in range(10):
        q_new = np.clip(q + dq, low, high)
        new = errors_at(q_new)
        if float((new[0] * weight) @ (new[0] * weight)) < cost:
            return q_new, new
        dq = 0.5 * dq
    return None


def _no_progress(pos_err: float, rot_err: float) -> str:
    return (
        f"terminal stage made no progress at {pos_err:.2e} m / {rot_err:.2e} rad from "
        "the goal (a joint limit or a singularity blocks it)"
    )


def _stalled(steps: int, pos_err: float, rot_err: float) -> str:
    return (
        f"terminal stage stalled: {steps} steps without progress ({pos_err:.2e} m / "
        f"{rot_err:.2e} rad left)"
    )


def _not_converged(max_iters: int, pos_err: float, rot_err: float) -> str:
    return (
        f"terminal stage did not converge in {max_iters} steps ({pos_err:.2e} m / "
        f"{rot_err:.2e} rad left)"
    )


def _clamped_step(
    jac: np.ndarray,
    e_w: np.ndarray,
    q: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    eye: np.ndarray,
    step_limit: float,
) -> np.ndarray:
    """The damped-least-squares step on the weighted error ``e_w``: joints at a bound
    ``low``/``high`` that it would push further out are taken out of the Jacobian and the
    step solved again (clamping), so the others do the work; then bounded to
    ``step_limit`` per joint and shortened as a whole where a joint would pass its bound."""
    free = np.ones(len(q), dtype=bool)
    for _ in range(len(q)):
        j_free = jac * free[None, :]
        dq = j_free.T @ np.linalg.solve(j_free @ j_free.T + eye, e_w)
        blocked = ((q <= low + 1e-9) & (dq < 0)) | ((q >= high - 1e-9) & (dq > 0))
        if not (blocked & free).any():
            break
        free &= ~blocked
    dq /= max(1.0, float(np.max(np.abs(dq))) / step_limit)
    # A joint that the step would carry past its bound shortens the whole step, so the
    # step keeps its direction (clipping one joint would bend it).
    room = np.where(dq > 0, high - q, np.where(dq < 0, low - q, np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        fraction = np.where(np.abs(dq) > 0, room / dq, np.inf)
    dq *= min(1.0, float(np.min(fraction)))
    return dq


def _refusal(
    scene: Scene,
    q: np.ndarray,
    q_new: np.ndarray,
    check_step: float,
    pos_err: float,
    rot_err: float,
) -> str:
    """Why the step ``q`` → ``q_new`` is refused, naming the expanded box it enters."""
    dense, _ = densify(np.stack([q, q_new]), check_step)
    ovl, _, _ = overlaps(scene, dense[1:])
    hit = np.argwhere(ovl > 0.0)
    box = f"'{scene.expanded_obstacles.names[int(hit[0, 2])]}'" if hit.size else "an"
    return (
        f"terminal stage refused: the way to the goal pose ({pos_err:.4f} m / "
        f"{rot_err:.3f} rad left) passes through obstacle {box} expanded by the "
        "safety margin a_r + a_o"
    )


def _unwind_if_past_limit(
    robot: RobotModel,
    q: np.ndarray,
    err: np.ndarray,
    poses: np.ndarray,
    goal: np.ndarray,
    tcp_idx: int,
    lo: np.ndarray,
    hi: np.ndarray,
    cfg: TerminalConfig,
    checker: SegmentChecker,
) -> np.ndarray | None:
    """The unwound start when the goal's turn would carry the flange joint past a limit
    (``None``: no unwind needed or none found)."""
    # The goal's turn about the flange joint's axis, to first order: only a turn that
    # ends near or past that joint's limit is worth the sampled search (~0.5 ms).
    # (The flange joint's column of the geometric Jacobian's rotation rows: its axis in the
    # base frame.)
    turn = float(err[3:] @ (poses[0, -2, :3, :3] @ robot.chain.axes[-1]))
    if lo[-1] + UNWIND_BAND <= q[-1] + turn <= hi[-1] - UNWIND_BAND:
        return None
    return _unwind_last_joint(robot, q, goal, tcp_idx, lo, hi, cfg, checker)


def _null_space_escape(
    jac: np.ndarray,
    q: np.ndarray,
    q_new: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    cfg: TerminalConfig,
    checker: SegmentChecker,
    rng: np.random.Generator,
) -> np.ndarray | None:
    """A blocked servo step ``q → q_new`` moved along the null space of the (weighted)
    Jacobian ``jac (6, dof)``: the same TCP motion to first order, another arm posture
    (a redundant arm's elbow swings away from the box). ``cfg.escape_samples`` random
    null-space directions of ``step_limit × {0.5, 1, 2}``; the free one (segment from
    ``q`` checked like every step) whose end is farthest from blocking, ``None`` when all
    are blocked or the arm has no redundancy."""
    dof = len(q)
    if cfg.escape_samples == 0 or dof <= jac.shape[0]:
        return None
    pinv = np.linalg.pinv(jac, rcond=1e-4)
    null = np.eye(dof) - pinv @ jac
    dirs = rng.normal(size=(cfg.escape_samples, dof)) @ null.T
    scale = np.abs(dirs).max(axis=1, keepdims=True)
    if float(scale.max()) < 1e-9:
        return None
    dirs = dirs / np.maximum(scale, 1e-12) * cfg.step_limit
    candidates = np.concatenate([q_new + f * dirs for f in (0.5, 1.0, 2.0)])
    candidates = np.clip(candidates, low, high)
    free = checker.segments_free(q, candidates, cfg.check_step)
    if not free.any():
        return None
    # Of the free ones, the smallest null-space move: the posture changes no more than the
    # box demands.
    moves = np.abs(candidates[free] - q_new).max(axis=1)
    return candidates[free][int(np.argmin(moves))]


def _null_space_recenter(
    jac: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    cfg: TerminalConfig,
) -> np.ndarray | None:
    """A step of at most ``step_limit`` along the null space of ``jac (6, dof)`` toward
    the middle of the joint ranges (the TCP stays, to first order), within ``[low, high]``;
    ``None`` when the null space does not move the joints toward the middle."""
    if len(q) <= jac.shape[0]:
        return None
    null = np.eye(len(q)) - np.linalg.pinv(jac, rcond=1e-4) @ jac
    toward = (0.5 * (lower + upper) - q) / (upper - lower)
    dq = null @ toward
    peak = float(np.max(np.abs(dq)))
    if peak < 1e-9 or float(dq @ toward) <= 0:
        return None
    return np.clip(q + dq * (cfg.step_limit / peak), low, high)


def _unwind_last_joint(
    robot: RobotModel,
    q: np.ndarray,
    goal: np.ndarray,
    tcp_idx: int,
    low: np.ndarray,
    high: np.ndarray,
    cfg: TerminalConfig,
    checker: SegmentChecker,
) -> np.ndarray | None:
    """``q`` with the last joint turned the other way round to where the goal wants it
    (module docstring), or ``None`` when that joint's best turn (sampled over ±π, 5°,
    scored by the weighted pose error) already ends inside ``[low, high]``, neither
    ``± 2π`` of it does, or the joint line there is not free."""
    j = len(q) - 1
    offsets = np.linspace(-math.pi, math.pi, 73)
    trial = np.repeat(q[None], len(offsets), axis=0)
    trial[:, j] += offsets
    e_pos, e_rot, _ = pose_residual(robot, trial, goal, tcp_idx)
    cost = (e_pos**2).sum(axis=1) + cfg.orientation_weight**2 * (e_rot**2).sum(axis=1)
    best = float(q[j] + offsets[int(np.argmin(cost))])
    if low[j] <= best <= high[j]:
        return None
    for wrapped in (best - 2.0 * math.pi, best + 2.0 * math.pi):
        if low[j] <= wrapped <= high[j]:
            moved = q.copy()
            moved[j] = wrapped
            if checker.segments_free(q, moved[None], cfg.check_step)[0]:
                return moved
    return None
