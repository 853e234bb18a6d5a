"""Watching a trajectory's execution, and stopping an arm smoothly: the action server's logic.

:class:`ExecutionMonitor` compares measured joint states with the trajectory the arm was
sent, as ros2_control's ``joint_trajectory_controller`` does with its tolerances: while the
trajectory runs, every joint must stay within ``path_tolerance`` of the desired position at
the measurement's time; after its last point the arm must come within ``goal_tolerance`` of
it (and below ``stopped_velocity_tolerance``) before ``goal_time_tolerance`` has passed.
Times are the controller's: seconds since the trajectory's start stamp, taken from the
measurements' stamps, so a late message does not count as a deviation.

:func:`stop_trajectory` is the decelerating trajectory sent on a cancel: every joint
brakes at a constant rate from its current velocity, all reaching zero together after
``T = max_j |q̇_j| / a_j`` (``a_j`` the joint's allowed deceleration), the shortest stop
within the limits for the slowest-braking joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.execution.follower import sample_trajectory

EXECUTING = "executing"
SUCCEEDED = "succeeded"
PATH_TOLERANCE_VIOLATED = "path_tolerance_violated"
GOAL_TOLERANCE_VIOLATED = "goal_tolerance_violated"

#: Shortest stop trajectory (s): an arm at rest still gets a two-point "hold here" command.
MIN_STOP_DURATION = 0.02


@dataclass(frozen=True)
class Tolerances:
    """Execution tolerances (joint_trajectory_controller's ``constraints``).

    Attributes:
        path_tolerance: largest joint deviation from the desired position while the
            trajectory runs (rad; 0 = not checked).
        goal_tolerance: largest joint deviation from the last point at the end (rad).
        stopped_velocity_tolerance: largest joint speed that counts as stopped (rad/s).
        goal_time_tolerance: seconds after the trajectory's end to meet the goal tolerance.
    """

    path_tolerance: float = 0.1
    goal_tolerance: float = 0.01
    stopped_velocity_tolerance: float = 0.05
    goal_time_tolerance: float = 2.0

    def __post_init__(self) -> None:
        for name in ("path_tolerance", "stopped_velocity_tolerance", "goal_time_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"Tolerances: {name} must be >= 0, got {getattr(self, name)}")
        if not self.goal_tolerance > 0:
            raise ValueError(f"Tolerances: goal_tolerance must be > 0, got {self.goal_tolerance}")


@dataclass(frozen=True)
class Check:
    """One measurement judged: ``status`` (one of the module constants), the largest joint
    deviation from the desired position (rad), seconds of trajectory left, and why."""

    status: str
    deviation: float
    time_left: float
    message: str = ""


class ExecutionMonitor:
    """Judges measured states against one trajectory (see the module docs).

    Args:
        times: ``(N,)`` time_from_start of the points (s, strictly increasing).
        positions: ``(N, dof)``; velocities: ``(N, dof)`` or ``None`` (linear then).
        tolerances: the limits.
    """

    def __init__(
        self,
        times: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray | None,
        tolerances: Tolerances,
    ) -> None:
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.velocities = None if velocities is None else np.asarray(velocities, dtype=float)
        if self.times.ndim != 1 or len(self.times) == 0 or np.any(np.diff(self.times) <= 0):
            raise ValueError("ExecutionMonitor: times must be strictly increasing")
        if self.positions.shape[0] != len(self.times):
            raise ValueError("ExecutionMonitor: one position row per time")
        self.tolerances = tolerances
        self.duration = float(self.times[-1])

    def desired(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``q, q̇ (dof,)`` the trajectory prescribes ``t`` s after its start."""
        return sample_trajectory(self.times, self.positions, self.velocities, t)

    def check(self, t: float, q: np.ndarray, qd: np.ndarray | None = None) -> Check:
        """Judge the state ``q`` (and ``qd``, if measured) measured ``t`` s after the start."""
        tol = self.tolerances
        q = np.asarray(q, dtype=float)
        left = max(0.0, self.duration - t)
        if t < self.duration:
            deviation = float(np.max(np.abs(q - self.desired(t)[0])))
            if tol.path_tolerance > 0 and deviation > tol.path_tolerance:
                return Check(
                    PATH_TOLERANCE_VIOLATED,
                    deviation,
                    left,
                    f"joint deviation {deviation:.4f} rad at t = {t:.2f} s exceeds the path "
                    f"tolerance {tol.path_tolerance:g} rad",
                )
            return Check(EXECUTING, deviation, left)
        deviation = float(np.max(np.abs(q - self.positions[-1])))
        speed = 0.0 if qd is None else float(np.max(np.abs(qd)))
        if deviation <= tol.goal_tolerance and speed <= tol.stopped_velocity_tolerance:
            return Check(SUCCEEDED, deviation, 0.0)
        if t > self.duration + tol.goal_time_tolerance:
            return Check(
                GOAL_TOLERANCE_VIOLATED,
                deviation,
                0.0,
                f"{tol.goal_time_tolerance:g} s after the trajectory's end the arm is "
                f"{deviation:.4f} rad from its last point (goal tolerance "
                f"{tol.goal_tolerance:g} rad), speed {speed:.3f} rad/s",
            )
        return Check(EXECUTING, deviation, 0.0)


def stop_trajectory(
    q: np.ndarray, qd: np.ndarray, deceleration: np.ndarray, points: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``times (P,), positions (P, dof), velocities (P, dof)`` braking from ``q, qd`` to rest.

    Every joint decelerates at a constant rate, all stopping at ``T = max_j |qd_j| /
    deceleration_j`` (at least :data:`MIN_STOP_DURATION`), so no joint exceeds its
    ``deceleration (dof,)`` (rad/s², > 0). The first point is ``q, qd`` at t = 0.
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    deceleration = np.asarray(deceleration, dtype=float)
    if np.any(deceleration <= 0):
        raise ValueError("stop_trajectory: decelerations must be > 0")
    duration = max(float(np.max(np.abs(qd) / deceleration)), MIN_STOP_DURATION)
    rate = qd / duration
    times = np.linspace(0.0, duration, max(2, points))
    positions = q + np.outer(times, qd) - 0.5 * np.outer(times**2, rate)
    velocities = qd - np.outer(times, rate)
    velocities[-1] = 0.0
    return times, positions, velocities
