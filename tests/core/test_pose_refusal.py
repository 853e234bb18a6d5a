"""The pose rule: a goal whose pose alone puts the hand in an obstacle is refused at once.

The segments rigid in the TCP frame sit where the goal pose puts them in every
configuration that reaches it, so the service refuses such a goal (GOAL_IN_COLLISION)
before any stage runs, and IK confirms that no collision-free configuration reaches it.
"""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.env.space import in_collision
from urplanner_core.geometry.boxes import Boxes, matrix_to_quat_xyzw
from urplanner_core.planning import errors
from urplanner_core.planning.ik import solve_ik
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.scene.scene import Scene, load_scene, scene_with_obstacles

#: A goal configuration away from the default scene's start (joint 1 turned by 0.6 rad).
TURN = np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def _goal() -> tuple[Scene, np.ndarray, np.ndarray]:
    """The default scene, a goal configuration and its TCP pose (base frame)."""
    scene = load_scene("default")
    q_goal = scene.start_configuration + TURN
    return scene, q_goal, scene.robot.tcp_pose(q_goal)


def _box_behind_hand(scene: Scene, base_T_goal: np.ndarray, depth: float) -> Scene:
    """``scene`` with one small box behind the hand of the goal pose, aligned with the TCP
    frame, whose expanded box the hand's rearmost rigid point enters by ``depth`` (m)."""
    robot = scene.robot
    assert scene.segment_pad is None  # one radius: every segment expands a box equally
    fixed, tcp_p = robot.tcp_fixed_points()
    rear = tcp_p[fixed][np.argmin(tcp_p[fixed][:, 2])]  # the point farthest back along z
    half = 0.01
    margin = robot.max_radius + scene.safety_offset
    centre_tcp = np.array([rear[0], rear[1], rear[2] - (half + margin) + depth])
    world_T_goal = scene.world_T_base @ base_T_goal
    centre = world_T_goal[:3, :3] @ centre_tcp + world_T_goal[:3, 3]
    quat = matrix_to_quat_xyzw(world_T_goal[:3, :3])
    box = Boxes.from_center_size(
        ["behind_hand"], centre[None], np.full((1, 3), 2 * half), quat[None]
    )
    return scene_with_obstacles(scene, box, name="behind_hand")


def test_the_points_rigid_in_the_tcp_frame_are_found_and_placed_by_the_pose():
    robot = load_scene("default").robot
    fixed, tcp_p = robot.tcp_fixed_points()
    assert 3 <= fixed.sum() < len(fixed)
    assert not fixed[robot.segment_joint <= 1].any()  # nothing on the base or joint 1 is
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper, (5, robot.dof))
    p_start, p_end, tcp = robot.segment_points(q)
    points = np.stack([p_start, p_end], axis=2).reshape(len(q), -1, 3)
    placed = np.einsum("bij,kj->bki", tcp[:, :3, :3], tcp_p) + tcp[:, None, :3, 3]
    np.testing.assert_allclose(placed[:, fixed], points[:, fixed], atol=1e-9)


def test_a_goal_with_the_hand_in_an_obstacle_is_refused_before_planning():
    scene, _, base_T_goal = _goal()
    blocked = _box_behind_hand(scene, base_T_goal, depth=0.03)
    check = GoalCheck(blocked)
    assert check.refusal(base_T_goal[:3, 3], 1e-3) is None  # the TCP position is fine
    assert not in_collision(blocked, blocked.start_configuration[None])[0]
    refusal = check.pose_refusal(base_T_goal, 1e-3, 0.01)
    assert refusal is not None and refusal.kind == "pose"
    assert "'behind_hand'" in refusal.message and "rigid in the TCP frame" in refusal.message
    pipeline = PlanningPipeline(blocked, None, PipelineConfig(fallback=True))
    response = pipeline.plan(PlanningRequest(base_T_goal, blocked.start_configuration))
    assert response.error_code == errors.GOAL_IN_COLLISION
    assert "rigid in the TCP frame" in response.message
    assert response.attempts == ()  # no stage ran
    # Sound: IK converges to this pose, and every solution it finds is in collision.
    ik = solve_ik(
        blocked.robot,
        base_T_goal,
        np.random.default_rng(0),
        blocked.start_configuration,
        in_collision=lambda q: in_collision(blocked, q),
    )
    assert ik.found and ik.best_free is None


def test_the_rule_takes_the_request_tolerance_off_the_boxes():
    scene, q_goal, base_T_goal = _goal()
    shallow = _box_behind_hand(scene, base_T_goal, depth=0.002)
    check = GoalCheck(shallow)
    assert in_collision(shallow, q_goal[None])[0]  # the exact goal pose collides ...
    # ... but within 1 mm / 0.01 rad a pose may clear the box: not refused.
    assert check.pose_refusal(base_T_goal, 1e-3, 0.01) is None
    refusal = check.pose_refusal(base_T_goal, 1e-4, 1e-3)
    assert refusal is not None and "'behind_hand'" in refusal.message
    # A tolerance larger than the boxes leaves nothing to refuse (and nothing breaks).
    assert check.pose_refusal(base_T_goal, 1.0, 3.0) is None


@pytest.mark.parametrize("name", ["default", "scenario1_kuka", "shelf_cell"])
def test_the_scene_start_pose_is_never_refused(name: str):
    scene = load_scene(name)
    pose = scene.robot.tcp_pose(scene.start_configuration)
    assert GoalCheck(scene).pose_refusal(pose, 0.0, 0.0) is None


def test_the_profile_times_the_pipelines_own_parts_without_changing_its_answers():
    from urplanner_core.bench import profile_bench
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.planning.chain import default_chain
    from urplanner_core.planning.service_planner import learned_pipeline
    from urplanner_core.robot.model import models_dir

    scene = load_scene("default")
    goals = generalization_goals(scene, 3, 1000, ["seen"])["seen"]
    plain = learned_pipeline(scene, models_dir() / "policies", PipelineConfig(fallback=False))
    timed = learned_pipeline(scene, models_dir() / "policies", PipelineConfig(fallback=False))
    watch = profile_bench.Stopwatch()
    timed.chain = profile_bench.timed_chain(default_chain(timed.config), watch)
    for g, goal in enumerate(goals):
        request = PlanningRequest(goal.in_base(scene), scene.start_configuration)
        a = plain.plan(request, np.random.default_rng(g))
        b = timed.plan(request, np.random.default_rng(g))
        assert (a.success, a.attempts) == (b.success, b.attempts)
        if a.success:
            np.testing.assert_array_equal(a.trajectory.positions, b.trajectory.positions)
    answered = sum(
        plain.plan(
            PlanningRequest(goal.in_base(scene), scene.start_configuration),
            np.random.default_rng(g),
        ).success
        for g, goal in enumerate(goals)
    )
    assert watch.calls["exact check"] >= answered >= 1
    assert watch.calls["stage rollouts"] >= len(goals)
    assert {"TOPP-RA timing", "terminal stage", "response (TCP path, lengths)"} <= set(watch.calls)
    text = profile_bench.table("default", dict(watch.seconds), watch, np.ones(3) * 0.01, answered)
    assert "| exact check | " in text


def test_the_pipeline_evaluation_counts_refusals_and_direct_answers():
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.evaluation.pipeline_eval import evaluate_pipeline
    from urplanner_core.robot.model import models_dir

    scene = load_scene("default")  # its bins leave some seen goals no room for the hand
    policy = load_policy(models_dir() / "policies" / "default.pt")
    drawn = generalization_goals(scene, 100, 1000, ["seen"])["seen"]
    check = GoalCheck(scene)
    refused = [g for g in drawn if check.pose_refusal(g.in_base(scene), 1e-3, 0.01)]
    assert refused
    goals = [refused[0], drawn[0]]
    ev = evaluate_pipeline(scene, policy, goals)
    assert ev.codes[0] == errors.GOAL_IN_COLLISION and ev.reasons.get("refused") == 1
    assert not ev.direct[0] and not ev.successes[0]
    assert ev.successes[1] and ev.direct[1] and ev.codes[1] == errors.SUCCESS
    assert ev.direct_share == 0.5


def test_scene_check_reports_the_share_of_poses_the_rule_refuses(capsys):
    from urplanner_core.cli import main
    from urplanner_core.scene.goals import pose_acceptance

    share = pose_acceptance(load_scene("default"), samples=400)
    assert 0.5 < share < 1.0  # its bins leave some orientations no room for the hand
    assert pose_acceptance(load_scene("scenario1_kuka"), samples=400) == 1.0
    assert main(["scene", "check", "default", "scenario1_kuka", "--samples", "400"]) == 0
    out = capsys.readouterr().out
    assert out.count("goal poses: ") == 1
    assert f"goal poses: {100 * (1 - share):.1f} % " in out


def _rule_scenes() -> list[tuple[str, Scene]]:
    default = load_scene("default")
    return [
        ("default", default),
        ("fitted radii (segment pads)", default.with_robot("panda_fitted")),
        ("scenario1_kuka", load_scene("scenario1_kuka")),
        ("shelf_cell", load_scene("shelf_cell")),
        ("table_pick_0004", load_scene("table_pick_0004")),
    ]


@pytest.mark.parametrize(
    ("label", "scene"), _rule_scenes(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_the_compiled_goal_rules_answer_as_their_numpy_arithmetic(label: str, scene: Scene):
    """A request's goal tests (the compiled position rule and pose rule) give the batched
    numpy rule's verdict and the numpy pose rule's refusal, message included, on poses
    all over the arm's workspace (many with the hand in or near an obstacle), at zero,
    the service's and large tolerances."""
    check = GoalCheck(scene)
    robot = scene.robot
    rng = np.random.default_rng(41)
    q = rng.uniform(robot.lower, robot.upper, (300, robot.dof))
    poses = robot.tcp_pose(q)
    refused = {"pose": 0, "position": 0}
    for k, pose in enumerate(poses):
        pos_tol, rot_tol = [(0.0, 0.0), (1e-3, 1e-2), (0.03, 0.3)][k % 3]
        expected = check.pose_refusal_numpy(pose, pos_tol, rot_tol)
        got = check.pose_refusal(pose, pos_tol, rot_tol)
        assert (got is None) == (expected is None), (label, k)
        if got is not None:
            refused["pose"] += 1
            assert got == expected, (label, k)
        kind = int(check.kinds(pose[None, :3, 3], pos_tol)[0])
        position = check.refusal(pose[:3, 3], pos_tol)
        assert (position is None) == (kind < 0), (label, k)
        if position is not None:
            refused["position"] += 1
            assert position.kind == ("reach", "obstacle", "margin")[kind]
    # Both rules refused some of these poses and accepted others.
    assert 0 < refused["pose"] < len(poses) and 0 < refused["position"] < len(poses), refused
    # The rigid ends of the half-rigid segments: a goal whose hand is in a box refuses by
    # its rigid segments first, so test the ends alone (both rules without the segments).
    check._rigid = np.zeros(0, dtype=np.int64)
    pad, segment_span, point_span, _, ends = check._kernel_spans
    check._kernel_spans = (pad, segment_span, point_span, check._rigid, ends)
    by_ends = 0
    for k, pose in enumerate(poses):
        pos_tol, rot_tol = [(0.0, 0.0), (1e-3, 1e-2), (0.03, 0.3)][k % 3]
        expected = check.pose_refusal_numpy(pose, pos_tol, rot_tol)
        assert check.pose_refusal(pose, pos_tol, rot_tol) == expected, (label, k)
        by_ends += expected is not None
    assert 0 < by_ends < len(poses)
