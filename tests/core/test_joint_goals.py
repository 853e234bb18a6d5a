"""Joint-space goals (``PlanningRequest.q_goal``): validation codes, the joint servo after the
learned stages, the direct joint line, RRTConnect to the goal configuration, and
``urplanner bench joint-goals``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from urplanner_core.agents.policy import load_policy
from urplanner_core.cli import main
from urplanner_core.env.segments import SegmentChecker
from urplanner_core.env.space import in_collision
from urplanner_core.planning import errors
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.planning.joint_servo import joint_servo
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.planning.stages.servo import JOINT_LINE_NAME
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene
from urplanner_core.verify import check_path

REPO = Path(__file__).resolve().parents[2]
MBM = REPO.parent / "shared" / "data" / "motionbenchmaker"
needs_mbm = pytest.mark.skipif(
    not MBM.is_dir(), reason=f"MotionBenchMaker data not found at {MBM} (../shared missing)"
)


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def policies():
    return {"default": load_policy(models_dir() / "policies" / "default.pt")}


@pytest.fixture(scope="module")
def service(scene, policies):
    pipeline = PlanningPipeline(scene, policies)
    pipeline.warm_up()
    return pipeline


@pytest.fixture(scope="module")
def learned(scene, policies):
    return learned_pipeline(scene, policies)


@pytest.fixture(scope="module")
def reachable(scene, learned):
    """A goal configuration the policy reaches: the end of a learned answer to the target
    region's centre (its TCP pose is where the rollouts go)."""
    region = scene.target_region
    goal = scene.goal_in_base(region.center, region.rotation)
    response = learned.plan(PlanningRequest(goal, scene.start_configuration))
    assert response.success and not response.used_fallback, response.message
    return response.path.positions[-1].copy()


def assert_on_goal(scene, response, q_start, q_goal):
    """A verified answer that starts at ``q_start`` and ends on ``q_goal``."""
    assert response.success, response.message
    traj = response.trajectory
    np.testing.assert_array_equal(traj.positions[0], q_start)
    assert np.abs(traj.positions[-1] - q_goal).max() <= 1e-6
    assert np.abs(response.path.positions[-1] - q_goal).max() <= 1e-6
    np.testing.assert_array_equal(traj.velocities[-1], 0.0)
    assert np.all(scene.robot.within_limits(traj.positions))
    exact = check_path(scene, traj.positions, 0.01)
    assert exact.min_distance > 0.0 and response.min_clearance > 0.0
    assert response.position_error <= 1e-9 and response.orientation_error <= 1e-6


# -- validation ----------------------------------------------------------------------------


def test_joint_goal_in_collision_is_goal_in_collision(scene, service):
    q_goal = scene.start_configuration.copy()
    q_goal[1], q_goal[3] = 1.7, -0.3  # shoulder forward and down: through the table
    assert check_path(scene, q_goal[None]).min_distance <= 0.0
    response = service.plan(PlanningRequest(None, scene.start_configuration, q_goal=q_goal))
    assert response.error_code == errors.GOAL_IN_COLLISION
    assert "goal configuration" in response.message and "exact clearance" in response.message
    assert "inside obstacle '" in response.message  # the segment and the box named
    assert response.trajectory is None and not response.attempts


def test_joint_goal_within_the_margin_is_goal_in_collision(scene, service):
    """Out of contact but inside the boxes expanded by a_r + a_o: refused too, with its
    clearance (the first configuration on the line into the table that the parameterized
    check refuses)."""
    q0 = scene.start_configuration
    q_hit = q0.copy()
    q_hit[1], q_hit[3] = 1.7, -0.3
    lo, hi = 0.0, 1.0  # free at lo, in the expanded boxes at hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if in_collision(scene, (q0 + mid * (q_hit - q0))[None])[0]:
            hi = mid
        else:
            lo = mid
    q_goal = q0 + hi * (q_hit - q0)
    distance = check_path(scene, q_goal[None]).min_distance
    assert distance > 0.0  # no contact: only the safety margin refuses it
    response = service.plan(PlanningRequest(None, q0, q_goal=q_goal))
    assert response.error_code == errors.GOAL_IN_COLLISION
    assert "expanded by a_r + a_o" in response.message
    assert f"(exact clearance {distance:.4f} m)" in response.message


def _bad_goals(scene):
    robot = scene.robot
    q = scene.start_configuration
    above = q.copy()
    above[3] = robot.upper[3] + 0.2
    nan = q.copy()
    nan[5] = np.nan
    return {
        "outside its limits": (above, robot.joint_names[3], "outside its limits"),
        "NaN": (nan, robot.joint_names[5], "not a finite number"),
        "wrong length": (q[:6], robot.joint_names[6], "7 joint positions"),
        "inf": (np.full(robot.dof, np.inf), robot.joint_names[0], "not a finite number"),
    }


@pytest.mark.parametrize("case", ["outside its limits", "NaN", "wrong length", "inf"])
def test_invalid_joint_goal_is_invalid_goal_constraints(scene, service, case):
    q_goal, joint, text = _bad_goals(scene)[case]
    response = service.plan(PlanningRequest(None, scene.start_configuration, q_goal=q_goal))
    assert response.error_code == errors.INVALID_GOAL_CONSTRAINTS, response.message
    assert joint in response.message and text in response.message
    if case == "outside its limits":
        assert f"{scene.robot.upper[3]:.4f}" in response.message


def test_a_request_without_any_goal_is_invalid(scene, service):
    response = service.plan(PlanningRequest(None, scene.start_configuration))
    assert response.error_code == errors.INVALID_GOAL_CONSTRAINTS
    assert "no goal" in response.message


def test_the_goal_pose_of_a_joint_goal_is_ignored(scene, service, reachable):
    """With ``q_goal`` set, ``base_T_goal`` (here a pose inside the table) is not planned to."""
    table = np.eye(4)
    table[:3, 3] = [0.35, 0.2, -0.03]
    request = PlanningRequest(table, scene.start_configuration, q_goal=reachable)
    assert_on_goal(scene, service.plan(request), scene.start_configuration, reachable)


# -- planning ------------------------------------------------------------------------------


def test_service_answers_a_free_joint_goal_on_it(scene, service, reachable):
    request = PlanningRequest(None, scene.start_configuration, q_goal=reachable)
    response = service.plan(request, np.random.default_rng(0))
    assert_on_goal(scene, response, scene.start_configuration, reachable)
    assert "joint servo" in response.attempts[-1], response.attempts


def test_learned_pipeline_answers_a_reachable_joint_goal_without_the_fallback(
    scene, learned, reachable
):
    """Fallback off: a policy rollout toward the goal's TCP pose, then the joint servo."""
    request = PlanningRequest(None, scene.start_configuration, q_goal=reachable)
    response = learned.plan(request, np.random.default_rng(0))
    assert_on_goal(scene, response, scene.start_configuration, reachable)
    assert not response.used_fallback and response.policy_used == "default"
    assert response.attempts[-1].startswith("urplanner:default")
    assert "joint servo from" in response.attempts[-1]


def test_direct_joint_line_answers_without_a_policy(scene):
    """No policy: the servo stage's direct joint line answers a goal it reaches, before the
    fallback."""
    q0 = scene.start_configuration
    q_goal = q0 + np.array([0.2, -0.1, 0.0, 0.15, 0.0, 0.1, 0.3])
    pipeline = PlanningPipeline(scene, None)
    response = pipeline.plan(PlanningRequest(None, q0, q_goal=q_goal))
    assert_on_goal(scene, response, q0, q_goal)
    assert not response.used_fallback and response.policy_used == JOINT_LINE_NAME
    assert response.attempts[-1].startswith(f"{JOINT_LINE_NAME}: verified (joint servo")


def test_fallback_is_rrtconnect_to_the_goal_configuration(scene, reachable):
    """The fallback alone (no policy, no optional stage): OMPL RRTConnect straight to the
    goal configuration, no IK, through the timing and the exact check."""
    pipeline = PlanningPipeline(scene, None, PipelineConfig(stages=()))
    request = PlanningRequest(None, scene.start_configuration, q_goal=reachable)
    response = pipeline.plan(request, np.random.default_rng(1))
    assert_on_goal(scene, response, scene.start_configuration, reachable)
    assert response.used_fallback and response.policy_used == "rrtconnect"
    assert response.attempts[-1].startswith("rrtconnect: verified")


def test_fallback_off_without_a_free_line_fails_with_the_reasons(scene):
    """No policy, the fallback off and the direct line blocked: PLANNING_FAILED, the joint
    line's refusal named."""
    q0 = scene.start_configuration.copy()
    q_goal = q0.copy()
    q_goal[0] = q0[0] + 2.5  # swing the arm around, through the bins
    checker = SegmentChecker(scene)
    if checker.segments_free(q0, q_goal[None], 0.01)[0] or checker.collides(q_goal[None])[0]:
        pytest.skip("the swing is free (or ends in collision) in this scene")
    pipeline = PlanningPipeline(scene, None, replace(PipelineConfig(), fallback=False))
    response = pipeline.plan(PlanningRequest(None, q0, q_goal=q_goal))
    assert response.error_code == errors.PLANNING_FAILED
    assert any(a.startswith(f"{JOINT_LINE_NAME}: joint servo refused") for a in response.attempts)


def test_joint_servo_joins_the_end_or_refuses_another_branch(scene):
    checker = SegmentChecker(scene)
    q0 = scene.start_configuration
    q_goal = q0 + np.array([0.3, -0.1, 0.0, 0.2, 0.0, 0.1, 0.2])
    near = np.vstack([q0, q0 + 0.5 * (q_goal - q0), q0 + 0.9 * (q_goal - q0)])
    result = joint_servo(checker, near, q_goal, 0.01, 0.05)
    assert result.reached and result.joined == 2 and "its end" in result.message
    assert np.array_equal(result.path[-1], q_goal)
    np.testing.assert_array_equal(result.path[:3], near)
    assert np.abs(np.diff(result.path[2:], axis=0)).max() <= 0.05 + 1e-12
    # A path that went away from the goal configuration while the direct line is free:
    # refused, so the direct joint line answers under its own name.
    away = np.vstack([q0, q0 - 0.3 * (q_goal - q0)])
    refused = joint_servo(checker, away, q_goal, 0.01, 0.05)
    assert not refused.reached and "another arm branch" in refused.message
    # The start alone is the direct joint line.
    direct = joint_servo(checker, q0[None], q_goal, 0.01, 0.05)
    assert direct.reached and direct.joined == 0 and "the start" in direct.message


def test_joint_servo_swivels_the_elbow_onto_the_goal_configuration(scene, reachable):
    """A goal configuration on the same self-motion as the path's end (same TCP pose, the
    elbow swivelled): the servo moves the arm along it, the TCP held, before its line."""
    robot = scene.robot
    seed = reachable.copy()
    seed[2] += 0.6
    ik = solve_ik(
        robot,
        robot.tcp_pose(reachable),
        np.random.default_rng(0),
        seed,
        IKConfig(seeds=1),
        in_collision=lambda q: in_collision(scene, q),
    )
    q_goal = ik.best_free
    assert q_goal is not None and np.linalg.norm(q_goal - reachable) > 0.3
    path = np.vstack([scene.start_configuration, reachable])
    # ``progress`` this small: the end's own line is too long, the self-motion must run.
    result = joint_servo(SegmentChecker(scene), path, q_goal, 0.01, 0.05, progress=0.02)
    assert result.reached and result.self_motion > 0, result.message
    assert "self-motion steps (TCP held)" in result.message
    swivel = result.path[2 : 2 + result.self_motion]
    drift = np.linalg.norm(
        robot.tcp_pose(swivel)[:, :3, 3] - robot.tcp_pose(q_goal)[:3, 3], axis=1
    )
    assert drift.max() < 5e-3
    assert np.array_equal(result.path[-1], q_goal)
    assert SegmentChecker(scene).segments_free(result.path[-2], q_goal[None], 0.01)[0]


# -- the bench -----------------------------------------------------------------------------


@needs_mbm
def test_bench_joint_goals_on_one_problem(tmp_path, capsys):
    out, record = tmp_path / "bench.md", tmp_path / "bench.json"
    argv = ["bench", "joint-goals", "--data", str(MBM), "--datasets", "bookshelf_small_panda"]
    argv += ["--problems", "1", "--out", str(out), "--json", str(record)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| Dataset | Problems | Skipped |" in printed
    assert "| bookshelf_small_panda | 1 | 0 | 1 (1) |" in printed
    assert "<!-- begin joint-goals -->" in out.read_text()
    data = json.loads(record.read_text())
    (query,) = data["queries"]
    assert query["scene"] == "bookshelf_small_0001" and query["policy"] == "bookshelf_small_0001"
    for label in ("service", "rrtconnect"):
        assert query[label]["success"] and query[label]["joint_gap"] <= 1e-6
        assert query[label]["min_clearance"] > 0.0
    row = data["datasets"][0]
    assert row["queries"] == 1 and sum(row["answered_by"].values()) == 1


@needs_mbm
def test_bench_joint_goals_reports_a_refused_goal_as_skipped(tmp_path, capsys):
    """The grasp itself (the hand around the can) is in collision: counted and listed as
    skipped with the service's reason, not dropped."""
    argv = ["bench", "joint-goals", "--data", str(MBM), "--datasets", "bookshelf_small_panda"]
    argv += ["--problems", "1", "--goal", "grasp", "--safety-offsets", "0.05"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| bookshelf_small_panda | 1 | 1 | 0 (0) |" in printed
    assert "Skipped:" in printed
    (line,) = [x for x in printed.splitlines() if x.startswith("- bookshelf_small_0001: ")]
    assert "refused at a_o = 0.05 m with the 0.1 × 0.1 × 0 m region and the point region" in line
    assert "goal configuration in collision" in line and "exact clearance" in line
