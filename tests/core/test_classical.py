"""Classical baseline (IK + OMPL), planner metrics, the paper's score and the harness."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from pin_reference import pin_reduced

from urplanner_core.cli import main as cli_main
from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.evaluation import harness
from urplanner_core.evaluation.metrics import (
    ScoreInputs,
    TrialMetrics,
    evaluate_trial,
    paper_score,
    summarize,
)
from urplanner_core.planning.ik import IKConfig, solve_ik
from urplanner_core.planning.interface import Planner, PlanResult, PlanStatus
from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
from urplanner_core.planning.path import JointPath
from urplanner_core.planning.registry import make_planner, make_planners
from urplanner_core.robot import load_robot
from urplanner_core.scene import available_scenes, load_scene
from urplanner_core.verify import check_path


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def _goals(scene, idx):
    centres = scene.target_region.sub_area_centres(5)[list(idx)]
    return scene.goal_in_base(centres, scene.target_region.rotation)


# --- IK ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["panda", "iiwa14"])
def test_ik_reaches_random_reachable_poses_by_pinocchio_fk(name):
    robot = load_robot(name)
    model = pin_reduced(robot)
    data = model.createData()
    base_id, tcp_id = model.getFrameId(robot.base_frame), model.getFrameId(robot.tcp_frame)
    rng = np.random.default_rng(7)
    targets = rng.uniform(robot.lower, robot.upper, (20, robot.dof))
    for q_true in targets:
        base_T_goal = robot.tcp_pose(q_true)
        ik = solve_ik(robot, base_T_goal, rng)
        assert ik.found
        for q in ik.solutions[:3]:
            pin.framesForwardKinematics(model, data, q)
            reached = (data.oMf[base_id].inverse() * data.oMf[tcp_id]).homogeneous
            assert np.linalg.norm(reached[:3, 3] - base_T_goal[:3, 3]) < 1e-4
            rel = reached[:3, :3].T @ base_T_goal[:3, :3]
            angle = np.arccos(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0))
            assert angle < 1e-3


def test_ik_respects_joint_limits():
    robot = load_robot("panda")
    rng = np.random.default_rng(3)
    # Configurations with several joints at their limits: the solver must not leave them.
    q = rng.uniform(robot.lower, robot.upper, (8, robot.dof))
    cols = [1, 3, 5]
    q[:, cols] = np.where(rng.random((8, 3)) < 0.5, robot.lower[cols], robot.upper[cols])
    for q_true in q:
        ik = solve_ik(robot, robot.tcp_pose(q_true), rng, config=IKConfig(seeds=16))
        assert ik.found
        assert np.all(ik.solutions >= robot.lower) and np.all(ik.solutions <= robot.upper)


# --- OMPL ---------------------------------------------------------------------------------


def test_rrtconnect_paths_are_free_start_at_start_end_at_ik(scene):
    planner = OmplPlanner(OmplConfig(algorithm="rrtconnect", time_limit=1.0))
    assert isinstance(planner, Planner)
    q0 = scene.start_configuration
    for k, base_T_goal in zip((0, 6, 12, 18, 24), _goals(scene, (0, 6, 12, 18, 24)), strict=True):
        result = planner.plan(scene, base_T_goal, q0, np.random.default_rng(k))
        assert result.success, result.message
        path = result.path
        assert path.joint_names == scene.robot.joint_names and path.planner == "rrtconnect"
        np.testing.assert_array_equal(path.start, q0)
        ik = solve_ik(
            scene.robot,
            base_T_goal,
            np.random.default_rng(k),
            q0,
            IKConfig(),
            in_collision=lambda q: in_collision(scene, q),
        )
        np.testing.assert_allclose(path.end, ik.best_free, atol=1e-12)
        assert path_is_free(scene, path.positions, 0.01)
        assert check_path(scene, path.positions).min_distance > 0.0
        assert result.planning_time == path.planning_time > 0.0


def test_rrtstar_spends_its_full_time_limit_and_timeout_bounds_the_query(scene, monkeypatch):
    """The search budget OMPL gets is the time limit, or what a shorter query timeout left
    after IK; RRT* spends all of it. (Only lower bounds on wall time are asserted: a busy
    machine makes a query slower, never faster. The timings are `urplanner bench`'s.)"""
    from urplanner_core.planning import ompl_planner

    budgets: list[float] = []
    termination = ompl_planner.ob.timedPlannerTerminationCondition

    def spy(seconds: float) -> object:
        budgets.append(seconds)
        return termination(seconds)

    monkeypatch.setattr(ompl_planner.ob, "timedPlannerTerminationCondition", spy)
    base_T_goal = _goals(scene, (12,))[0]
    q0 = scene.start_configuration
    planner = OmplPlanner(OmplConfig(algorithm="rrtstar", time_limit=0.5))
    result = planner.plan(scene, base_T_goal, q0, np.random.default_rng(0))
    assert budgets == [0.5]
    assert result.planning_time >= 0.9 * 0.5
    budgets.clear()
    # IK answered at once (its result from the first query), so that a busy machine cannot
    # spend the whole timeout on IK before the search starts.
    solved = ompl_planner.solve_ik(
        scene.robot, base_T_goal, np.random.default_rng(0), q0, planner.config.ik,
        in_collision=lambda q: ompl_planner.in_collision(scene, q),
    )
    monkeypatch.setattr(ompl_planner, "solve_ik", lambda *args, **kwargs: solved)
    planner = OmplPlanner(OmplConfig(algorithm="rrtstar", time_limit=4.0))
    result = planner.plan(scene, base_T_goal, q0, np.random.default_rng(0), timeout=0.6)
    # The 0.6 s timeout, not the 4 s limit, bounded the search (less the time IK took) ...
    assert len(budgets) == 1 and 0.0 < budgets[0] <= 0.6, (budgets, result.message)
    # ... and RRT* searched until it ran out.
    assert result.planning_time >= budgets[0]


def test_same_seed_same_path(scene):
    base_T_goal = _goals(scene, (4,))[0]
    for algorithm in ("rrtconnect", "rrt"):
        # Generous limit: a timeout, not the seed, would make the two runs differ.
        planner = OmplPlanner(OmplConfig(algorithm=algorithm, time_limit=4.0))
        a = planner.plan(scene, base_T_goal, scene.start_configuration, np.random.default_rng(5))
        b = planner.plan(scene, base_T_goal, scene.start_configuration, np.random.default_rng(5))
        assert a.success and b.success
        np.testing.assert_array_equal(a.path.positions, b.path.positions)


def test_failures_have_status_and_message(scene):
    planner = OmplPlanner(OmplConfig(time_limit=0.5))
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.5]
    result = planner.plan(scene, far, scene.start_configuration, np.random.default_rng(0))
    assert result.status == PlanStatus.NO_IK_SOLUTION
    assert result.message == "no collision-free IK solution" and result.path is None
    # a_o = 8 cm puts the default start configuration inside an expanded box.
    tight = scene.with_safety_offset(0.08)
    result = planner.plan(
        tight, _goals(tight, (12,))[0], tight.start_configuration, np.random.default_rng(0)
    )
    assert result.status == PlanStatus.START_INVALID


def test_config_and_result_validation():
    with pytest.raises(ValueError, match="algorithm"):
        OmplConfig(algorithm="prm")
    with pytest.raises(ValueError, match="time_limit"):
        OmplConfig(time_limit=0.0)
    with pytest.raises(ValueError, match="goal_bias"):
        OmplConfig(goal_bias=1.5)
    assert OmplConfig(algorithm="rrtstar").simplifies is False
    assert OmplConfig(algorithm="rrt").simplifies is True
    with pytest.raises(ValueError, match="status"):
        PlanResult(None, "x", 0.1, "weird")
    with pytest.raises(ValueError, match="success"):
        PlanResult(None, "x", 0.1, PlanStatus.SUCCESS)
    with pytest.raises(ValueError, match="columns"):
        JointPath(("a", "b"), np.zeros((3, 3)), "p", 0.0)


def test_registry():
    assert [p.name for p in make_planners("rrt, rrtstar,rrtconnect")] == [
        "rrt",
        "rrtstar",
        "rrtconnect",
    ]
    assert make_planner("rrtstar", time_limit=1.5).config.time_limit == 1.5
    with pytest.raises(ValueError, match="policy 'no_such_policy' not found"):
        make_planner("urplanner:no_such_policy")
    with pytest.raises(ValueError, match="needs a policy"):
        make_planner("urplanner")
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("prm")


# --- metrics and score --------------------------------------------------------------------

TABLE_77 = {  # TC (min), GC, SR, TL, MD means of Table 7.7 -> printed score
    "RRT": ((0.0, 1.937, 0.8, 1.340, 2.62), 3.081),
    "RRT*": ((0.0, 4.0, 0.6, 1.457, 1.68), 1.986),
    "DDPG:CAR": ((11 * 60 + 44, 6.34, 1.0, 1.153, 5.22), 2.802),
    "DDPG:COR": ((9 * 60 + 48, 6.47, 1.0, 1.098, 5.36), 3.136),
    "APE2:BC": ((13 + 4 / 60, 0.212, 1.0, 1.285, 4.92), 4.293),
    "APE2:DC-ED2": ((8 + 49 / 60, 0.060, 1.0, 1.098, 5.47), 4.987),
}


def test_paper_score_reproduces_table_7_7():
    rows = [ScoreInputs(*v) for v, _ in TABLE_77.values()]
    expected = [s for _, s in TABLE_77.values()]
    np.testing.assert_allclose(paper_score(rows), expected, atol=0.002)
    hours = [ScoreInputs(v[0] / 60, *v[1:]) for v, _ in TABLE_77.values()]
    np.testing.assert_allclose(paper_score(hours), paper_score(rows), atol=1e-12)


@pytest.mark.parametrize(
    ("sr", "tl", "md", "expected"),
    [  # Table 7.8.2, points 1-3: RRT, RRT*, DDPG:CAR, DDPG:COR, APE2:BC, APE2:DC-ED2
        (
            [1, 0.6, 1, 1, 1, 1],
            [1.147, 1.180, 1.196, 1.154, 1.144, 1.103],
            [2.76, 1.99, 7.81, 6.78, 8.46, 9.80],
            [1.625, 0.772, 1.745, 2.065, 2.388, 3.000],
        ),
        (
            [0.6, 0.6, 1, 1, 1, 1],
            [0.982, 1.206, 1.057, 1.067, 1.071, 0.978],
            [4.35, 4.58, 7.68, 6.08, 8.02, 8.73],
            [1.582, 0.653, 2.414, 2.005, 2.430, 3.000],
        ),
        (
            [0.6, 0.8, 1, 1, 1, 1],
            [0.948, 1.007, 1.046, 0.965, 1.040, 0.942],
            [1.55, 4.77, 5.74, 4.70, 6.85, 7.04],
            [1.542, 1.762, 1.763, 2.353, 2.023, 3.000],
        ),
    ],
)
def test_paper_score_reproduces_table_7_8_2(sr, tl, md, expected):
    rows = [ScoreInputs(0.0, 0.0, *v) for v in zip(sr, tl, md, strict=True)]
    np.testing.assert_allclose(paper_score(rows, ("sr", "tl", "md")), expected, atol=0.002)


def test_paper_score_ties_and_missing_values():
    rows = [ScoreInputs(0.0, 1.0, 1.0, 1.0, 5.0), ScoreInputs(0.0, 2.0, 0.0, math.nan, math.nan)]
    # TC ties (1 each); GC 1 vs 0; SR 1 vs 0; TL / MD only the first has them (tie: 1 each).
    np.testing.assert_allclose(paper_score(rows), [5.0, 1.0])
    with pytest.raises(ValueError, match="criteria"):
        paper_score(rows, ("tc", "speed"))


def test_metrics_of_a_straight_tcp_line(scene):
    """IK-track a 20 cm line along x: TL is the line's length, the trial succeeds."""
    robot = scene.robot
    rotation = scene.target_region.rotation
    start = scene.target_region.center + np.array([-0.1, 0.0, 0.15])
    rng = np.random.default_rng(0)
    q = solve_ik(robot, scene.goal_in_base(start, rotation), rng, scene.start_configuration)
    q = q.solutions[0]
    waypoints = []
    for x in np.linspace(0.0, 0.2, 41):
        # Warm-started from the previous waypoint: one random seed is enough.
        goal = scene.goal_in_base(start + [x, 0.0, 0.0], rotation)
        ik = solve_ik(robot, goal, rng, q, IKConfig(seeds=1))
        q = ik.solutions[np.argmin(np.linalg.norm(ik.solutions - q, axis=1))]
        waypoints.append(q)
    path = JointPath(robot.joint_names, np.array(waypoints), "line", 0.25)
    goal = scene.goal_in_base(start + [0.2, 0.0, 0.0], rotation)
    metrics = evaluate_trial(scene, PlanResult(path, "", 0.25), goal)
    assert metrics.trajectory_length == pytest.approx(0.2, abs=2e-4)
    assert metrics.success and metrics.reached and metrics.collision_free
    assert metrics.generation_cost == 0.25 and metrics.position_error < 1e-4
    assert metrics.min_distance_cm == pytest.approx(
        100 * check_path(scene, path.positions).min_distance
    )
    assert metrics.joint_length == pytest.approx(path.joint_length())


def test_failed_trial_and_summary(scene):
    fail = evaluate_trial(scene, PlanResult(None, "nope", 4.0, PlanStatus.TIMED_OUT), np.eye(4))
    assert not fail.success and math.isnan(fail.trajectory_length) and fail.generation_cost == 4.0
    ok = TrialMetrics(True, True, True, 1.0, 1.2, 5.0, 3.0, 0.0, 0.0, "")
    s = summarize("p", [ok, fail, ok, ok], training_cost_s=0.0)
    assert s.success_rate == 0.75 and s.trials == 4
    assert s.generation_cost.max == 4.0 and s.generation_cost.mean == pytest.approx(7.0 / 4)
    assert s.trajectory_length.mean == 1.2 and s.min_distance_cm.min == 5.0


# --- harness and CLI ----------------------------------------------------------------------


def test_goal_sets(scene):
    region = scene.target_region
    lo, hi = region.center - region.size / 2 - 1e-9, region.center + region.size / 2 + 1e-9
    fixed = harness.goal_set(scene, "fixed")
    assert len(fixed) == 1 and np.allclose(fixed[0].position, region.center)
    points = np.array([g.position for g in harness.goal_set(scene, "points3")])
    np.testing.assert_allclose(np.linalg.norm(np.diff(points, axis=0), axis=1), 0.1)
    randoms = np.array([g.position for g in harness.goal_set(scene, "random50", seed=2)])
    assert randoms.shape == (50, 3)
    for p in np.vstack([points, randoms]):
        assert np.all(p >= lo) and np.all(p <= hi)
    gen = harness.generalization_goals(scene, 6, seed=1)
    for label, (near, far) in (("unseen <= 5 cm", (0.0, 0.05)), ("unseen 5-10 cm", (0.05, 0.1))):
        dy = np.abs([g.position[1] - region.center[1] for g in gen[label]]) - region.size[1] / 2
        assert np.all(dy >= near) and np.all(dy <= far)
    with pytest.raises(ValueError, match="goal set"):
        harness.goal_set(scene, "all")


def test_bench_planners_cli_writes_docs(tmp_path, capsys):
    out = tmp_path / "docs" / "planners.md"
    argv = [
        "bench",
        "planners",
        "--planners",
        "rrtconnect,rrt",
        "--trials",
        "2",
        "--time-limit",
        "1",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert cli_main(argv) == 0
    text = out.read_text()
    assert "<!-- begin planners default fixed -->" in text
    assert "Command: `urplanner bench planners --scene default --planners rrtconnect,rrt" in text
    assert "| rrtconnect | 0 |" in text and "| Score |" in text
    assert (tmp_path / "docs" / "img" / "planners_default_fixed.png").stat().st_size > 10_000
    assert cli_main(["bench", "planners", "--planners", "urplanner:no_such_policy"]) == 2
    assert "policy 'no_such_policy' not found" in capsys.readouterr().err


# --- acceptance ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", available_scenes())
def test_rrtconnect_solves_sub_area_goals_of_every_shipped_scene(name):
    scene = load_scene(name)
    planner = OmplPlanner(OmplConfig(algorithm="rrtconnect", time_limit=1.0))
    # Every third of the 25 sub-areas: the region's corners, edges and middle (all 25 took
    # 6-10 s per scene; the planner benchmark runs the full sets).
    goals = _goals(scene, range(0, 25, 3))
    ok = 0
    for k, base_T_goal in enumerate(goals):
        result = planner.plan(
            scene, base_T_goal, scene.start_configuration, np.random.default_rng(k)
        )
        ok += evaluate_trial(scene, result, base_T_goal).success
    assert ok >= len(goals) - 1
