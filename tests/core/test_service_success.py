"""Learned answers that survive the service: limit-safe timing, terminal stage, shortcut,
one goal acceptance rule and one definition of success."""

from __future__ import annotations

import numpy as np
import pytest
import toppra

from urplanner_core.agents.policy import load_policy
from urplanner_core.env.reach_env import ReachEnv
from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.evaluation import pipeline_eval
from urplanner_core.evaluation.harness import generalization_goals
from urplanner_core.evaluation.policy_eval import evaluate_policy
from urplanner_core.geometry.boxes import Boxes
from urplanner_core.geometry.pose import rotation_angle
from urplanner_core.planning import errors
from urplanner_core.planning import finish as finish_module
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.planning.pipeline import PlanningPipeline, PlanningRequest
from urplanner_core.planning.service_planner import learned_pipeline
from urplanner_core.planning.shortcut import SegmentChecker, ShortcutConfig, shortcut
from urplanner_core.planning.terminal import TerminalConfig, terminal_stage
from urplanner_core.planning.timing import TimingError, _spline_paths, time_parameterize
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.goals import GoalCheck, region_acceptance
from urplanner_core.scene.scene import load_scene, scene_with_obstacles
from urplanner_core.verify import check_path

PAPER_SCENES = ["default", "scenario1_kuka", "scenario2_panda_simple", "scenario3_panda_complex"]


@pytest.fixture(scope="module")
def default_scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def default_policy():
    return load_policy(models_dir() / "policies" / "default.pt")


# -- joint-limit-safe timing -------------------------------------------------------------


def _along_limit(robot, joint: int) -> np.ndarray:
    """Waypoints that run along ``joint``'s upper limit and turn there (as clipped rollouts
    do), the other joints moving through the middle of their range."""
    mid = 0.5 * (robot.lower + robot.upper)
    q = np.tile(mid, (9, 1))
    ramp = np.linspace(-0.3, 0.3, 9)
    q[:, (joint + 1) % robot.dof] += ramp
    q[:, (joint + 2) % robot.dof] += np.abs(ramp)
    q[:, joint] = robot.upper[joint] - np.array([0.3, 0.15, 0, 0, 0, 0, 0, 0.15, 0.3])
    return q


@pytest.mark.parametrize("scene_name,joint", [("scenario1_kuka", 3), ("default", 3)])
def test_trajectory_along_a_joint_limit_stays_inside(scene_name, joint):
    robot = load_scene(scene_name).robot
    q_path = _along_limit(robot, joint)
    # The cubic spline alone overshoots the limit here (the failure this guards against).
    from urplanner_core.env.space import densify

    dense, _ = densify(q_path, 0.05)
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    cubic = toppra.SplineInterpolator(ss, dense)(np.linspace(0, ss[-1], 4000))
    assert cubic[:, joint].max() > robot.upper[joint] + 1e-6
    assert len(_spline_paths(q_path, 0.05, robot.lower, robot.upper, 1e-9)) == 1
    for scaling in (0.1, 0.25, 1.0):
        traj = time_parameterize(robot, q_path, scaling, scaling)
        assert np.all(traj.positions >= robot.lower - 1e-9)
        assert np.all(traj.positions <= robot.upper + 1e-9)
        assert np.all(np.abs(traj.velocities) <= robot.velocity_limits * scaling * (1 + 1e-9))
        assert np.all(
            np.abs(traj.accelerations) <= robot.acceleration_limits * scaling * (1 + 1e-9)
        )
        np.testing.assert_allclose(traj.positions[-1], q_path[-1])


def test_waypoints_outside_the_limits_are_a_timing_error(default_scene):
    robot = default_scene.robot
    q_path = _along_limit(robot, 3)
    q_path[4, 3] = robot.upper[3] + 0.01
    with pytest.raises(TimingError, match="position limits"):
        time_parameterize(robot, q_path, 0.25, 0.25)


# -- terminal stage ------------------------------------------------------------------------


def _near_pair(scene, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A free configuration and a nearby free start (TCP 1-3 cm apart)."""
    rng = np.random.default_rng(seed)
    robot = scene.robot
    while True:
        q_goal = scene.start_configuration + rng.uniform(-0.5, 0.5, robot.dof)
        q_goal = np.clip(q_goal, robot.lower + 0.05, robot.upper - 0.05)
        q0 = q_goal + rng.uniform(-0.03, 0.03, robot.dof)
        gap = np.linalg.norm(robot.tcp_pose(q0)[:3, 3] - robot.tcp_pose(q_goal)[:3, 3])
        if 0.01 < gap < 0.03 and not in_collision(scene, np.stack([q0, q_goal])).any():
            return q0, q_goal


def _servo_both_ways(scene, q0, goal, cfg=None, pos_tol=1e-3, rot_tol=0.01):
    """:func:`terminal_stage` with the compiled plain steps (the service's) and all in
    Python (their definition): the same waypoints (to rounding), outcome and message."""
    checker = SegmentChecker(scene)
    fast = terminal_stage(scene, q0, goal, pos_tol, rot_tol, cfg, checker)
    slow = terminal_stage(scene, q0, goal, pos_tol, rot_tol, cfg, checker, compiled=False)
    assert (fast.reached, fast.message) == (slow.reached, slow.message)
    assert fast.waypoints.shape == slow.waypoints.shape
    np.testing.assert_allclose(fast.waypoints, slow.waypoints, rtol=0, atol=1e-9)
    assert fast.position_error == pytest.approx(slow.position_error, abs=1e-12)
    return fast


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka"])
def test_terminal_stage_reaches_a_tenth_of_a_millimetre(scene_name):
    scene = load_scene(scene_name)
    q0, q_goal = _near_pair(scene)
    goal = scene.robot.tcp_pose(q_goal)
    out = _servo_both_ways(scene, q0, goal, None, 1e-4, 1e-3)
    assert out.reached, out.message
    final = scene.robot.tcp_pose(out.waypoints[-1])
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= 1e-4
    assert rotation_angle(final[:3, :3], goal[:3, :3]) <= 1e-3
    assert out.position_error <= 1e-4 and out.orientation_error <= 1e-3
    steps = np.abs(np.diff(np.vstack([q0, out.waypoints]), axis=0)).max(axis=1)
    assert steps.max() <= TerminalConfig().step_limit + 1e-12
    assert path_is_free(scene, np.vstack([q0, out.waypoints]))
    assert scene.robot.within_limits(out.waypoints).all()


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "scenario3_panda_complex"])
def test_compiled_servo_steps_are_the_python_servo(scene_name, monkeypatch):
    """From starts 1-9 cm and up to ~1 rad of wrist turn from the goal (halved steps,
    clamps at the limits), the compiled plain steps take the Python servo's steps, and
    they take most of them (the kernel hands back only the other branches; the branch
    tests below compare both ways too)."""
    from urplanner_core.env import kernels

    taken = []
    servo = kernels.servo_steps

    def counted(*args):
        out = servo(*args)
        taken.append(out[0])
        return out

    monkeypatch.setattr(kernels, "servo_steps", counted)
    scene = load_scene(scene_name)
    robot = scene.robot
    rng = np.random.default_rng(11)
    reached = steps = 0
    for case in range(20):
        while True:
            q_goal = np.clip(
                scene.start_configuration + rng.uniform(-0.8, 0.8, robot.dof),
                robot.lower + 0.002, robot.upper - 0.002,
            )
            noise = rng.normal(0.0, 0.02 + 0.02 * (case % 3), robot.dof)
            noise[-3:] += rng.uniform(-1.0, 1.0, 3) * (case % 2)
            q0 = robot.clip(q_goal + noise)
            goal = robot.tcp_pose(q_goal)
            gap = np.linalg.norm(robot.tcp_pose(q0)[:3, 3] - goal[:3, 3])
            if gap < 0.095 and not in_collision(scene, np.stack([q0, q_goal])).any():
                break
        out = _servo_both_ways(scene, q0, goal)
        reached += out.reached
        steps += len(out.waypoints)
    assert reached >= 10
    assert sum(taken) >= 0.8 * steps


@pytest.mark.parametrize("scene_name,joint", [("default", 3), ("scenario1_kuka", 2)])
def test_terminal_stage_works_around_a_joint_at_its_limit(scene_name, joint):
    """The goal pose needs a joint past its limit: the clamped joint stays there, the
    other joints (the arm is redundant) bring the TCP onto the goal. (Not the iiwa's elbow:
    without it no joint changes the shoulder-wrist distance.) No obstacles: limits only."""
    scene = scene_with_obstacles(load_scene(scene_name), Boxes.empty())
    robot = scene.robot
    q0, _ = _near_pair(scene, 5)
    q0[joint] = robot.upper[joint]
    beyond = q0.copy()
    beyond[joint] += 0.02
    out = _servo_both_ways(scene, q0, robot.tcp_pose(beyond))
    assert out.reached, out.message
    assert robot.within_limits(out.waypoints).all()
    assert out.waypoints[:, joint].max() <= robot.upper[joint]


def test_terminal_stage_stops_when_it_stalls():
    """The flange joint at its limit and a goal turned further about the tool axis (the
    unwind off): the other joints creep toward it without converging. With ``stall_steps``
    the servo stops once that many steps in a row have not cut the error by a tenth,
    instead of spending every one of its ``max_iters`` steps; without it, it does not."""
    scene = scene_with_obstacles(load_scene("default"), Boxes.empty())
    robot = scene.robot
    q0 = scene.start_configuration.copy()
    q0[6] = robot.upper[6]
    beyond = q0.copy()
    beyond[6] += 0.6
    goal = robot.tcp_pose(beyond)
    creep = _servo_both_ways(scene, q0, goal, TerminalConfig(unwind=False, stall_steps=0))
    assert not creep.reached and "did not converge in 100 steps" in creep.message
    assert len(creep.waypoints) == 100
    out = _servo_both_ways(scene, q0, goal, TerminalConfig(unwind=False, stall_steps=10))
    assert not out.reached and "stalled: 10 steps without progress" in out.message
    assert 10 <= len(out.waypoints) < 100
    assert robot.within_limits(out.waypoints).all()


def test_terminal_stage_refuses_to_pass_through_an_expanded_obstacle(default_scene):
    scene = default_scene
    robot = scene.robot
    q0 = scene.start_configuration
    p_start, p_end, base_T_tcp = robot.segment_points(q0)
    p0 = base_T_tcp[:3, 3]
    # The goal 2 cm ahead of the TCP, along its last link; a small box beyond it whose
    # expanded volume starts 1.5 cm ahead of the TCP: the goal is inside, the arm is not.
    last = int(np.argmin(np.linalg.norm(p_end - p0, axis=1)))  # the segment ending at the TCP
    e = (p_end[last] - p_start[last]) / np.linalg.norm(p_end[last] - p_start[last])
    goal = base_T_tcp.copy()
    goal[:3, 3] = p0 + 0.02 * e
    margin = robot.link_radius + scene.safety_offset
    half = 0.01
    centre_base = p0 + e * (0.015 + margin + half)
    centre = scene.world_T_base[:3, :3] @ centre_base + scene.world_T_base[:3, 3]
    wall = Boxes.from_center_size(["wall"], centre[None], np.full((1, 3), 2 * half))
    blocked = scene_with_obstacles(scene, wall, name="blocked")
    assert not in_collision(blocked, q0[None])[0]
    free = terminal_stage(scene_with_obstacles(scene, Boxes.empty()), q0, goal, 1e-3, 0.01)
    assert free.reached, free.message  # without the box the same goal is reached
    out = _servo_both_ways(blocked, q0, goal)
    assert not out.reached
    assert "terminal stage refused" in out.message and "'wall'" in out.message
    if len(out.waypoints):
        assert path_is_free(blocked, np.vstack([q0, out.waypoints]))


class _JointFloor:
    """A segment test with one forbidden half-space in joint space: joint ``j`` below
    ``floor`` (a stand-in for a box that only one arm posture avoids)."""

    def __init__(self, j: int, floor: float) -> None:
        self.j, self.floor = j, floor

    def segments_free(self, q_from, q_to, step):
        q_to = np.atleast_2d(q_to)
        return (q_to[:, self.j] >= self.floor) & (q_from[self.j] >= self.floor)


def test_terminal_stage_swings_a_redundant_arm_around_a_blocked_step(default_scene):
    """The plain servo step would lower the elbow joint into the forbidden region; moved
    along the Jacobian's null space (same TCP motion, other posture) it stays out and the
    goal is reached. Without the escapes the same goal is refused."""
    scene = scene_with_obstacles(default_scene, Boxes.empty())
    robot = scene.robot
    q0 = scene.start_configuration.copy()
    j = 2
    target = q0.copy()
    target[j] -= 0.06  # the goal's own posture has joint j lower...
    goal = robot.tcp_pose(target)
    checker = _JointFloor(j, q0[j] - 0.01)  # ...than the floor allows
    plain = terminal_stage(scene, q0, goal, 1e-3, 0.01, TerminalConfig(escape_samples=0),
                           checker)
    assert not plain.reached and "refused" in plain.message
    out = terminal_stage(scene, q0, goal, 1e-3, 0.01, TerminalConfig(), checker)
    assert out.reached, out.message
    assert (out.waypoints[:, j] >= checker.floor).all()
    final = robot.tcp_pose(out.waypoints[-1])
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= 1e-3
    assert rotation_angle(final[:3, :3], goal[:3, :3]) <= 0.01
    steps = np.abs(np.diff(np.vstack([q0, out.waypoints]), axis=0)).max(axis=1)
    assert steps.max() <= 3 * TerminalConfig().step_limit + 1e-12  # a step plus its escape


def test_null_space_recentering_holds_the_tcp_and_leaves_the_limits(default_scene):
    """The no-progress recovery: a null-space step that moves a joint sitting at its
    limit back toward the middle of its range while the TCP stays (to first order)."""
    from urplanner_core.planning.ik import geometric_jacobian, pose_residual
    from urplanner_core.planning.terminal import _null_space_recenter

    robot = default_scene.robot
    cfg = TerminalConfig()
    q = default_scene.start_configuration.copy()
    q[4] = robot.lower[4] + cfg.limit_margin
    tcp_idx = robot.chain.frame_index(robot.tcp_frame)
    poses = pose_residual(robot, q[None], robot.tcp_pose(q), tcp_idx)[2]
    jac = geometric_jacobian(robot, poses)[0]
    low, high = robot.lower + cfg.limit_margin, robot.upper - cfg.limit_margin
    moved = _null_space_recenter(jac, q, robot.lower, robot.upper, low, high, cfg)
    assert moved is not None
    middle = 0.5 * (robot.lower + robot.upper)
    assert np.abs(moved - middle).sum() < np.abs(q - middle).sum()
    assert np.abs(moved - q).max() == pytest.approx(cfg.step_limit)
    assert np.linalg.norm(jac @ (moved - q)) < 1e-6
    assert ((moved >= low - 1e-12) & (moved <= high + 1e-12)).all()
    six = jac[:, :6]  # no redundancy: no null space to move in
    assert _null_space_recenter(six, q[:6], robot.lower[:6], robot.upper[:6], low[:6],
                                high[:6], cfg) is None


def test_terminal_stage_unwinds_the_flange_joint_past_its_limit():
    """The iiwa arrives with A7 near +175° and the goal is turned further about the tool
    axis: that turn ends past the limit, the same turn the other way round inside. The
    stage unwinds A7 (a checked joint line) and reaches; without the unwind it does not."""
    scene = load_scene("scenario1_kuka")
    robot = scene.robot
    q0 = np.array([0.59, 0.92, -0.63, -1.58, 0.85, 0.81, 2.86])
    assert not in_collision(scene, q0[None]).any()
    turned = q0.copy()
    turned[6] += 0.5  # 3.36 rad: past the 3.05 rad limit; 3.36 − 2π = −2.92 is inside
    goal = robot.tcp_pose(turned)
    out = _servo_both_ways(scene, q0, goal)
    assert out.reached, out.message
    path = np.vstack([q0, out.waypoints])
    assert robot.within_limits(out.waypoints).all()
    assert path[-1, 6] == pytest.approx(turned[6] - 2 * np.pi, abs=0.05)
    assert path_is_free(scene, path)
    kept = terminal_stage(scene, q0, goal, 1e-3, 0.01, TerminalConfig(unwind=False))
    assert not kept.reached


def test_terminal_stage_refuses_outside_its_capture_radius(default_scene):
    q = default_scene.start_configuration
    goal = default_scene.robot.tcp_pose(q)
    goal[:3, 3] += [0.2, 0.0, 0.0]
    out = terminal_stage(default_scene, q, goal, 1e-3, 0.01)
    assert not out.reached and "capture radius" in out.message and len(out.waypoints) == 0


# -- shortcut ------------------------------------------------------------------------------


def test_shortcut_keeps_the_ends_and_straightens_a_free_line(default_scene):
    checker = SegmentChecker(default_scene)
    q0 = default_scene.start_configuration
    line = q0 + np.linspace(0.0, 1.0, 20)[:, None] * np.full(default_scene.robot.dof, 0.01)
    assert path_is_free(default_scene, line)
    out = shortcut(checker, line)
    assert len(out) == 2
    np.testing.assert_array_equal(out[0], line[0])
    np.testing.assert_array_equal(out[-1], line[-1])


@pytest.mark.parametrize("scene_name", ["default", "scenario3_panda_complex"])
def test_shortcut_of_learned_rollouts_passes_the_exact_check(scene_name):
    scene = load_scene(scene_name)
    policy = load_policy(models_dir() / "policies" / f"{scene_name}.pt")
    planner = LearnedPlanner(policy, "ape2")
    checker = SegmentChecker(scene)
    goals = generalization_goals(scene, 8, 7)["seen"]
    shortened = clean = 0
    for g, goal in enumerate(goals):
        result = planner.plan(
            scene, goal.in_base(scene), scene.start_configuration, np.random.default_rng(g)
        )
        if result.path is None:
            continue
        original = result.path.positions
        out = shortcut(checker, original, ShortcutConfig())
        shortened += len(out) < len(original)
        # Kept waypoints are a subsequence of the rollout; the ends are unchanged.
        rows = [int(np.flatnonzero(np.all(original == row, axis=1))[0]) for row in out]
        assert rows == sorted(rows) and rows[0] == 0 and rows[-1] == len(original) - 1
        # Every segment the shortcut made is free. (A rollout is checked at its states, so
        # it can clip a box between two of them; the shortcut keeps such an original
        # segment where it cannot bridge it, and the pipeline's exact check refuses it.)
        for k in range(len(out) - 1):
            if rows[k + 1] != rows[k] + 1:
                assert path_is_free(scene, out[k : k + 2], 0.01)
        if path_is_free(scene, original, 0.01):
            clean += 1
            assert path_is_free(scene, out, 0.01)
            assert check_path(scene, out, 0.01).min_distance > 0.0
    assert shortened > 0 and clean > 0


# -- one goal acceptance rule --------------------------------------------------------------


def test_goal_check_kinds_and_messages(default_scene):
    check = GoalCheck(default_scene)
    boxes = default_scene.obstacles.transformed(default_scene.base_T_world)
    expanded = default_scene.expanded_obstacles
    g = int(np.argmin(np.linalg.norm(boxes.world_T_box[:, :3, 3] - check.shoulder, axis=1)))
    inside = boxes.world_T_box[g, :3, 3]
    assert check.refusal(inside).kind == "obstacle"
    # Just outside the real box, inside its margin, on the box axis facing the shoulder.
    axes = boxes.world_T_box[g, :3, :3]
    k = int(np.argmax(np.abs(axes.T @ (check.shoulder - inside))))
    sign = np.sign(axes[:, k] @ (check.shoulder - inside))
    gap = boxes.half_extents[g, k] + 0.5 * (expanded.half_extents[g, k] - boxes.half_extents[g, k])
    refusal = check.refusal(inside + sign * gap * axes[:, k])
    assert refusal.kind == "margin"
    assert any(f"'{name}'" in refusal.message for name in boxes.names)
    far = check.shoulder + np.array([0.0, 0.0, check.reach + 0.1])
    assert check.refusal(far).kind == "reach"
    centre = default_scene.goal_in_base(
        default_scene.target_region.center, default_scene.target_region.rotation
    )
    assert check.refusal(centre[:3, 3]) is None


def test_trainer_goals_are_goals_the_service_accepts():
    scene = load_scene("scenario2_panda_simple")
    accepted, refused = region_acceptance(scene, 4000, 0)
    assert 0.0 < refused["margin"] < 1.0 and accepted < 1.0  # the crate's margin cuts in
    pipeline = learned_pipeline(scene, None)
    env = ReachEnv(scene, rng=np.random.default_rng(0))
    for _ in range(300):
        goal = env.sample_goal()
        assert pipeline.goal_check.accepts(goal[None, :3, 3])[0]
    for goal in generalization_goals(scene, 100, 0)["seen"]:
        assert pipeline.goal_check.accepts(goal.in_base(scene)[None, :3, 3])[0]


# -- request tolerances ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def default_pipeline(default_scene, default_policy):
    return learned_pipeline(default_scene, {"default": default_policy})


def _centre(scene):
    region = scene.target_region
    return scene.goal_in_base(region.center, region.rotation)


@pytest.mark.parametrize("pos_tol,rot_tol", [(0.0, 0.0), (1e-4, 1e-3)])
def test_learned_answer_meets_the_request_tolerance(
    default_scene, default_pipeline, pos_tol, rot_tol
):
    response = default_pipeline.plan(
        PlanningRequest(
            _centre(default_scene),
            default_scene.start_configuration,
            position_tolerance=pos_tol,
            orientation_tolerance=rot_tol,
        )
    )
    assert response.success, response.message
    assert not response.used_fallback
    assert response.position_error <= (pos_tol or 1e-3)
    assert response.orientation_error <= (rot_tol or 0.01)
    tcp = default_scene.robot.tcp_pose(response.trajectory.positions[-1])
    goal = _centre(default_scene)
    assert np.linalg.norm(tcp[:3, 3] - goal[:3, 3]) == pytest.approx(response.position_error)
    assert response.path_length <= response.unshortened_length + 1e-9


def test_tolerance_below_the_minimum_is_invalid(default_scene, default_pipeline):
    response = default_pipeline.plan(
        PlanningRequest(
            _centre(default_scene), default_scene.start_configuration, position_tolerance=5e-5
        )
    )
    assert response.error_code == errors.INVALID_GOAL_CONSTRAINTS
    assert "position_tolerance" in response.message and "0.0001" in response.message


# -- one definition of success ---------------------------------------------------------------


def test_evaluation_counts_a_timing_failure_as_a_failure(
    default_scene, default_policy, monkeypatch
):
    planner = LearnedPlanner(default_policy, "ape2")
    good = evaluate_policy(planner, default_scene, "seen", 4)
    assert good["success_rate"] == 1.0 and good["rollout_success_rate"] > 0.0

    def refuse(*args, **kwargs):
        raise TimingError("the spline leaves the position limits (test)")

    monkeypatch.setattr(finish_module, "time_parameterize", refuse)
    bad = evaluate_policy(planner, default_scene, "seen", 4)
    assert bad["success_rate"] == 0.0
    assert bad["rollout_success_rate"] == good["rollout_success_rate"]
    # Every goal fails; the stages after the direct rollouts can leave a rollout's own
    # reason ("not reached") in the message beside the timing failures.
    assert sum(bad["rejected"].values()) == 4 and bad["rejected"]["timing"] >= 3
    assert set(bad["rejected"]) <= {"timing", "not reached"}
    reason = pipeline_eval.failure_reason
    assert reason("x: time parameterization failed: y") == "timing"
    assert reason("goal not reached in 200 steps (position error 0.2 m)") == "not reached"
    assert reason("goal position lies inside obstacle 'table': ...") == "refused"


def test_service_planner_rows_count_only_verified_answers(default_scene, default_policy):
    from urplanner_core.planning.registry import make_planner

    service = make_planner("urplanner:default")
    rollout = make_planner("urplanner-rollout:default")
    assert service.name != rollout.name
    goal = _centre(default_scene)
    result = service.plan(
        default_scene, goal, default_scene.start_configuration, np.random.default_rng(0)
    )
    assert result.success
    end = default_scene.robot.tcp_pose(result.path.end)
    assert np.linalg.norm(end[:3, 3] - goal[:3, 3]) <= 1e-3


@pytest.mark.parametrize("scene_name", PAPER_SCENES)
def test_each_scene_default_policy_through_the_pipeline(scene_name):
    """The shipped default policy, counted as the service counts: learned, 1 mm."""
    scene = load_scene(scene_name)
    library = PlanningPipeline(scene, models_dir() / "policies")
    policy = library.policies[library.default_policy]
    goals = generalization_goals(scene, 12, 1000)["seen"]
    ev = pipeline_eval.evaluate_pipeline(scene, policy, goals, seed=1000)
    assert ev.pipeline_success >= 11 / 12, ev.reasons
    assert ev.position_errors.max() <= 1e-3 and ev.orientation_errors.max() <= 0.01


def test_warm_up_plans_nothing(default_scene, default_pipeline):
    assert default_pipeline.warm_up() >= 0.0
    response = default_pipeline.plan(
        PlanningRequest(_centre(default_scene), default_scene.start_configuration)
    )
    assert response.success


def test_corner_densified_spline_keeps_to_the_straight_segments(default_scene):
    from dataclasses import replace

    from urplanner_core.env.space import densify
    from urplanner_core.planning.timing import TimingConfig, _corner_densify

    robot = default_scene.robot
    q0 = default_scene.start_configuration
    corners = np.array([q0, q0 + 0.8, q0 + np.array([0.8, -0.4, 0.8, 0.2, 0.8, 0.3, 0.8])])
    corners = np.clip(corners, robot.lower + 0.05, robot.upper - 0.05)
    knots = _corner_densify(corners, 0.05, 0.15)
    # Per segment, the knots are at the sorted distinct distances (rounded to 1e-12 rad):
    # every step from each end up to the span (or half the segment), n pieces between.
    rng = np.random.default_rng(5)
    wander = np.clip(q0 + np.cumsum(rng.normal(0.0, 0.3, (6, 7)), axis=0), robot.lower,
                     robot.upper)  # fmt: skip
    for path in (corners, wander, np.vstack([corners[:1], corners])):
        expected = [path[:1]]
        for a, b in zip(path[:-1], path[1:], strict=True):
            length = np.abs(b - a).max()
            if length <= 1e-12:
                continue
            near = min(0.15, 0.5 * length)
            fine = np.arange(0.05, near + 1e-12, 0.05)
            n = max(1, int(np.ceil((length - 2 * near) / 0.2 - 1e-12)))
            coarse = near + (length - 2 * near) * np.arange(n + 1) / n
            t = np.unique(np.concatenate([fine, coarse, length - fine, [length]]).round(12))
            expected.append(a + (t[t > 1e-12] / length)[:, None] * (b - a))
        np.testing.assert_allclose(_corner_densify(path, 0.05, 0.15), np.vstack(expected),
                                   rtol=0, atol=1e-12)  # fmt: skip
    for row in corners:  # every waypoint is a knot
        assert np.any(np.all(np.isclose(knots, row), axis=1))
    steps = np.abs(np.diff(knots, axis=0)).max(axis=1)
    assert steps.max() <= 4 * 0.05 + 1e-9 and len(knots) < len(densify(corners, 0.05)[0])
    fine = TimingConfig(sample_period=0.05, grid_per_knot=2)
    coarse = replace(fine, corner_span=0.15)
    a = time_parameterize(robot, corners, 0.25, 0.25, fine)
    b = time_parameterize(robot, corners, 0.25, 0.25, coarse)
    assert b.duration == pytest.approx(a.duration, rel=0.05)
    poly = densify(corners, 0.002)[0]
    gap = np.abs(b.positions[:, None, :] - poly[None]).max(axis=2).min(axis=1)
    assert gap.max() < 0.02


def test_frozen_heap_freezes_and_unfreezes():
    import gc

    from urplanner_core.execution.heap import frozen_heap

    gc.unfreeze()
    with frozen_heap():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


def test_the_learned_only_adapter_answers_what_the_service_verified(default_scene, default_policy):
    """``ServicePlanner`` is the learned-only pipeline behind the planner interface: the
    timed samples by default, the verified joint path with ``timed=False`` (demonstrations),
    the same answer either way."""
    from urplanner_core.planning.service_planner import ServicePlanner

    goal = _centre(default_scene)
    q0 = default_scene.start_configuration
    response = learned_pipeline(default_scene, {default_policy.name: default_policy}).plan(
        PlanningRequest(goal, q0), np.random.default_rng(0)
    )
    assert response.success and not response.used_fallback, response.message
    timed = ServicePlanner(default_policy).plan(default_scene, goal, q0, np.random.default_rng(0))
    joint = ServicePlanner(default_policy, timed=False).plan(
        default_scene, goal, q0, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(timed.path.positions, response.trajectory.positions)
    np.testing.assert_array_equal(joint.path.positions, response.path.positions)
    assert learned_pipeline(default_scene, None).config.fallback is False
