"""Trajectory follower (fake arm) and the replanner's decisions, without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.execution.follower import TrajectoryFollower, sample_trajectory
from urplanner_core.execution.goals import basket_goal, region_goals
from urplanner_core.execution.replanner import (
    HOLD,
    NO_GOAL,
    NO_STATE,
    PLANNING,
    STALE,
    TRACKING,
    Replanner,
    ReplannerConfig,
)
from urplanner_core.planning.timing import TimedTrajectory
from urplanner_core.scene.scene import load_scene

JOINTS = ("a", "b")


def _traj(q0, q1, duration=1.0, n=11):
    t = np.linspace(0.0, duration, n)
    s = t / duration
    pos = q0 + (3 * s**2 - 2 * s**3)[:, None] * (np.asarray(q1) - q0)
    vel = ((6 * s - 6 * s**2) / duration)[:, None] * (np.asarray(q1) - q0)
    return TimedTrajectory(JOINTS, t, pos, vel, np.zeros_like(pos))


def test_sample_hermite_hits_points_and_clamps():
    tr = _traj(np.zeros(2), np.ones(2))
    for i in (0, 3, 10):
        q, _ = sample_trajectory(tr.times, tr.positions, tr.velocities, tr.times[i])
        assert q == pytest.approx(tr.positions[i])
    q, qd = sample_trajectory(tr.times, tr.positions, None, 5.0)
    assert q == pytest.approx([1.0, 1.0]) and qd == pytest.approx([0.0, 0.0])


def test_follower_replaces_and_reorders():
    arm = TrajectoryFollower(JOINTS, np.zeros(2))
    tr = _traj(np.zeros(2), np.array([1.0, 2.0]))
    arm.command(["b", "a"], tr.times, tr.positions[:, ::-1], tr.velocities[:, ::-1], 10.0, 10.0)
    assert arm.state(10.5)[0] == pytest.approx([0.5, 1.0])
    assert arm.state(12.0)[0] == pytest.approx([1.0, 2.0]) and arm.done(12.0)
    # A first point later than 0 is reached from the current state.
    arm.command(list(JOINTS), np.array([1.0]), np.array([[0.0, 0.0]]), None, 20.0, 20.0)
    assert arm.state(20.5)[0] == pytest.approx([0.5, 1.0])
    with pytest.raises(ValueError, match="lacks joints"):
        arm.command(["a"], np.array([0.0]), np.zeros((1, 1)), None, 0.0, 0.0)


def test_replanner_decisions():
    cfg = ReplannerConfig(state_timeout=0.5, goal_position_tolerance=0.01, retry_period=1.0)
    core = Replanner(JOINTS, cfg)
    assert core.step(0.0).status == NO_STATE
    core.on_state(np.zeros(2), None, 0.0)
    assert core.step(0.1).status == NO_GOAL
    goal = np.eye(4)
    core.on_goal(goal, 0.1)
    step = core.step(0.2)
    assert step.status == PLANNING and step.request.reason == "no trajectory"
    assert core.step(0.25).request is None  # one request outstanding
    core.on_plan(step.request, _traj(np.zeros(2), np.ones(2)), "", 0.3)
    core.on_state(np.zeros(2), None, 0.3)
    step = core.step(0.3)
    assert step.status == TRACKING and step.request is None
    assert step.command.positions[0] == pytest.approx([0.0, 0.0])
    # Halfway: the command is the rest, re-timed from now, first point = measured state.
    measured = np.array([0.49, 0.51])
    core.on_state(measured, None, 0.8)
    cmd = core.step(0.8).command
    assert cmd.times[0] == 0.0 and cmd.duration == pytest.approx(0.5)
    assert cmd.positions[0] == pytest.approx(measured) and len(cmd) == 6
    # The goal moves beyond the tolerance: re-plan.
    moved = goal.copy()
    moved[0, 3] = 0.05
    core.on_goal(moved, 0.8)
    assert core.step(0.81).request.reason == "goal moved"
    # Stale state: nothing to publish.
    assert core.step(2.0).status == STALE and core.step(2.0).command is None


def test_replanner_deviation_hold_and_retry():
    core = Replanner(JOINTS, ReplannerConfig(deviation_tolerance=0.1, retry_period=1.0))
    core.on_state(np.zeros(2), None, 0.0)
    core.on_goal(np.eye(4), 0.0)
    req = core.step(0.0).request
    core.on_plan(req, _traj(np.zeros(2), np.ones(2)), "", 0.0)
    core.on_state(np.array([0.0, 0.3]), None, 0.1)
    req = core.step(0.1).request
    assert req.reason.startswith("deviation")
    core.on_plan(req, None, "NO_IK_SOLUTION: out of reach", 0.2)
    step = core.step(0.3)
    assert step.status == HOLD and step.message.startswith("NO_IK_SOLUTION")
    assert len(step.command) == 1 and step.command.positions[0] == pytest.approx([0.0, 0.3])
    assert step.request is None
    core.on_state(np.array([0.0, 0.3]), None, 1.2)
    assert core.step(1.25).request.reason == "retry"
    with pytest.raises(ValueError):
        ReplannerConfig(rate_hz=0)


def test_demo_goals_in_region():
    scene = load_scene("default")
    goals = region_goals(scene, 10, seed=1)
    region = scene.target_region
    world = scene.world_T_base @ goals
    assert goals.shape == (10, 4, 4)
    assert np.all(np.abs(world[:, :3, 3] - region.center) <= region.size / 2 + 1e-9)
    # Only feasible goals (a collision-free configuration reaches each); the draws without
    # the filter are the region's plain samples.
    from urplanner_core.evaluation.workcell import Feasibility

    check = Feasibility(scene)
    assert all(check(g, np.random.default_rng(0)) for g in goals)
    plain = region_goals(scene, 10, seed=1, feasible=False)
    assert plain.shape == (10, 4, 4)
    with pytest.raises(ValueError, match="n must be >= 1"):
        region_goals(scene, 0)
    a, b = basket_goal(scene, 0.0), basket_goal(scene, 3.0, period=12.0)
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) > 0.05
