"""The action server's execution monitor and stop trajectory, and the follower's future
stamps, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.execution.follower import TrajectoryFollower, sample_trajectory
from urplanner_core.execution.monitor import (
    EXECUTING,
    GOAL_TOLERANCE_VIOLATED,
    MIN_STOP_DURATION,
    PATH_TOLERANCE_VIOLATED,
    SUCCEEDED,
    ExecutionMonitor,
    Tolerances,
    stop_trajectory,
)

JOINTS = ("a", "b")
Q0, Q1 = np.zeros(2), np.array([1.0, -0.5])


def _traj(q0=Q0, q1=Q1, duration=2.0, n=21):
    t = np.linspace(0.0, duration, n)
    s = t / duration
    pos = q0 + (3 * s**2 - 2 * s**3)[:, None] * (q1 - q0)
    vel = ((6 * s - 6 * s**2) / duration)[:, None] * (q1 - q0)
    return t, pos, vel


def test_on_path_then_settled_succeeds():
    monitor = ExecutionMonitor(*_traj(), Tolerances(path_tolerance=0.05, goal_tolerance=0.01))
    q, _ = monitor.desired(0.7)
    check = monitor.check(0.7, q + 0.02)
    assert check.status == EXECUTING and check.deviation == pytest.approx(0.02)
    assert check.time_left == pytest.approx(1.3)
    assert monitor.check(2.1, Q1 + 0.005, np.zeros(2)).status == SUCCEEDED
    # At the end but still moving: not yet done.
    assert monitor.check(2.1, Q1, np.array([0.5, 0.0])).status == EXECUTING


def test_path_and_goal_violations_say_why():
    tol = Tolerances(path_tolerance=0.05, goal_tolerance=0.01, goal_time_tolerance=0.5)
    monitor = ExecutionMonitor(*_traj(), tol)
    q, _ = monitor.desired(1.0)
    off = monitor.check(1.0, q + np.array([0.0, 0.06]))
    assert off.status == PATH_TOLERANCE_VIOLATED and "path tolerance 0.05" in off.message
    assert monitor.check(2.4, Q1 + 0.1).status == EXECUTING  # within goal_time_tolerance
    late = monitor.check(2.6, Q1 + 0.1)
    assert late.status == GOAL_TOLERANCE_VIOLATED and "goal tolerance 0.01" in late.message
    # path_tolerance 0 = unchecked
    loose = ExecutionMonitor(*_traj(), Tolerances(path_tolerance=0.0))
    assert loose.check(1.0, q + 5.0).status == EXECUTING


def test_bad_tolerances_and_times_are_refused():
    with pytest.raises(ValueError, match="goal_tolerance"):
        Tolerances(goal_tolerance=0.0)
    with pytest.raises(ValueError, match="path_tolerance"):
        Tolerances(path_tolerance=-1.0)
    t, pos, vel = _traj()
    with pytest.raises(ValueError, match="increasing"):
        ExecutionMonitor(t[::-1], pos, vel, Tolerances())


def test_stop_trajectory_brakes_within_the_limits_to_rest():
    q, qd = np.array([0.3, -0.2]), np.array([0.8, -0.2])
    decel = np.array([2.0, 4.0])
    times, pos, vel = stop_trajectory(q, qd, decel)
    assert times[-1] == pytest.approx(0.4)  # joint a: 0.8 / 2.0, the slowest to brake
    assert np.allclose(pos[0], q) and np.allclose(vel[0], qd) and np.allclose(vel[-1], 0.0)
    accel = np.diff(vel, axis=0) / np.diff(times)[:, None]
    assert np.all(np.abs(accel) <= decel + 1e-9)
    # The braking distance of constant deceleration, v T / 2, and no turning back.
    assert np.allclose(pos[-1], q + qd * times[-1] / 2)
    assert np.all(np.diff(pos[:, 0]) >= 0) and np.all(np.diff(pos[:, 1]) <= 0)
    # Sampled as the controller samples it (cubic Hermite) it stays on the parabola.
    mid, _ = sample_trajectory(times, pos, vel, 0.13)
    assert np.allclose(mid, q + qd * 0.13 - 0.5 * (qd / 0.4) * 0.13**2)
    at_rest = stop_trajectory(q, np.zeros(2), decel)
    assert at_rest[0][-1] == MIN_STOP_DURATION and np.allclose(at_rest[1], q)
    with pytest.raises(ValueError, match="> 0"):
        stop_trajectory(q, qd, np.array([1.0, 0.0]))


def test_a_future_stamped_command_lets_the_current_one_run_until_its_start():
    follower = TrajectoryFollower(JOINTS, Q0)
    t, pos, vel = _traj()
    follower.command(list(JOINTS), t, pos, vel, start=10.0, now=10.0)
    q_mid, _ = follower.state(11.0)
    later = np.array([q_mid + 0.1, q_mid + 0.2])
    follower.command(list(JOINTS), np.array([0.0, 1.0]), later, None, start=11.5, now=11.0)
    # Until 11.5 the first trajectory continues (not frozen at 11.0's state) ...
    assert np.allclose(follower.state(11.25)[0], sample_trajectory(t, pos, vel, 1.25)[0])
    # ... then the new one runs.
    assert np.allclose(follower.state(12.0)[0], q_mid + 0.15)
    # Without a trajectory in progress, the arm holds where it is until the start.
    idle = TrajectoryFollower(JOINTS, Q0)
    idle.command(list(JOINTS), np.array([0.0, 1.0]), np.array([Q0, Q1]), None, 5.0, 4.0)
    assert np.allclose(idle.state(4.5)[0], Q0)
