"""Re-planning toward a moving goal from the measured joint state (the replanner's core).

The node feeds :class:`Replanner` the measured joint states and goal poses as they arrive
and calls :meth:`Replanner.step` at its fixed rate. Each step answers:

* what to publish: the not-yet-executed part of the current trajectory, re-timed to start
  now, whose first point is the measured state (``None``: publish nothing);
* whether to plan: a :class:`ReplanRequest` (from the measured state, to the latest goal)
  when there is no trajectory yet, the goal moved beyond a tolerance since the trajectory
  was planned, or the measured state deviates from where the trajectory should be. At most
  one request is outstanding; its answer comes back through :meth:`Replanner.on_plan`, so
  planning can run in another thread while the steps keep the rate;
* the status: ``no_state``, ``stale`` (the latest joint state is older than
  ``state_timeout``: stop publishing), ``no_goal``, ``planning``, ``tracking`` or ``hold``
  (the goal could not be planned for: the arm is commanded to stay where it was when
  planning failed; retried once the goal moves or ``retry_period`` passes).

Times are seconds on one monotonic clock, chosen by the caller. Planned trajectories are
at rest at both ends (TOPP-RA), so a re-plan while the arm moves restarts from rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.execution.follower import sample_trajectory
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning.timing import TimedTrajectory

NO_STATE = "no_state"
STALE = "stale"
NO_GOAL = "no_goal"
PLANNING = "planning"
TRACKING = "tracking"
HOLD = "hold"


@dataclass(frozen=True)
class ReplannerConfig:
    """Settings of :class:`Replanner` (the node's ROS parameters build the same dataclass).

    Attributes:
        rate_hz: steps per second (the node's timer; the core only validates it).
        state_timeout: joint states older than this are stale (s).
        goal_position_tolerance: re-plan when the goal moved farther than this (m).
        goal_orientation_tolerance: re-plan when the goal turned more than this (rad).
        deviation_tolerance: re-plan when a measured joint is farther than this from the
            trajectory's position at the same time (rad).
        retry_period: after a failed plan, try the same goal again after this long (s).
    """

    rate_hz: float = 20.0
    state_timeout: float = 0.5
    goal_position_tolerance: float = 0.01
    goal_orientation_tolerance: float = 0.05
    deviation_tolerance: float = 0.1
    retry_period: float = 1.0

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.state_timeout <= 0:
            raise ValueError("ReplannerConfig: rate_hz and state_timeout must be > 0")
        if min(self.goal_position_tolerance, self.goal_orientation_tolerance) < 0:
            raise ValueError("ReplannerConfig: goal tolerances must be >= 0")
        if self.deviation_tolerance <= 0 or self.retry_period <= 0:
            raise ValueError("ReplannerConfig: deviation_tolerance and retry_period must be > 0")


@dataclass(frozen=True)
class ReplanRequest:
    """A plan to run: from ``q_start (dof,)`` to ``base_T_goal (4, 4)``; ``reason`` says why."""

    id: int
    q_start: np.ndarray
    base_T_goal: np.ndarray
    reason: str
    time: float


@dataclass(frozen=True)
class Step:
    """One step's answer: status, what to publish (or ``None``), what to plan (or ``None``)."""

    status: str
    command: TimedTrajectory | None
    request: ReplanRequest | None
    message: str = ""


@dataclass
class _Plan:
    trajectory: TimedTrajectory
    base_T_goal: np.ndarray
    origin: float


def goal_moved(a: np.ndarray, b: np.ndarray, position_tol: float, orientation_tol: float) -> bool:
    """True when poses ``a`` and ``b`` (4, 4) differ by more than either tolerance."""
    if np.linalg.norm(a[:3, 3] - b[:3, 3]) > position_tol:
        return True
    return bool(rotation_angle(a[:3, :3], b[:3, :3]) > orientation_tol)


class Replanner:
    """See the module docstring. ``joint_names (dof,)`` fixes the order of every ``q``."""

    def __init__(self, joint_names: tuple[str, ...], config: ReplannerConfig) -> None:
        self.joint_names = tuple(joint_names)
        self.config = config
        self._q: np.ndarray | None = None
        self._qd: np.ndarray | None = None
        self._state_time = -np.inf
        self._goal: np.ndarray | None = None
        self._plan: _Plan | None = None
        self._pending: ReplanRequest | None = None
        self._failed: tuple[np.ndarray, float, str, np.ndarray] | None = None
        self._next_id = 0
        self.plans = 0
        self.failures = 0

    # -- inputs ----------------------------------------------------------------------
    def on_state(self, q: np.ndarray, qd: np.ndarray | None, t: float) -> None:
        """A measured state ``q (dof,)`` (rad), optional ``qd`` (rad/s), received at ``t``."""
        q = np.asarray(q, dtype=float)
        if q.shape != (len(self.joint_names),):
            raise ValueError(f"Replanner: state must be ({len(self.joint_names)},)")
        self._q = q
        self._qd = None if qd is None else np.asarray(qd, dtype=float)
        self._state_time = t

    def on_goal(self, base_T_goal: np.ndarray, t: float) -> None:
        """A new goal TCP pose ``(4, 4)`` in the base frame, received at ``t``."""
        del t
        self._goal = np.array(base_T_goal, dtype=float)

    def on_plan(
        self,
        request: ReplanRequest,
        trajectory: TimedTrajectory | None,
        message: str,
        now: float,
    ) -> None:
        """The answer to ``request``: a trajectory starting at ``now``, or ``None`` + why."""
        if self._pending is None or request.id != self._pending.id:
            return
        self._pending = None
        if trajectory is None:
            self.failures += 1
            hold = self._q.copy() if self._q is not None else request.q_start
            self._failed = (request.base_T_goal, now, message, hold)
            self._plan = None
            return
        self.plans += 1
        self._failed = None
        self._plan = _Plan(trajectory, request.base_T_goal, now)

    # -- the step ----------------------------------------------------------------------
    def expected(self, now: float) -> np.ndarray | None:
        """Where the current trajectory puts the arm at ``now`` (``None`` without one)."""
        plan = self._plan
        if plan is None:
            return None
        traj = plan.trajectory
        return sample_trajectory(traj.times, traj.positions, traj.velocities, now - plan.origin)[0]

    def _reason(self, now: float) -> str | None:
        cfg, goal = self.config, self._goal
        if self._failed is not None:
            failed_goal, at, _, _ = self._failed
            moved = goal_moved(
                goal, failed_goal, cfg.goal_position_tolerance, cfg.goal_orientation_tolerance
            )
            if moved:
                return "goal moved since the failed plan"
            if now - at >= cfg.retry_period:
                return "retry"
            return None
        if self._plan is None:
            return "no trajectory"
        if goal_moved(
            goal,
            self._plan.base_T_goal,
            cfg.goal_position_tolerance,
            cfg.goal_orientation_tolerance,
        ):
            return "goal moved"
        deviation = float(np.max(np.abs(self._q - self.expected(now))))
        if deviation > cfg.deviation_tolerance:
            return f"deviation {deviation:.3f} rad"
        return None

    def command(self, now: float) -> TimedTrajectory | None:
        """The rest of the current trajectory from ``now``, first point = measured state."""
        plan, q = self._plan, self._q
        if plan is None or q is None:
            return None
        traj = plan.trajectory
        elapsed = now - plan.origin
        keep = traj.times > elapsed + 1e-3
        qd = self._qd
        if qd is None or qd.shape != q.shape:
            qd = sample_trajectory(traj.times, traj.positions, traj.velocities, elapsed)[1]
        dof = len(self.joint_names)
        return TimedTrajectory(
            joint_names=self.joint_names,
            times=np.concatenate([[0.0], traj.times[keep] - elapsed]),
            positions=np.vstack([q, traj.positions[keep]]),
            velocities=np.vstack([qd, traj.velocities[keep]]),
            accelerations=np.vstack([np.zeros(dof), traj.accelerations[keep]]),
        )

    def step(self, now: float) -> Step:
        """Decide what to publish and whether to plan at time ``now``."""
        if self._q is None:
            return Step(NO_STATE, None, None, "no joint state received yet")
        age = now - self._state_time
        if age > self.config.state_timeout:
            return Step(
                STALE,
                None,
                None,
                f"latest joint state is {age:.2f} s old (timeout {self.config.state_timeout} s)",
            )
        if self._goal is None:
            return Step(NO_GOAL, None, None, "no goal received yet")
        request = None
        reason = None if self._pending is not None else self._reason(now)
        if reason is not None:
            self._next_id += 1
            request = ReplanRequest(self._next_id, self._q.copy(), self._goal.copy(), reason, now)
            self._pending = request
        if self._failed is not None:
            _, _, message, hold = self._failed
            dof = len(self.joint_names)
            zeros = np.zeros((1, dof))
            hold_cmd = TimedTrajectory(self.joint_names, np.zeros(1), hold[None], zeros, zeros)
            return Step(HOLD, hold_cmd, request, message)
        command = self.command(now)
        if command is None:
            return Step(PLANNING, None, request, "waiting for the first plan")
        return Step(TRACKING, command, request, reason or "")
