"""The planner service pipeline: timing, validation codes, retries/fallback, verification."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.policy import save_policy
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.env.space import in_collision
from urplanner_core.evaluation.workcell import rollout_answered
from urplanner_core.planning import errors, interface
from urplanner_core.planning.ompl_planner import OmplPlanner
from urplanner_core.planning.pipeline import (
    STAGES,
    PipelineConfig,
    PlanningPipeline,
    PlanningRequest,
)
from urplanner_core.planning.terminal import TerminalConfig
from urplanner_core.planning.timing import TimingError, time_parameterize
from urplanner_core.scene.scene import load_scene
from urplanner_core.verify import check_path


def without(*names):
    """The stages setting with ``names`` off."""
    return tuple(s for s in STAGES if s not in names)


def fakes(planner):
    """``rollout_planners`` with ``planner`` as both of the untrained policy's."""
    return {"untrained": (planner, planner)}


class FixedRollout:
    """A fake rollout planner whose every plan is ``path`` (its calls counted in ``calls``)."""

    name = "urplanner:fake"

    def __init__(self, robot, path):
        self.robot, self.path, self.calls = robot, path, 0

    def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
        from urplanner_core.planning.path import JointPath

        self.calls += 1
        path = JointPath(self.robot.joint_names, self.path, self.name, 0.0)
        return interface.PlanResult(path, "", 0.0)


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def goal(scene):
    region = scene.target_region
    return scene.goal_in_base(region.center, region.rotation)


@pytest.fixture(scope="module")
def untrained_policy(scene, tmp_path_factory):
    """A policy file with random weights: its rollouts fail, so the fallback must answer."""
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    agent = ActorCriticAgent(
        env.obs_dim, env.action_dim, algorithm_config("ape2", 1, hidden=(16,)), 0, offset, scale
    )
    path = tmp_path_factory.mktemp("policies") / "untrained.pt"
    return save_policy(path, agent, scene, EnvConfig(), env.max_joint_step)


@pytest.fixture(scope="module")
def pipeline(scene, untrained_policy):
    pipeline = PlanningPipeline(scene, untrained_policy.parent, PipelineConfig(retries=1))
    pipeline.warm_up()  # as the service does: the first rollout compiles the kernels
    return pipeline


@pytest.fixture(scope="module")
def rrt_path(scene, goal):
    result = OmplPlanner().plan(scene, goal, scene.start_configuration, np.random.default_rng(3))
    assert result.success, result.message
    return result.path.positions


# -- timing --------------------------------------------------------------------------------


@pytest.mark.parametrize("vel, acc", [(0.25, 0.25), (1.0, 1.0), (0.1, 0.5)])
def test_timing_respects_limits_and_boundary_conditions(scene, rrt_path, vel, acc):
    robot = scene.robot
    traj = time_parameterize(robot, rrt_path, vel, acc)
    assert traj.times[0] == 0.0 and np.all(np.diff(traj.times) > 0)
    np.testing.assert_array_equal(traj.positions[0], rrt_path[0])
    np.testing.assert_allclose(traj.positions[-1], rrt_path[-1], atol=1e-12)
    np.testing.assert_array_equal(traj.velocities[0], 0.0)
    np.testing.assert_array_equal(traj.velocities[-1], 0.0)
    assert np.all(np.abs(traj.velocities) <= robot.velocity_limits * vel + 1e-6)
    assert np.all(np.abs(traj.accelerations) <= robot.acceleration_limits * acc + 1e-6)
    assert np.all(robot.within_limits(traj.positions))
    # The velocities are those of the positions: finite differences agree with the mean
    # velocity of each interval up to the acceleration's second-order term.
    dt = np.diff(traj.times)
    fd = np.diff(traj.positions, axis=0) / dt[:, None]
    mid = 0.5 * (traj.velocities[1:] + traj.velocities[:-1])
    assert np.abs(fd - mid).max() <= 0.5 * robot.acceleration_limits.max() * acc * dt.max()


def test_vectorized_parameterization_is_toppras_own(scene, rrt_path):
    """The vectorized evaluation of TOPP-RA's public output (the path velocity on the grid)
    reproduces toppra's own ParametrizeConstAccel trajectory."""
    from toppra import algorithm, constraint

    from urplanner_core.planning.timing import (
        CubicPath,
        _gridpoints,
        _Parameterization,
        _spline_paths,
    )

    robot = scene.robot
    path = _spline_paths(rrt_path, 0.05, robot.lower, robot.upper, 1e-9)[0]()
    instance = algorithm.TOPPRA(
        [
            constraint.JointVelocityConstraint(robot.velocity_limits * 0.5),
            constraint.JointAccelerationConstraint(robot.acceleration_limits * 0.5),
        ],
        path,
        gridpoints=_gridpoints(path, 4),
        parametrizer="ParametrizeConstAccel",
    )
    trajectory = instance.compute_trajectory(0.0, 0.0)
    data = instance.problem_data
    param = _Parameterization(data.gridpoints, data.sd_vec, path)
    assert param.duration == trajectory.duration
    times = np.linspace(0.0, trajectory.duration, 301)
    for order, ours in enumerate(param(times)):
        np.testing.assert_allclose(ours, trajectory(times, order), atol=1e-9)
    assert isinstance(path, CubicPath)
    # The compiled sampler is the same arithmetic, time-scaled too, past both ends as well.
    param.scale = 1.3
    times = np.linspace(-0.05, 1.3 * trajectory.duration + 0.05, 307)
    for ours, reference in zip(param.sample(times), param(times), strict=True):
        np.testing.assert_array_equal(ours, reference)


def test_cubic_path_is_scipys_not_a_knot_spline(scene, rrt_path, monkeypatch):
    """CubicPath (the knot system solved by LAPACK's dgtsv directly) is scipy's
    CubicSpline: the same coefficients and values on random knots, 4 to 60 of them; fewer
    knots take toppra's own spline; a whole time parameterization equals the one along
    toppra's SplineInterpolator."""
    import toppra
    from scipy.interpolate import CubicSpline

    from urplanner_core.planning import timing
    from urplanner_core.planning.timing import CubicPath, _spline_paths

    rng = np.random.default_rng(9)
    for n in (4, 5, 7, 20, 60):
        x = np.concatenate([[0.0], np.cumsum(rng.uniform(0.001, 0.3, n - 1))])
        y = rng.normal(size=(n, 7))
        ours, ref = CubicPath(x, y), CubicSpline(x, y)
        np.testing.assert_allclose(ours.coefficients, ref.c, rtol=1e-10, atol=1e-10)
        s = rng.uniform(-0.05, x[-1] + 0.05, 50)
        for order in range(3):
            np.testing.assert_allclose(ours(s, order), ref(s, order), rtol=1e-9, atol=1e-9)
        assert ours(float(s[0])).shape == (7,)
    with pytest.raises(ValueError, match="4 knots"):
        CubicPath(np.arange(3.0), np.zeros((3, 7)))
    robot = scene.robot
    short = np.stack([scene.start_configuration, scene.start_configuration + 0.06])
    assert isinstance(_spline_paths(short, 0.05, robot.lower, robot.upper, 1e-9)[0](),
                      toppra.SplineInterpolator)  # fmt: skip
    ours = time_parameterize(robot, rrt_path, 0.5, 0.5)
    monkeypatch.setattr(timing, "CubicPath", lambda ss, q: toppra.SplineInterpolator(ss, q))
    ref = time_parameterize(robot, rrt_path, 0.5, 0.5)
    np.testing.assert_allclose(ours.times, ref.times, rtol=1e-9)
    np.testing.assert_allclose(ours.positions, ref.positions, atol=1e-9)
    np.testing.assert_allclose(ours.accelerations, ref.accelerations, atol=1e-6)


def test_compiled_cubic_evaluation_is_scipys(scene, rrt_path):
    """The parameterization samples the spline (toppra's cubic, or PCHIP) and its two
    derivatives in one compiled pass; it equals scipy's evaluation, at breakpoints, between
    them and past the ends."""
    from scipy.interpolate import CubicSpline

    from urplanner_core.planning.timing import (
        PchipPath,
        _cubic_pieces,
        _eval_cubic,
        _spline_paths,
    )

    robot = scene.robot
    cubic = _spline_paths(rrt_path, 0.05, robot.lower, robot.upper, 1e-9, 0.15)[0]()
    pchip = PchipPath(*cubic.waypoints)
    reference = CubicSpline(*cubic.waypoints)
    rng = np.random.default_rng(3)
    knots = cubic.waypoints[0]
    s = np.concatenate([knots, rng.uniform(-0.1, knots[-1] + 0.1, 200)])
    for order, ours in enumerate(_eval_cubic(*_cubic_pieces(cubic), s)):
        np.testing.assert_allclose(ours, reference(s, order), rtol=1e-9, atol=1e-9)
    for path in (cubic, pchip):
        knots = path.waypoints[0]
        s = np.concatenate([knots, rng.uniform(-0.1, knots[-1] + 0.1, 200)])
        for order, ours in enumerate(_eval_cubic(*_cubic_pieces(path), s)):
            np.testing.assert_allclose(ours, path(s, order), rtol=0, atol=1e-12)
    assert _cubic_pieces(object()) is None


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka"])
def test_direct_solver_loop_is_toppras_solve_to_the_bit(scene_name):
    """``rest_to_rest_velocities`` calls toppra's seidel solver stage by stage; its path
    velocities equal ``compute_parameterization``'s exactly, on fine and service grids,
    random paths and scalings."""
    from toppra import algorithm, constraint

    from urplanner_core.planning.timing import (
        _gridpoints,
        _spline_paths,
        rest_to_rest_velocities,
    )

    robot = load_scene(scene_name).robot
    rng = np.random.default_rng(7)
    for trial in range(8):
        lo, hi = robot.lower * 0.8, robot.upper * 0.8
        q = rng.uniform(lo, hi, size=(int(rng.integers(2, 6)), robot.dof))
        span = None if trial % 2 else 0.15
        path = _spline_paths(q, 0.05, robot.lower, robot.upper, 1e-9, span)[0]()
        scale = float(rng.uniform(0.1, 1.0))
        grid = _gridpoints(path, 1 + trial % 4, None if span is None else 0.075)

        def instance(path=path, scale=scale, grid=grid):
            return algorithm.TOPPRA(
                [
                    constraint.JointVelocityConstraint(robot.velocity_limits * scale),
                    constraint.JointAccelerationConstraint(robot.acceleration_limits * scale),
                ],
                path,
                gridpoints=grid,
                solver_wrapper="seidel",
            )

        ours = rest_to_rest_velocities(instance())
        reference = instance()
        reference.compute_parameterization(0.0, 0.0)
        assert ours is not None
        np.testing.assert_array_equal(ours, reference.problem_data.sd_vec)
        assert ours[0] == ours[-1] == 0.0 and np.all(ours[1:-1] > 0)


def test_time_scaling_keeps_the_path_and_stays_near_optimal(scene, rrt_path):
    """Uniform time scaling t -> k t: same path, within limits, close to TOPP-RA's time."""
    import toppra
    from toppra import algorithm, constraint

    from urplanner_core.planning.timing import _spline_paths

    robot = scene.robot
    traj = time_parameterize(robot, rrt_path, 0.25, 0.25)
    v_max, a_max = robot.velocity_limits * 0.25, robot.acceleration_limits * 0.25
    assert np.all(np.abs(traj.velocities) <= v_max * (1 + 1e-9))
    assert np.all(np.abs(traj.accelerations) <= a_max * (1 + 1e-9))
    # The time-optimal duration on toppra's own dense grid, with the full limits (its
    # constraints hold at grid points only, so this is a lower bound up to its gridding).
    path = _spline_paths(rrt_path, 0.05, robot.lower, robot.upper, 1e-9)[0]()
    optimal = algorithm.TOPPRA(
        [constraint.JointVelocityConstraint(v_max), constraint.JointAccelerationConstraint(a_max)],
        path,
        gridpoints=toppra.interpolator.propose_gridpoints(path, max_err_threshold=1e-4),
        parametrizer="ParametrizeConstAccel",
    ).compute_trajectory(0.0, 0.0)
    assert optimal.duration <= traj.duration <= 1.25 * optimal.duration
    # Every sample lies on the spline through the waypoints (the checked path).
    s = np.linspace(0.0, path.duration, 2001)
    on_path = path(s)
    gaps = np.linalg.norm(traj.positions[:, None, :] - on_path[None], axis=2).min(axis=1)
    assert gaps.max() < 0.01


def test_slower_scaling_takes_longer(scene, rrt_path):
    fast = time_parameterize(scene.robot, rrt_path, 1.0, 1.0)
    slow = time_parameterize(scene.robot, rrt_path, 0.25, 0.25)
    assert slow.duration > 2.0 * fast.duration


def test_timing_rejects_bad_input(scene, rrt_path):
    with pytest.raises(ValueError, match="scaling"):
        time_parameterize(scene.robot, rrt_path, 0.0, 0.5)
    with pytest.raises(ValueError, match="finite"):
        time_parameterize(scene.robot, np.full((3, scene.robot.dof), np.nan), 0.5, 0.5)
    assert issubclass(TimingError, ValueError)


def test_timing_of_a_single_configuration(scene):
    q = scene.start_configuration
    traj = time_parameterize(scene.robot, np.stack([q, q]), 0.5, 0.5)
    assert len(traj) == 1 and traj.duration == 0.0


# -- error codes ---------------------------------------------------------------------------


def test_error_codes_follow_moveit():
    assert (errors.SUCCESS, errors.PLANNING_FAILED, errors.TIMED_OUT) == (1, -1, -6)
    assert errors.START_STATE_IN_COLLISION == -10 and errors.GOAL_IN_COLLISION == -12
    assert errors.INVALID_GOAL_CONSTRAINTS == -16 and errors.INVALID_ROBOT_STATE == -17
    assert errors.FRAME_TRANSFORM_FAILURE == -21 and errors.START_STATE_INVALID == -26
    assert errors.NO_IK_SOLUTION == -31
    for status in interface.PlanStatus:
        assert errors.from_status(status) in errors.NAMES
    assert errors.from_status(interface.PlanStatus.NO_IK_SOLUTION) == errors.NO_IK_SOLUTION
    # One name, one meaning: the status is a string enum, the error code an int.
    assert interface.PlanStatus.PLANNING_FAILED == "planning_failed"
    assert errors.from_status(interface.PlanStatus.PLANNING_FAILED) == errors.PLANNING_FAILED
    assert not hasattr(interface, "PLANNING_FAILED")


def _with(goal, position=None, rotation=None):
    out = goal.copy()
    if position is not None:
        out[:3, 3] = position
    if rotation is not None:
        out[:3, :3] = rotation
    return out


def _last_row(goal):
    out = goal.copy()
    out[3, 0] = 1e-9
    return out


def bad_requests(scene, goal):
    q0 = scene.start_configuration
    robot = scene.robot
    out_of_limits = q0.copy()
    out_of_limits[3] = robot.upper[3] + 0.2
    in_table = q0.copy()
    in_table[1] = 1.7  # shoulder forward and down: the arm goes through the table
    in_table[3] = -0.3
    nan_goal = goal.copy()
    nan_goal[0, 3] = np.nan
    sheared = goal[:3, :3] + 1e-5 * np.triu(np.ones(3), 1)  # RᵀR off the identity by 1e-5
    return {
        "nan pose": (PlanningRequest(nan_goal, q0), errors.INVALID_GOAL_CONSTRAINTS),
        "scaled rotation": (
            PlanningRequest(_with(goal, rotation=1.1 * goal[:3, :3]), q0),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "reflection": (
            PlanningRequest(_with(goal, rotation=-goal[:3, :3]), q0),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "sheared rotation": (
            PlanningRequest(_with(goal, rotation=sheared), q0),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "projective last row": (
            PlanningRequest(_last_row(goal), q0), errors.INVALID_GOAL_CONSTRAINTS
        ),
        "out of reach": (PlanningRequest(_with(goal, [3.0, 0.0, 0.5]), q0), errors.NO_IK_SOLUTION),
        "inside the table": (
            PlanningRequest(_with(goal, [0.35, 0.2, -0.03]), q0),
            errors.GOAL_IN_COLLISION,
        ),
        "inside a bin wall": (
            PlanningRequest(_with(goal, [0.80, 0.0, 0.12]), q0),
            errors.GOAL_IN_COLLISION,
        ),
        "start out of limits": (
            PlanningRequest(goal, out_of_limits),
            errors.START_STATE_INVALID,
        ),
        "start in collision": (PlanningRequest(goal, in_table), errors.START_STATE_IN_COLLISION),
        "start wrong size": (PlanningRequest(goal, q0[:6]), errors.INVALID_ROBOT_STATE),
        "start nan": (PlanningRequest(goal, np.full(7, np.nan)), errors.INVALID_ROBOT_STATE),
        "velocity scaling 7": (
            PlanningRequest(goal, q0, velocity_scaling=7.0),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "velocity scaling 1e-4": (
            PlanningRequest(goal, q0, velocity_scaling=1e-4),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "acceleration scaling -1": (
            PlanningRequest(goal, q0, acceleration_scaling=-1.0),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "negative tolerance": (
            PlanningRequest(goal, q0, position_tolerance=-0.01),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "nan timeout": (
            PlanningRequest(goal, q0, timeout=float("nan")),
            errors.INVALID_GOAL_CONSTRAINTS,
        ),
        "unknown policy": (PlanningRequest(goal, q0, policy="nope"), errors.PLANNING_FAILED),
    }


BAD = [
    "nan pose",
    "scaled rotation",
    "reflection",
    "sheared rotation",
    "projective last row",
    "out of reach",
    "inside the table",
    "inside a bin wall",
    "start out of limits",
    "start in collision",
    "start wrong size",
    "start nan",
    "velocity scaling 7",
    "velocity scaling 1e-4",
    "acceleration scaling -1",
    "negative tolerance",
    "nan timeout",
    "unknown policy",
]


@pytest.mark.parametrize("case", BAD)
def test_bad_request_answered_with_its_code(scene, goal, pipeline, case):
    request, code = bad_requests(scene, goal)[case]
    response = pipeline.plan(request)
    assert response.error_code == code, response.message
    assert response.message
    assert response.trajectory is None


def test_start_in_collision_case_really_collides(scene):
    in_table = bad_requests(scene, scene.goal_in_base(np.zeros(3), np.eye(3)))[
        "start in collision"
    ]
    assert check_path(scene, in_table[0].q_start[None]).min_distance <= 0.0


def test_tiny_timeout_is_timed_out(scene, goal, pipeline):
    response = pipeline.plan(PlanningRequest(goal, scene.start_configuration, timeout=1e-6))
    assert response.error_code == errors.TIMED_OUT, response.message


# -- planning ------------------------------------------------------------------------------


def assert_verified(scene, response, request, vel=0.25, acc=0.25):
    traj = response.trajectory
    robot = scene.robot
    assert response.error_code == errors.SUCCESS, response.message
    np.testing.assert_array_equal(traj.positions[0], request.q_start)
    assert traj.times[0] == 0.0 and np.all(np.diff(traj.times) > 0)
    np.testing.assert_array_equal(traj.velocities[-1], 0.0)
    assert np.all(np.abs(traj.velocities) <= robot.velocity_limits * vel + 1e-6)
    assert np.all(np.abs(traj.accelerations) <= robot.acceleration_limits * acc + 1e-6)
    assert np.all(robot.within_limits(traj.positions))
    exact = check_path(scene, traj.positions, 0.01)
    assert exact.min_distance > 0.0
    assert response.min_clearance == pytest.approx(exact.min_distance, abs=5e-3)
    tcp = robot.tcp_pose(traj.positions[-1])
    assert np.linalg.norm(tcp[:3, 3] - request.base_T_goal[:3, 3]) <= scene.position_tolerance
    assert response.path_length > np.linalg.norm(
        tcp[:3, 3] - robot.tcp_pose(request.q_start)[:3, 3]
    )


def test_fallback_engaged_when_the_policy_fails(scene, goal, pipeline):
    request = PlanningRequest(goal, scene.start_configuration, timeout=60.0)
    response = pipeline.plan(request)
    assert_verified(scene, response, request)
    assert response.used_fallback and response.policy_used == "rrtconnect"
    assert pipeline.default_policy == "untrained"
    # The actor's rollout, APE2's and one APE2 retry, both through the region's centre,
    # both after backing off 5 and 10 cm (the start is the scene's: no home stage; the goal
    # is in the trained space: no proxy) were tried first, each with its reason.
    assert len(response.attempts) == 10
    assert response.attempts[0].startswith("urplanner:untrained:")
    assert "+ape2" in response.attempts[1]
    assert "+ape2" in response.attempts[2]
    assert response.attempts[3].startswith("urplanner:untrained+via: leg to the region")
    assert response.attempts[4].startswith("urplanner:untrained+ape2+via: leg to the region")
    assert all("+retreat: rollout after backing off" in a for a in response.attempts[5:9])
    assert response.attempts[9] == "rrtconnect: verified"


def test_rollout_order_is_configurable(scene, goal, untrained_policy):
    config = PipelineConfig(rollout_order=("ape2",), retries=0, stages=without("via", "retreat"))
    response = PlanningPipeline(scene, untrained_policy.parent, config).plan(
        PlanningRequest(goal, scene.start_configuration, timeout=60.0)
    )
    assert response.success and response.used_fallback
    assert len(response.attempts) == 2 and "+ape2" in response.attempts[0]
    with pytest.raises(ValueError, match="rollout_order"):
        PipelineConfig(rollout_order=("mu",))


def test_explicit_policy_and_scaling(scene, goal, pipeline):
    request = PlanningRequest(
        goal,
        scene.start_configuration,
        policy="untrained",
        velocity_scaling=0.5,
        acceleration_scaling=1.0,
    )
    response = pipeline.plan(request)
    assert_verified(scene, response, request, 0.5, 1.0)


def test_fallback_off_answers_planning_failed(scene, goal, untrained_policy):
    pipe = PlanningPipeline(scene, untrained_policy, PipelineConfig(retries=0, fallback=False))
    response = pipe.plan(PlanningRequest(goal, scene.start_configuration))
    assert response.error_code == errors.PLANNING_FAILED
    assert "disabled" in response.message and "untrained" in response.message


def test_no_policy_plans_with_the_fallback(scene, goal):
    pipe = PlanningPipeline(scene, None)
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipe.plan(request)
    assert_verified(scene, response, request)
    assert response.used_fallback


def test_policy_of_another_scene_is_skipped(goal, untrained_policy):
    other = load_scene("scaling_4")
    pipe = PlanningPipeline(other, untrained_policy)
    assert pipe.default_policy is None and "untrained" in pipe.skipped
    assert pipe.for_other_scenes == {"untrained"}
    response = pipe.plan(PlanningRequest(goal, other.start_configuration, policy="untrained"))
    assert response.error_code == errors.PLANNING_FAILED and "trained for" in response.message


def test_corrupt_policy_in_a_library_is_skipped_as_unreadable(scene, untrained_policy, tmp_path):
    import shutil

    shutil.copy(untrained_policy, tmp_path / "good.pt")
    (tmp_path / "broken.pt").write_bytes(b"not a policy")
    pipe = PlanningPipeline(scene, tmp_path)
    assert pipe.default_policy == "good"
    assert "broken" in pipe.skipped and "broken" not in pipe.for_other_scenes
    # The policy named after the scene wins over "default", which wins over the first name.
    from urplanner_core.scene.scene import scene_from_dict

    cell = scene_from_dict(scene.to_dict(), None, name="cell", robot=scene.robot)
    assert cell.content_hash == scene.content_hash  # a name is not content
    shutil.copy(untrained_policy, tmp_path / "a_first.pt")
    shutil.copy(untrained_policy, tmp_path / "default.pt")
    assert PlanningPipeline(cell, tmp_path).default_policy == "default"
    shutil.copy(untrained_policy, tmp_path / "cell.pt")
    assert PlanningPipeline(cell, tmp_path).default_policy == "cell"


def test_never_returns_a_colliding_trajectory(scene, pipeline):
    """Random goals in and around the bin: every success passes the exact check."""
    rng = np.random.default_rng(7)
    positions, rotations = scene.target_region.sample(rng, 4)
    for p, r in zip(positions, rotations, strict=True):
        goal = scene.goal_in_base(p + rng.uniform(-0.05, 0.05, 3), r)
        request = PlanningRequest(goal, scene.start_configuration, timeout=3.0)
        response = pipeline.plan(request, np.random.default_rng(1))
        if response.success:
            assert check_path(scene, response.trajectory.positions, 0.01).min_distance > 0.0
        else:
            assert response.trajectory is None and response.message


def test_concurrent_requests(scene, goal, pipeline):
    # A generous timeout: the fallbacks take turns (OMPL runs under a lock), and a busy CI
    # machine must not turn that into a timeout.
    request = PlanningRequest(goal, scene.start_configuration, timeout=60.0)
    results = [None] * 3

    def worker(i):
        results[i] = pipeline.plan(request, np.random.default_rng(i))

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for response in results:
        assert_verified(scene, response, request)


def test_config_validation():
    with pytest.raises(ValueError, match="velocity_scaling"):
        PipelineConfig(velocity_scaling=2.0)
    with pytest.raises(ValueError, match="retries"):
        PipelineConfig(retries=-1)


def test_via_the_region_centre_joins_two_rollouts(scene, untrained_policy):
    """A goal the direct rollouts miss is answered through the region's centre: two legs of
    the same planner, the second from where the first stopped, verified as one path."""
    from urplanner_core.planning.interface import PlanResult, PlanStatus

    region = scene.target_region
    via = scene.goal_in_base(region.center, region.rotation)
    goal = scene.goal_in_base(region.center + np.array([0.06, 0.05, 0.0]), region.rotation)
    rrt = OmplPlanner()
    leg_a = rrt.plan(scene, via, scene.start_configuration, np.random.default_rng(1)).path
    leg_b = rrt.plan(scene, goal, leg_a.end, np.random.default_rng(2)).path
    calls = []

    class Legs:
        name = "urplanner:fake"

        def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
            calls.append((base_T_goal, np.array(q_start)))
            if np.allclose(base_T_goal, via) and np.allclose(q_start, scene.start_configuration):
                return PlanResult(leg_a, "", 0.0)
            if np.allclose(base_T_goal, goal) and np.allclose(q_start, leg_a.end):
                return PlanResult(leg_b, "", 0.0)
            return PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)

    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",))
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(Legs()))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[0] == "urplanner:fake: not reached"
    assert response.attempts[-1].startswith("urplanner:fake+via: verified")
    assert not response.used_fallback and response.policy_used == "untrained"
    assert len(calls) == 3  # direct, leg to the centre, leg from where it stopped
    assert_verified(scene, response, request)
    off = PlanningPipeline(scene, untrained_policy.parent,
                           replace(config, stages=without("via")), rollout_planners=fakes(Legs()))
    assert not off.plan(request).success


def test_request_defaults_change_between_requests(scene, goal):
    pipe = PlanningPipeline(scene, None, PipelineConfig(fallback=False))
    q0 = scene.start_configuration
    tight = PlanningRequest(goal, q0, position_tolerance=5e-4)
    assert pipe.plan(tight).error_code != errors.INVALID_GOAL_CONSTRAINTS
    with pytest.raises(ValueError, match="min_position_tolerance"):
        pipe.set_request_defaults(min_position_tolerance=2e-3)  # above the 1 mm default
    with pytest.raises(ValueError, match="not a request default: retries"):
        pipe.set_request_defaults(retries=0)
    assert pipe.config == PipelineConfig(fallback=False)
    new = pipe.set_request_defaults(min_position_tolerance=2e-3, position_tolerance=5e-3)
    assert pipe.config is new and new.position_tolerance == 5e-3 and new.fallback is False
    response = pipe.plan(tight)
    assert response.error_code == errors.INVALID_GOAL_CONSTRAINTS
    assert "0.002 m" in response.message


def test_proxy_goal_is_the_nearest_pose_of_the_trained_space(scene, untrained_policy):
    """Inside the region grown by the policy's goal margin, within the orientation range:
    no proxy. Outside: the position is clamped into the grown region and the yaw into the
    range, and nothing farther than ``proxy_max_offset`` gets a proxy."""
    from scipy.spatial.transform import Rotation

    from urplanner_core.scene.scene import rpy_matrix

    pipeline = PlanningPipeline(scene, untrained_policy.parent, PipelineConfig())
    region = scene.target_region
    yaw_limit = float(region.orientation_range[2])
    assert yaw_limit > 0
    inside = scene.goal_in_base(region.center, region.rotation @ rpy_matrix(
        np.array([0.0, 0.0, 0.9 * yaw_limit])))
    assert pipeline.proxy_goal("untrained", inside) is None
    turned = region.rotation @ rpy_matrix(np.array([0.0, 0.0, yaw_limit + 0.5]))
    position = region.center + np.array([0.0, 0.5 * region.size[1] + 0.03, 0.0])
    proxy = pipeline.proxy_goal("untrained", scene.goal_in_base(position, turned))
    assert proxy is not None
    world = np.linalg.inv(scene.base_T_world) @ proxy
    # The untrained policy file has no call metadata: margin 0, the region's own edge.
    assert world[1, 3] == pytest.approx(region.center[1] + 0.5 * region.size[1])
    assert world[0, 3] == pytest.approx(region.center[0])
    yaw = Rotation.from_matrix(region.rotation.T @ world[:3, :3]).as_euler("xyz")
    assert yaw == pytest.approx([0.0, 0.0, yaw_limit], abs=1e-9)
    far = region.center + np.array([0.0, 0.5 * region.size[1] + 0.3, 0.0])
    assert pipeline.proxy_goal("untrained", scene.goal_in_base(far, region.rotation)) is None


def test_the_trained_space_test_answers_as_scipys_angles(scene, untrained_policy):
    """``in_trained_space`` (plain float arithmetic, run on every request) agrees with the
    scipy ``Rotation`` test it short-cuts, on goals inside, outside and at the edges of the
    region and the orientation range; at pitch ±90° it defers to scipy (``False``)."""
    from scipy.spatial.transform import Rotation

    from urplanner_core.agents.policy import load_policy
    from urplanner_core.planning.stages.aims import in_trained_space
    from urplanner_core.scene.scene import rpy_matrix

    policy = load_policy(untrained_policy, scene)
    region = scene.target_region
    limit = np.array([0.2, 0.15, float(region.orientation_range[2])])
    wide = replace(scene, target_region=replace(region, orientation_range=limit))
    rng = np.random.default_rng(4)
    agree = {True: 0, False: 0}
    for k in range(600):
        position = region.center + (rng.random(3) - 0.5) * region.size * 1.4
        rpy = (rng.random(3) * 2 - 1) * limit * 1.4
        if k % 5 == 0:  # exactly on an edge of the range
            rpy[k % 3] = limit[k % 3] * np.sign(rpy[k % 3])
        world_T_goal = np.eye(4)
        world_T_goal[:3, :3] = region.rotation @ rpy_matrix(rpy)
        world_T_goal[:3, 3] = position
        angles = Rotation.from_matrix(region.rotation.T @ world_T_goal[:3, :3]).as_euler("xyz")
        half = 0.5 * region.size
        expected = bool(np.all(np.abs(position - region.center) <= half)
                        and np.all(np.abs(angles) <= limit + 1e-9))
        assert in_trained_space(wide, policy, world_T_goal) == expected, (position, rpy)
        agree[expected] += 1
    assert min(agree.values()) > 100  # both answers were exercised
    upright = np.eye(4)
    upright[:3, :3] = region.rotation @ rpy_matrix(np.array([0.0, np.pi / 2, 0.0]))
    upright[:3, 3] = region.center
    assert not in_trained_space(wide, policy, upright)


class _ReachesOnly:
    """A fake rollout planner that answers ``path`` for the goal ``target`` only (every
    goal it is asked for lands in ``aimed``) and fails for any other."""

    name = "urplanner:fake"

    def __init__(self, target, path, aimed):
        self.target, self.path, self.aimed = target, path, aimed

    def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
        from urplanner_core.planning.interface import PlanResult, PlanStatus

        self.aimed.append(base_T_goal)
        if np.allclose(base_T_goal, self.target):
            return PlanResult(self.path, "", 0.0)
        return PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)


def _turned_goal(scene):
    """A goal of the region turned 0.4 rad beyond the yaw range: it has a proxy."""
    from urplanner_core.scene.scene import rpy_matrix

    region = scene.target_region
    turned = region.rotation @ rpy_matrix(
        np.array([0.0, 0.0, float(region.orientation_range[2]) + 0.4]))
    return scene.goal_in_base(region.center + np.array([0.0, 0.0, 0.03]), turned)


def test_a_goal_outside_the_trained_space_is_reached_through_its_proxy(scene, untrained_policy):
    """The direct rollout aims at the proxy (in its training distribution); the terminal
    stage, its capture radius widened by the proxy's offset, turns and moves the TCP onto
    the real goal; the answer is verified against the real goal and is the policy's own
    rollout (no later stage). With ``proxy_first`` off the direct rollout aims at the goal
    and the ``proxy`` stage at the proxy."""
    goal = _turned_goal(scene)
    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",),
                            stages=without("via"))
    proxy = PlanningPipeline(scene, untrained_policy.parent, config).proxy_goal("untrained", goal)
    assert proxy is not None
    to_proxy = OmplPlanner().plan(
        scene, proxy, scene.start_configuration, np.random.default_rng(3)).path
    request = PlanningRequest(goal, scene.start_configuration)
    aimed = []
    fake = _ReachesOnly(proxy, to_proxy, aimed)
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(fake))
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake: verified")
    assert len(aimed) == 1 and np.allclose(aimed[0], proxy)
    assert rollout_answered(response)
    assert_verified(scene, response, request)

    aimed.clear()
    later = PlanningPipeline(scene, untrained_policy.parent, replace(config, proxy_first=False),
                             rollout_planners=fakes(fake))
    response = later.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+proxy: verified")
    assert np.allclose(aimed[0], goal) and np.allclose(aimed[1], proxy)
    assert not rollout_answered(response)
    assert_verified(scene, response, request)
    for flag in (True, False):
        off = PlanningPipeline(scene, untrained_policy.parent,
                               replace(config, stages=without("via", "proxy"), proxy_first=flag),
                               rollout_planners=fakes(fake))
        assert not off.plan(request).success  # no proxy stage: nothing aims at the proxy


def test_with_proxy_first_the_proxy_stage_tries_the_goal_itself(scene, untrained_policy):
    """A policy that reaches the turned goal itself but not its proxy: the direct rollout
    (toward the proxy) misses, and the ``proxy`` stage's rollout toward the goal answers."""
    goal = _turned_goal(scene)
    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",),
                            stages=without("via"))
    proxy = PlanningPipeline(scene, untrained_policy.parent, config).proxy_goal("untrained", goal)
    to_goal = OmplPlanner().plan(
        scene, goal, scene.start_configuration, np.random.default_rng(3)).path
    aimed = []
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(_ReachesOnly(goal, to_goal, aimed)))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[0].startswith("urplanner:fake: not reached")
    assert response.attempts[-1].startswith("urplanner:fake+proxy: verified")
    assert np.allclose(aimed[0], proxy) and np.allclose(aimed[1], goal)
    assert_verified(scene, response, request)


def test_home_stage_goes_back_to_the_trained_start(scene, goal, untrained_policy):
    """From a start the rollouts fail from, a straight joint line to the scene's start
    configuration and the rollout from there answer; the path begins at the request's
    start."""
    from urplanner_core.planning.interface import PlanResult, PlanStatus

    home = scene.start_configuration
    q0 = home + np.array([0.1, -0.1, 0.1, 0.1, -0.1, 0.1, 0.1])
    from_home = OmplPlanner().plan(scene, goal, home, np.random.default_rng(4)).path

    class Rollout:
        name = "urplanner:fake"

        def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
            if np.allclose(q_start, home):
                return PlanResult(from_home, "", 0.0)
            return PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)

    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",))
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(Rollout()))
    request = PlanningRequest(goal, q0)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+home: verified")
    assert np.allclose(response.trajectory.positions[0], q0)
    assert_verified(scene, response, request)
    off = PlanningPipeline(scene, untrained_policy.parent,
                           replace(config, stages=without("home")),
                           rollout_planners=fakes(Rollout()))
    assert not off.plan(request).success


def test_learned_stages_leave_the_fallback_its_time(scene, goal, untrained_policy):
    """With the fallback on, no learned rollout starts after ``learned_budget``: a slow,
    failing policy is given up and RRTConnect answers within the request's timeout. The
    pipeline's clock is injected: each fake rollout takes 0.3 s of it."""
    from urplanner_core.planning.interface import PlanResult, PlanStatus

    calls = []
    clock = _Clock()

    class Slow:
        name = "urplanner:slow"

        def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
            calls.append(timeout)
            clock.now += 0.3
            return PlanResult(None, "not reached", 0.3, PlanStatus.PLANNING_FAILED)

    config = PipelineConfig(learned_budget=0.5, retries=3)
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(Slow()), clock=clock)
    response = pipeline.plan(PlanningRequest(goal, scene.start_configuration))
    assert response.success and response.used_fallback, response.message
    # The actor's rollout at 0 s (0.5 s left), APE2's at 0.3 s (0.2 s left); none after.
    assert calls == pytest.approx([0.5, 0.2])
    assert "learned: stopped at its 0.5 s budget" in response.attempts
    with pytest.raises(ValueError, match="learned_budget"):
        PipelineConfig(learned_budget=0.0)


class _Clock:
    """An injected clock that only moves when a test moves it."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class _Never:
    name = "urplanner:fake"

    def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
        from urplanner_core.planning.interface import PlanResult, PlanStatus

        return PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)


def test_servo_stage_answers_a_short_move_the_rollouts_miss(scene, untrained_policy):
    """A goal 8 cm from the start's TCP (beyond the rollouts' 5 cm capture): the terminal
    stage's checked servo from the start itself answers; with the ``servo`` stage off
    nothing does."""
    q0 = scene.start_configuration
    goal = scene.robot.tcp_pose(q0)
    goal[:3, 3] += np.array([0.0, 0.0, 0.08])
    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",),
                            stages=without("via", "home", "retreat"))
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(_Never()))
    request = PlanningRequest(goal, q0)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+servo: verified")
    assert_verified(scene, response, request)
    off = PlanningPipeline(scene, untrained_policy.parent,
                           replace(config, stages=without("via", "home", "retreat", "servo")),
                           rollout_planners=fakes(_Never()))
    assert not off.plan(request).success


def test_retreat_stage_backs_off_along_the_tool_axis_first(scene, goal, untrained_policy):
    """From a start the rollouts fail from, the TCP backs off 5 cm along its tool axis
    (checked servo) and the rollout from there answers; the path starts at the request's
    start."""
    from urplanner_core.planning.interface import PlanResult, PlanStatus

    robot = scene.robot
    q0 = scene.start_configuration
    tcp = robot.tcp_pose(q0)
    back = tcp[:3, 3] - 0.05 * tcp[:3, 2]
    rrt = OmplPlanner()
    starts = []

    class FromBackedOff:
        name = "urplanner:fake"

        def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
            starts.append(np.array(q_start))
            if np.linalg.norm(robot.tcp_pose(q_start)[:3, 3] - back) < 0.006:
                return rrt.plan(scene, base_T_goal, q_start, np.random.default_rng(5))
            return PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)

    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",),
                            stages=without("via"))
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(FromBackedOff()))
    request = PlanningRequest(goal, q0)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+retreat: verified")
    assert np.allclose(response.trajectory.positions[0], q0)
    # The last rollout started from the backed-off state (the shortcut may then drop it).
    assert np.linalg.norm(robot.tcp_pose(starts[-1])[:3, 3] - back) < 0.006
    assert not in_collision(scene, starts[-1][None])[0]
    assert_verified(scene, response, request)
    off = PlanningPipeline(scene, untrained_policy.parent,
                           replace(config, stages=without("via", "retreat")),
                           rollout_planners=fakes(FromBackedOff()))
    assert not off.plan(request).success


def test_home_stage_turns_the_flange_joint_home_when_the_joint_line_is_blocked():
    """A start the terminal stage's unwind left with the iiwa's A7 a turn from home, beside
    a box that blocks the straight joint line to the scene's start: the home stage then
    turns the flange joint alone to its home value (a checked line) and rolls out from
    there."""
    from urplanner_core.env.segments import SegmentChecker
    from urplanner_core.planning.interface import PlanResult
    from urplanner_core.planning.path import JointPath
    from urplanner_core.planning.stages.home import Home

    kuka = load_scene("scenario1_kuka")
    home = kuka.start_configuration
    q0 = np.array([0.4, 1.12, -0.58, -1.13, 0.6, 1.05, -2.95])
    checker = SegmentChecker(kuka)
    assert not checker.segments_free(q0, home[None], 0.01)[0]  # the straight line is blocked
    starts = []

    class Rollout:
        name = "urplanner:fake"

        def plan(self, scene_, base_T_goal, q_start, rng, timeout=None):
            starts.append(np.array(q_start))
            names = tuple(kuka.robot.joint_names)
            return PlanResult(JointPath(names, np.stack([q_start, q_start]), self.name, 0.0),
                              "", 0.0)

    target = kuka.robot.tcp_pose(home)
    ctx = _context(kuka, target, q0, checker, (Rollout(), Rollout()))
    out = Home().attempt(ctx, Rollout(), np.random.default_rng(0), target)
    assert out is not None and out.path is not None
    spun = q0.copy()
    spun[-1] = home[-1]
    np.testing.assert_allclose(starts[0], spun)
    np.testing.assert_allclose(out.path.positions[0], q0)
    assert checker.segments_free(q0, spun[None], 0.01)[0]


def test_a_turned_goal_is_also_tried_through_its_upright_pose(scene, untrained_policy):
    """A goal inside the orientation range whose rollouts fail is reached through the pose
    at its position with the region's nominal orientation; the terminal stage turns the
    wrist onto the real goal, and the answer is verified against it. An upright goal, or
    one whose proxy is upright already, gets no such pose; the ``nominal`` stage switches it."""
    from urplanner_core.scene.scene import rpy_matrix

    region = scene.target_region
    yaw = 0.8 * float(region.orientation_range[2])
    goal = scene.goal_in_base(region.center + np.array([0.03, 0.0, 0.0]),
                              region.rotation @ rpy_matrix(np.array([0.0, 0.0, yaw])))
    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",),
                            stages=without("via", "home", "retreat"))
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config)
    assert pipeline.proxy_goal("untrained", goal) is None  # inside the trained space
    upright = pipeline.nominal_goal("untrained", goal)
    assert upright is not None
    np.testing.assert_allclose(upright[:3, 3], goal[:3, 3])
    world = np.linalg.inv(scene.base_T_world) @ upright
    np.testing.assert_allclose(world[:3, :3], region.rotation, atol=1e-12)
    assert pipeline.nominal_goal("untrained", upright) is None
    to_upright = OmplPlanner().plan(
        scene, upright, scene.start_configuration, np.random.default_rng(3)).path
    fake = _ReachesOnly(upright, to_upright, [])
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(fake))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+nominal: verified")
    assert_verified(scene, response, request)
    off = PlanningPipeline(scene, untrained_policy.parent,
                           replace(config, stages=without("via", "home", "retreat", "nominal")),
                           rollout_planners=fakes(fake))
    assert not off.plan(request).success


def _context(scene, goal, q_start, segments, planners, config=None, clock=None):
    """A stage context for a request from ``q_start`` to ``goal`` without a deadline."""
    from urplanner_core.planning.request import Resolved
    from urplanner_core.planning.stages.base import StageContext
    from urplanner_core.verify import new_exact_clearance

    request = Resolved(goal, np.asarray(q_start, float), 0.25, 0.25, 1e-3, 0.01, 5.0)
    return StageContext(
        scene, config or PipelineConfig(), request, clock or _Clock(), 0.0, 1e9, 1e9,
        np.random.default_rng(0), segments, new_exact_clearance(scene), "fake", None, planners,
    )


# -- the chain -----------------------------------------------------------------------------


def test_default_chain_alone_orders_the_stages_and_stages_switch_them():
    from urplanner_core.planning.chain import default_chain

    full = default_chain(PipelineConfig()).names
    assert full == (
        "rollouts", "servo", "demos", "proxy", "nominal", "via", "home", "retreat", "retreat",
        "via", "home", "retreat", "retreat", "fallback",
    )
    assert default_chain(PipelineConfig(stages=())).names == ("rollouts", "fallback")
    assert default_chain(PipelineConfig(stages=("home", "servo"))).names == (
        "rollouts", "servo", "home", "fallback"
    )
    with pytest.raises(ValueError, match="unknown stages"):
        PipelineConfig(stages=("warp",))
    # The terminal stage's options are stages too: off, the settings every terminal stage
    # of a request runs with lose them.
    bare = PipelineConfig(stages=without("escape", "unwind")).terminal_settings
    assert bare.escape_samples == 0 and bare.limit_recoveries == 0 and not bare.unwind
    assert PipelineConfig().terminal_settings == PipelineConfig().terminal


class _FakeStage:
    """A stage that yields the given candidates, recording how many it was asked for."""

    def __init__(self, name, candidates):
        self.name, self._candidates, self.yielded = name, candidates, 0

    def candidates(self, ctx):
        for candidate in self._candidates:
            self.yielded += 1
            yield candidate


def test_a_chain_of_fake_stages_answers_with_the_first_verified_candidate(
    scene, goal, rrt_path
):
    """The pipeline is a loop over its chain: each candidate through the finishers as its
    stage yields it, the first that passes answers, and later candidates are never made."""
    from urplanner_core.planning.chain import Chain, default_chain
    from urplanner_core.planning.interface import PlanResult, PlanStatus
    from urplanner_core.planning.path import JointPath
    from urplanner_core.planning.stages.base import Candidate

    names = tuple(scene.robot.joint_names)
    fail = PlanResult(None, "not reached", 0.0, PlanStatus.PLANNING_FAILED)
    # A classical path through the table: the exact check refuses it.
    q_hit = np.array(rrt_path)
    q_hit[len(q_hit) // 2] = bad_requests(scene, goal)["start in collision"][0].q_start
    hit = PlanResult(JointPath(names, q_hit, "fake", 0.0), "", 0.0)
    good = PlanResult(JointPath(names, np.array(rrt_path), "fake", 0.0), "", 0.0)
    first = _FakeStage("first", [Candidate("a", fail, None, "x"), Candidate("b", hit, None, "x")])
    second = _FakeStage(
        "second", [Candidate("c", good, None, "y"), Candidate("d", good, None, "z")]
    )
    chain = Chain((first, second), default_chain(PipelineConfig()).finishers)
    clock = _Clock()
    pipeline = PlanningPipeline(scene, None, PipelineConfig(), chain=chain, clock=clock)
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert response.success and response.policy_used == "y", response.message
    assert response.attempts[0] == "a: not reached"
    assert response.attempts[1].startswith("b: path: exact check: ")
    assert response.attempts[2] == "c: verified"
    assert second.yielded == 1 and response.planning_time == 0.0  # the clock did not move
    assert_verified(scene, response, request)
    # Nothing verified: the failure lists every candidate.
    only = Chain((first,), chain.finishers)
    failed = PlanningPipeline(scene, None, PipelineConfig(), chain=only).plan(request)
    assert failed.error_code == errors.PLANNING_FAILED and len(failed.attempts) == 2


def test_the_readme_example_stage_is_one_module_and_one_line(scene, goal, untrained_policy):
    """The README's example stage, as written there, in a chain after the rollouts: its
    candidate (a rollout to the pre-grasp pose, finished by the terminal stage) answers."""
    from pathlib import Path

    from urplanner_core.planning.chain import Chain, default_chain

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    start = readme.index("# planning/stages/approach.py")
    code = readme[start : readme.index("```", start)]
    assert len(code.splitlines()) <= 25
    namespace: dict = {}
    exec(compile(code, "approach.py", "exec"), namespace)  # noqa: S102 (the repo's README)
    pre = goal.copy()
    pre[:3, 3] -= 0.03 * goal[:3, 2]
    to_pre = OmplPlanner().plan(scene, pre, scene.start_configuration, np.random.default_rng(3))
    aimed = []
    fake = _ReachesOnly(pre, to_pre.path, aimed)
    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",), stages=())
    base = default_chain(config)
    chain = Chain((base.stages[0], namespace["Approach"](), *base.stages[1:]), base.finishers)
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config, chain=chain,
                                rollout_planners=fakes(fake))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert response.success, response.message
    assert response.attempts[-1].startswith("urplanner:fake+approach: verified")
    assert np.allclose(aimed[-1], pre)
    assert_verified(scene, response, request)


def test_the_terminal_stage_backs_up_the_rollout_when_refused_at_its_end(
    scene, untrained_policy, monkeypatch
):
    """Refused from the rollout's last waypoint (its last steps crowd an obstacle), the
    terminal stage is tried from earlier waypoints within its capture radius, and the
    answer is the rollout cut there plus that servo, verified as any other."""
    from urplanner_core.planning import finish as finish_module
    from urplanner_core.planning.terminal import TerminalResult

    robot = scene.robot
    q_goal = scene.start_configuration + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    goal = robot.tcp_pose(q_goal)
    t = np.linspace(0.0, 0.97, 40)[:, None]
    rollout = scene.start_configuration + t * (q_goal - scene.start_configuration)
    tcp = robot.tcp_pose(rollout)[:, :3, 3]
    assert np.linalg.norm(tcp[-6:] - goal[:3, 3], axis=1).max() < 0.05  # in the capture
    tried = []

    def servo(scene_, q_from, base_T_goal, *_args):
        tried.append(np.array(q_from))
        if np.array_equal(q_from, rollout[-1]):
            return TerminalResult(np.zeros((0, robot.dof)), 0.01, 0.0, False,
                                  "terminal stage refused: fake wall")
        if len(tried) < 3:  # the first earlier waypoint is refused as well
            return TerminalResult(np.zeros((0, robot.dof)), 0.01, 0.0, False, "refused")
        line = q_from + np.linspace(0.0, 1.0, 6)[1:, None] * (q_goal - q_from)
        return TerminalResult(line, 0.0, 0.0, True)

    monkeypatch.setattr(finish_module, "terminal_stage", servo)

    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",), shortcut=False)
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(FixedRollout(robot, rollout)))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    assert_verified(scene, response, request)
    assert "terminal stage from waypoint" in response.attempts[-1]
    assert "fake wall" in response.attempts[-1]
    cut = next(i for i in range(len(rollout)) if np.array_equal(rollout[i], tried[2]))
    assert cut < len(rollout) - 1
    np.testing.assert_array_equal(response.path.positions[: cut + 1], rollout[: cut + 1])
    assert len(tried) == 3


@pytest.mark.parametrize("short", [0.97, 0.5])
def test_a_refused_terminal_stage_joins_the_nearest_free_goal_configuration(
    scene, untrained_policy, monkeypatch, short
):
    """Where the TCP servo is refused from every tried waypoint, a rollout that ended within
    the capture radius is joined onto the collision-free IK solution of the goal nearest its
    end by a checked joint line; one that ended farther away is not (no candidate then)."""
    from urplanner_core.planning import finish as finish_module
    from urplanner_core.planning.terminal import TerminalResult

    robot = scene.robot
    q_goal = scene.start_configuration + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    goal = robot.tcp_pose(q_goal)
    rollout = scene.start_configuration + np.linspace(0.0, short, 40)[:, None] * (
        q_goal - scene.start_configuration
    )
    gap = np.linalg.norm(robot.tcp_pose(rollout[-1])[:3, 3] - goal[:3, 3])
    capture = TerminalConfig().capture_radius
    assert (gap < capture) == (short > 0.9)

    def refused(*_args):
        return TerminalResult(np.zeros((0, robot.dof)), 0.01, 0.0, False,
                              "terminal stage refused: fake wall")

    monkeypatch.setattr(finish_module, "terminal_stage", refused)

    config = PipelineConfig(fallback=False, retries=0, rollout_order=("actor",), shortcut=False,
                            stages=())
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(FixedRollout(robot, rollout)))
    request = PlanningRequest(goal, scene.start_configuration)
    response = pipeline.plan(request)
    if short < 0.9:
        assert not response.success
        assert not any("goal configuration" in a for a in response.attempts)
        return
    assert_verified(scene, response, request)
    assert "goal configuration (IK from the rollout's end)" in response.attempts[-1]
    assert "fake wall" in response.attempts[-1]
    np.testing.assert_array_equal(response.path.positions[:40], rollout)
    assert not in_collision(scene, response.path.positions[40:]).any()  # the joined line


@pytest.mark.parametrize("shield", [True, False])
def test_the_ape2_rollout_never_steps_into_an_obstacle_while_a_candidate_step_is_free(
    scene, untrained_policy, monkeypatch, shield
):
    """The APE2 rollout's shield: where V_HPE prefers a candidate whose step overlaps an
    expanded box and another candidate's step is free, the free one is taken (without the
    shield, the overlapping one is, and the rollout ends there)."""
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.planning.learned import LearnedPlanner

    in_table = bad_requests(scene, scene.goal_in_base(np.zeros(3), np.eye(3)))[
        "start in collision"
    ][0].q_start
    free = scene.start_configuration
    assert in_collision(scene, in_table[None])[0] and not in_collision(scene, free[None])[0]
    lo, hi = 0.0, 1.0  # the last free point of the joint line from the start into the table
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        hit = in_collision(scene, (free + mid * (in_table - free))[None])[0]
        lo, hi = (lo, mid) if hit else (mid, hi)
    edge = free + lo * (in_table - free)
    toward = (in_table - free) / np.abs(in_table - free).max()  # one full step into the table
    planner = LearnedPlanner(load_policy(untrained_policy), select="ape2", max_steps=1,
                             shield=shield)
    monkeypatch.setattr(planner.policy.agent, "candidates",
                        lambda raw, rng: np.stack([toward, -toward]))

    def prefer_the_wall(obs, actions, peek, eta):
        peek(actions, 1)
        return 0, np.array([1.0, 0.0])

    monkeypatch.setattr(planner.nets, "select", prefer_the_wall)
    result = planner.plan(scene, scene.goal_in_base(np.zeros(3), np.eye(3)), edge,
                          np.random.default_rng(0))
    if shield:
        assert "overlapped" not in result.message
        assert "goal not reached in 1 steps" in result.message
    else:
        assert "rollout overlapped an obstacle at step 1" in result.message


def test_a_request_tries_at_most_join_tries_goal_configuration_joins(
    scene, untrained_policy, monkeypatch
):
    """Every candidate of a request whose servo is refused and whose joins fail: the join
    (an IK run and a joint servo) is tried for the first JOIN_TRIES of them only."""
    from urplanner_core.planning import finish as finish_module
    from urplanner_core.planning.joint_servo import JointServoResult
    from urplanner_core.planning.terminal import TerminalResult

    robot = scene.robot
    q_goal = scene.start_configuration + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    rollout = scene.start_configuration + np.linspace(0.0, 0.97, 40)[:, None] * (
        q_goal - scene.start_configuration
    )
    monkeypatch.setattr(finish_module, "terminal_stage", lambda *_a: TerminalResult(
        np.zeros((0, robot.dof)), 0.01, 0.0, False, "terminal stage refused: fake wall"))
    servos = []

    def blocked(*_args):
        servos.append(1)
        return JointServoResult(None, -1, np.nan, "joint servo refused: fake")

    monkeypatch.setattr(finish_module, "joint_servo", blocked)
    fake = FixedRollout(robot, rollout)
    config = PipelineConfig(fallback=False, retries=6, shortcut=False, stages=())
    pipeline = PlanningPipeline(scene, untrained_policy.parent, config,
                                rollout_planners=fakes(fake))
    response = pipeline.plan(PlanningRequest(robot.tcp_pose(q_goal), scene.start_configuration))
    assert not response.success
    assert fake.calls > finish_module.JOIN_TRIES
    assert len(servos) == finish_module.JOIN_TRIES


def _first_tight_goal(scene):
    """A goal of the scene's region whose pose itself puts the hand in the safety margin,
    though a pose within the default tolerance keeps it out (``tight_goal``)."""
    from urplanner_core.planning.request import tight_goal
    from urplanner_core.scene.goals import GoalCheck

    check = GoalCheck(scene)
    positions, rotations = scene.target_region.sample(np.random.default_rng(0), 200)
    for goal in scene.goal_in_base(positions, rotations):
        if check.pose_refusal(goal, 0.001, 0.01) is None and tight_goal(check, goal):
            return goal
    raise AssertionError("no tight goal among 200 region samples")


def test_a_tight_goal_gets_the_first_rollout_only(scene, goal, untrained_policy):
    """A goal whose pose leaves no collision-free IK solution (the hand in the margin by
    less than the tolerance takes off it) is tried by the first rollout alone, even with
    the fallback on, and answered GOAL_IN_COLLISION with the rule's reason; an ordinary
    goal is not tight."""
    from urplanner_core.planning.ik import IKConfig, solve_ik
    from urplanner_core.planning.request import resolve

    tight = _first_tight_goal(scene)
    q0 = scene.start_configuration
    ik = solve_ik(scene.robot, tight, np.random.default_rng(1), q0, IKConfig(seeds=24),
                  lambda q: in_collision(scene, q))
    assert len(ik.solutions) > 0 and not ik.collision_free.any()

    class Counting(_Never):
        calls = 0

        def plan(self, *args, **kwargs):
            Counting.calls += 1
            return super().plan(*args, **kwargs)

    pipeline = PlanningPipeline(scene, untrained_policy.parent, PipelineConfig(retries=2),
                                rollout_planners=fakes(Counting()))
    resolved = resolve(PlanningRequest(tight, q0), pipeline.config, scene,
                       pipeline.goal_check, pipeline.exact)
    assert resolved.tight_goal is not None and "rigid in the TCP frame" in resolved.tight_goal
    normal = resolve(PlanningRequest(goal, q0), pipeline.config, scene,
                     pipeline.goal_check, pipeline.exact)
    assert normal.tight_goal is None
    response = pipeline.plan(PlanningRequest(tight, q0))
    assert response.error_code == errors.GOAL_IN_COLLISION
    assert "direct rollouts reached none" in response.message
    assert Counting.calls == 1
    assert not any(a.startswith("fallback") for a in response.attempts)


_NO_COMPILE_AFTER_WARM_UP = """
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

def signatures():
    return {
        (name, key): len(value.signatures)
        for name, module in list(sys.modules.items()) if name.startswith("urplanner_core")
        for key, value in vars(module).items() if isinstance(value, CPUDispatcher)
    }

scene = load_scene("bookshelf_small_0001")
pipeline = PlanningPipeline(scene, models_dir() / "policies", PipelineConfig(fallback=False))
pipeline.warm_up()
before = signatures()
q0 = scene.start_configuration
rng = np.random.default_rng(0)
for _ in range(2):
    q_goal = scene.robot.clip(q0 + rng.normal(0.0, 0.3, q0.shape))
    pipeline.plan(PlanningRequest(None, q0, q_goal=q_goal))
positions, rotations = scene.target_region.sample(rng, 3)
for goal in scene.goal_in_base(positions, rotations):
    pipeline.plan(PlanningRequest(goal, q0))
after = signatures()
print({k: (before.get(k, 0), v) for k, v in after.items() if v != before.get(k, 0)})
"""


def test_requests_after_warm_up_compile_nothing():
    """After ``warm_up``, pose and joint goals find every compiled kernel's specialization
    loaded (a read-only input used to add one, compiled at the first request on a fresh
    machine: ~0.6-1.6 s). In a fresh process, so earlier tests' loads do not hide it."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _NO_COMPILE_AFTER_WARM_UP], capture_output=True,
                         text=True, timeout=600, check=True)
    assert out.stdout.strip().splitlines()[-1] == "{}", out.stdout


def test_compile_kernels_warms_the_default_pipeline_and_refuses_arguments(capsys):
    """``make setup``'s kernel step: it warms the default scene's pipeline (every kernel a
    request calls) and exits 0; arguments get its usage and 2."""
    from urplanner_core import compile_kernels

    assert compile_kernels.main([]) == 0
    assert "kernels are compiled" in capsys.readouterr().out
    assert compile_kernels.main(["--now"]) == 2
    assert "usage" in capsys.readouterr().err


def test_first_rollouts_stall_and_retries_explore(scene, monkeypatch):
    """The ``rollout_order`` rollouts run with ``rollout_stall_steps``, the seeded retries
    without a stall stop (their exploration to the step cap), and 0 turns it off."""
    from urplanner_core.planning.learned import LearnedPlanner
    from urplanner_core.robot.model import models_dir

    seen = []

    def record(self, scene_, base_T_goal, q_start, rng, timeout=None, stall_steps=None):
        seen.append((self.select, stall_steps))
        return interface.PlanResult(None, "recorded", 0.0, interface.PlanStatus.PLANNING_FAILED)

    monkeypatch.setattr(LearnedPlanner, "plan", record)
    goal = scene.goal_in_base(*scene.target_region.sample(np.random.default_rng(3), 1))[0]
    request = PlanningRequest(goal, scene.start_configuration)
    for stall in (30, 0):
        config = PipelineConfig(fallback=False, stages=(), rollout_stall_steps=stall)
        pipeline = PlanningPipeline(scene, models_dir() / "policies", config)
        seen.clear()
        assert not pipeline.plan(request).success
        assert seen[:2] == [("actor", stall), ("ape2", stall)]
        assert seen[2:] == [("ape2", 0)] * config.retries
    with pytest.raises(ValueError, match="rollout_stall_steps"):
        PipelineConfig(rollout_stall_steps=-1)
