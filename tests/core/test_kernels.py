"""The compiled UOAR evaluation (env/kernels.py) against its NumPy definition."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

SCENES = sorted(p.stem for p in (models_dir() / "scenes").glob("*.yaml"))
FIELDS = ("obs", "reward", "position_error", "euler_error", "orientation_error", "base_T_tcp")


def _compare(env: ReachEnv, q: np.ndarray, goal: np.ndarray, before: np.ndarray) -> None:
    compiled = env.evaluate(q, goal, before)
    reference = env.evaluate_numpy(q, goal, before)
    for name in FIELDS:
        np.testing.assert_allclose(
            getattr(compiled, name), getattr(reference, name), rtol=0, atol=1e-12, err_msg=name
        )
    np.testing.assert_array_equal(compiled.collided, reference.collided)
    np.testing.assert_array_equal(compiled.reached, reference.reached)
    assert compiled.obs.shape == (len(q), env.obs_dim)


@pytest.mark.parametrize("stem", SCENES)
def test_kernel_matches_numpy_on_every_scene(stem):
    scene = load_scene(stem)
    env = ReachEnv(scene, EnvConfig(zeta=5.0), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    robot = scene.robot
    q = robot.lower + rng.random((400, robot.dof)) * (robot.upper - robot.lower)
    # The zero and start configurations put links parallel to box faces (slab edge case).
    q = np.vstack([q, np.zeros(robot.dof), scene.start_configuration])
    goal = env.sample_goal()
    before = rng.random(len(q)) < 0.3
    _compare(env, q, goal, before)
    assert env._kernel is not None
    assert 0 < env.evaluate(q, goal).collided.mean() < 1  # both branches exercised


def test_kernel_reached_and_bonus_branches():
    scene = load_scene("default")
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    q0 = scene.start_configuration
    near = q0 + np.linspace(-1e-3, 1e-3, 7)[:, None] * np.ones(7)
    goal = scene.robot.tcp_pose(q0)  # goal at the start TCP: reached, collided_before varies
    before = np.array([False, True] * 3 + [False])
    _compare(env, near, goal, before)
    ev = env.evaluate(near, goal, before)
    assert ev.reached.all()
    assert (ev.reward[before] < ev.reward[~before].min()).all()  # bonuses withheld


def test_kernel_follows_the_reward_config():
    scene = load_scene("scenario1_kuka")
    for config in (
        EnvConfig(zeta=10.0, position_scale=0.5),
        EnvConfig(collision_voids_goal=False),
    ):
        env = ReachEnv(scene, config, np.random.default_rng(0))
        rng = np.random.default_rng(2)
        robot = scene.robot
        q = robot.lower + rng.random((200, robot.dof)) * (robot.upper - robot.lower)
        _compare(env, q, env.sample_goal(), rng.random(200) < 0.5)


def test_other_rewards_use_numpy():
    scene = load_scene("default")
    env = ReachEnv(scene, replace(EnvConfig(), obstacle_reward="plr"))
    q = scene.start_configuration[None]
    np.testing.assert_array_equal(env.evaluate(q).reward, env.evaluate_numpy(q).reward)
    assert env._kernel is None


def test_kernel_follows_replaced_boxes():
    scene = load_scene("default")
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    rng = np.random.default_rng(4)
    robot = scene.robot
    q = robot.lower + rng.random((100, robot.dof)) * (robot.upper - robot.lower)
    goal = env.sample_goal()
    assert env.evaluate(q, goal).collided.any()
    env.boxes = scene.expanded_obstacles.__class__.empty()
    _compare(env, q, goal, np.zeros(100, dtype=bool))
    assert not env.evaluate(q, goal).collided.any()


def _assert_same_rollouts(scene, fast, slow, goals):
    """``fast`` (compiled) and ``slow`` (Python loop) planners take the same steps toward
    ``goals`` with the same generators, for all but at most two goals (float32 arithmetic
    may differ in the last bits between BLAS calls)."""
    agree = 0
    for g, goal in enumerate(goals):
        base_T_goal = goal.in_base(scene)
        a = fast.plan(scene, base_T_goal, scene.start_configuration, np.random.default_rng(g))
        b = slow.plan(scene, base_T_goal, scene.start_configuration, np.random.default_rng(g))
        assert a.status == b.status
        if a.path is None:
            agree += a.message == b.message
            continue
        if a.path.positions.shape == b.path.positions.shape:
            np.testing.assert_allclose(a.path.positions, b.path.positions, atol=1e-4)
            agree += 1
    assert agree >= len(goals) - 2


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "scenario3_panda_complex"])
def test_compiled_actor_rollout_is_the_python_rollout(scene_name):
    """kernels.actor_rollout takes the same steps as LearnedPlanner's Python loop."""
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.planning.learned import LearnedPlanner, resolve_policy_path

    scene = load_scene(scene_name)
    policy = load_policy(resolve_policy_path(scene_name))
    fast = LearnedPlanner(policy, capture_radius=0.05)
    slow = LearnedPlanner(policy, capture_radius=0.05, compiled=False)
    goals = generalization_goals(scene, 12, 5)
    _assert_same_rollouts(scene, fast, slow, goals["seen"] + goals["unseen 5-10 cm"])


@pytest.mark.parametrize(
    ("scene_name", "shield", "horizon"),
    [("default", True, 1), ("default", False, 1), ("default", True, 2),
     ("scenario3_panda_complex", True, 1), ("scenario3_panda_complex", False, 1),
     ("shelf_cell", True, 1), ("shelf_cell", False, 1)],
)
def test_compiled_ape2_rollout_is_the_python_rollout(scene_name, shield, horizon):
    """kernels.ape2_rollout takes the same steps as LearnedPlanner's Python APE2 loop (the
    candidates' perturbations drawn up front are the numbers the loop draws step by step),
    with and without the shield, and with a 2-step horizon H of the immediate return."""
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.planning.learned import LearnedPlanner, resolve_policy_path

    scene = load_scene(scene_name)
    policy = load_policy(resolve_policy_path(scene_name))
    fast = LearnedPlanner(policy, select="ape2", capture_radius=0.1, shield=shield)
    slow = LearnedPlanner(policy, select="ape2", capture_radius=0.1, shield=shield,
                          compiled=False)
    for planner in (fast, slow):
        planner.nets.config = replace(planner.nets.config, horizon=horizon)
    goals = generalization_goals(scene, 10, 5, ["seen"])["seen"]
    _assert_same_rollouts(scene, fast, slow, goals)


@pytest.mark.parametrize(("select", "progress"), [("actor", 0.0), ("ape2", 0.0), ("actor", 1e-3)])
def test_a_stalled_rollout_stops_on_the_same_path(select, progress, monkeypatch):
    """Scenario 2's policy comes within a few cm of its goals and circles there until the
    step cap: with the stall stop the rollout ends ``stall_steps`` after its closest state
    (with ``stall_progress``, after the last step that came that much closer), on the same
    steps as the capped rollout (a prefix of them), still within the capture radius; the
    Python loop stops at the same step; without a capture radius it never stalls."""
    from urplanner_core.agents.policy import load_policy
    from urplanner_core.env import kernels
    from urplanner_core.evaluation.harness import generalization_goals
    from urplanner_core.planning.learned import LearnedPlanner, resolve_policy_path

    scene = load_scene("scenario2_panda_simple")
    policy = load_policy(resolve_policy_path(scene.name))
    capped = LearnedPlanner(policy, select=select, capture_radius=0.1)
    record = []  # (errors, outcome) of each compiled rollout

    def recorded(rollout):
        def run(*args, **kwargs):
            out = rollout(*args, **kwargs)
            record.append((out[1], out[2]))
            return out

        return run

    for name in ("actor_rollout", "ape2_rollout"):
        monkeypatch.setattr(kernels, name, recorded(getattr(kernels, name)))
    stop = {"capture_radius": 0.1, "stall_progress": progress}
    stalling = LearnedPlanner(policy, select=select, stall_steps=30, **stop)
    python = LearnedPlanner(policy, select=select, compiled=False, **stop)
    unbounded = LearnedPlanner(policy, select=select, stall_steps=30)  # no capture radius
    for bad in ({"stall_steps": -1}, {"stall_progress": -1e-3}):
        with pytest.raises(ValueError, match="stall_steps and stall_progress"):
            LearnedPlanner(policy, capture_radius=0.1, **bad)
    stalled = agree = 0
    goals = generalization_goals(scene, 6, 5, ["seen"])["seen"]
    for g, goal in enumerate(goals):
        base_T_goal = goal.in_base(scene)
        q0 = scene.start_configuration
        a, b = (
            planner.plan(scene, base_T_goal, q0, np.random.default_rng(g))
            for planner in (capped, stalling)
        )
        # The per-call setting overrides the planner's.
        c = python.plan(scene, base_T_goal, q0, np.random.default_rng(g), stall_steps=30)
        d = unbounded.plan(scene, base_T_goal, q0, np.random.default_rng(g))
        assert "no step came closer" not in d.message
        if "no step came closer" not in b.message:
            continue
        stalled += 1
        assert "no step came closer" not in a.message  # the cap or an overlap ended it
        short, long = sorted((a.path.positions, b.path.positions), key=len)
        np.testing.assert_allclose(long[: len(short)], short, atol=1e-12)
        tcp = scene.robot.tcp_pose(b.path.positions[-1])[:3, 3]
        assert np.linalg.norm(tcp - base_T_goal[:3, 3]) <= 0.1
        # It stopped 30 steps after the last step that lowered the best error by more than
        # the progress, on the capped rollout's steps (the compiled loops' own errors; the
        # calls: capped, stalling, unbounded).
        assert (progress == 0) == ("by more" not in b.message)
        (capped_errors, _), (errors, outcome) = record[-3], record[-2]
        np.testing.assert_array_equal(capped_errors[: len(errors)], errors)
        best, last = errors[0], 0
        for k, e in enumerate(errors):
            if e < best - progress:
                best, last = e, k
        assert len(errors) - 1 - last == 30 and outcome == kernels.ROLLOUT_STALLED
        # The Python loop stops at the same step (float32 arithmetic may differ in the last
        # bits between BLAS calls, which APE2's argmax can turn into another step).
        agree += c.message == b.message and np.allclose(
            c.path.positions, b.path.positions, atol=1e-4
        )
    assert stalled >= 3
    assert agree >= stalled - 1


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "shelf_cell"])
def test_compiled_segment_check_is_the_batched_one(scene_name):
    """The compiled straight-segment check (which stops at a segment's first overlap)
    answers as one batched evaluation of every densified configuration, on free and
    blocked segments; no boxes: every segment is free."""
    from urplanner_core.env.segments import SegmentChecker

    scene = load_scene(scene_name)
    checker = SegmentChecker(scene)
    rng = np.random.default_rng(5)
    q_from = scene.start_configuration
    for spread in (0.1, 0.4, 2.0):
        q_to = scene.robot.clip(q_from + rng.normal(0.0, spread, (60, scene.robot.dof)))
        got = checker.segments_free(q_from, q_to, 0.02)
        np.testing.assert_array_equal(got, checker.segments_free_batched(q_from, q_to, 0.02))
    assert 0 < got.mean() < 1  # both answers exercised
    from urplanner_core.geometry.boxes import Boxes

    empty = SegmentChecker(replace(scene, obstacles=Boxes.empty()))
    assert empty.segments_free(q_from, q_to, 0.02).all()


@pytest.mark.parametrize("scene_name", ["default", "scenario1_kuka", "shelf_cell"])
def test_compiled_shortcut_pass_is_the_python_one(scene_name):
    """The compiled greedy shortcut pass keeps the waypoints the Python pass (one segment
    check per call) keeps, on random-walk paths that the shortcut shortens by different
    amounts; a second pass that skips the start-to-end segment (known blocked) keeps what
    it keeps checking it."""
    from urplanner_core.env.segments import SegmentChecker
    from urplanner_core.planning.shortcut import (
        ShortcutConfig,
        _greedy_pass,
        _greedy_pass_python,
        shortcut,
    )

    scene = load_scene(scene_name)
    checker = SegmentChecker(scene)
    cfg = ShortcutConfig()
    rng = np.random.default_rng(11)
    kept = set()
    checks = []
    one = checker.segments_free
    checker.segments_free = lambda *args: checks.append(1) or one(*args)  # counted
    for spread in (0.05, 0.15, 0.3):
        for _ in range(6):
            steps = rng.normal(0.0, spread, (30, scene.robot.dof))
            q = scene.robot.clip(scene.start_configuration + np.cumsum(steps, axis=0))
            got = _greedy_pass(checker, q, cfg)
            assert not checks  # the compiled pass: no segment check from Python
            np.testing.assert_array_equal(got, _greedy_pass_python(checker, q, cfg))
            assert checks
            checks.clear()
            kept.add(len(got))
            # The next pass skips the start-to-end segment this pass found blocked, and
            # keeps what it keeps checking it again.
            skipped = _greedy_pass(checker, got, cfg, ends_blocked=True)
            np.testing.assert_array_equal(
                skipped, _greedy_pass_python(checker, got, cfg, ends_blocked=True)
            )
            if len(got) > 2:
                np.testing.assert_array_equal(skipped, _greedy_pass(checker, got, cfg))
                two = shortcut(checker, q, replace(cfg, passes=2))
                np.testing.assert_array_equal(two, _greedy_pass(checker, got, cfg))
            checks.clear()
    assert len(kept) >= 3, kept  # paths shortened to different lengths


def test_environments_of_one_scene_share_the_compiled_constants():
    """A planner builds an environment per rollout; the next one takes the constants of the
    last when they are its own (same robot, boxes, reward settings), and builds its own
    otherwise, with the same evaluations either way."""
    scene = load_scene("default")
    first = ReachEnv(scene)
    first.reset()
    again = ReachEnv(scene)
    again.share_kernel_data(first)
    assert again.kernel_data is first.kernel_data
    other_reward = ReachEnv(scene, EnvConfig(zeta=first.config.zeta + 1.0))
    other_reward.share_kernel_data(first)
    other_scene = ReachEnv(load_scene("scenario3_panda_complex"))
    other_scene.share_kernel_data(first)
    for env in (other_reward, other_scene):
        assert env.kernel_data is not first.kernel_data
    fresh = ReachEnv(scene)
    q = scene.start_configuration[None] + np.linspace(0.0, 0.3, 5)[:, None]
    goal = first.sample_goal()
    shared, own = again.evaluate(q, goal), fresh.evaluate(q, goal)
    for field in ("obs", "reward", "position_error", "collided", "base_T_tcp"):
        np.testing.assert_array_equal(getattr(shared, field), getattr(own, field))
