"""The reaching MDP: state layout, peek purity, step semantics, rewards."""

from __future__ import annotations

import numpy as np
import pytest

from urplanner_core.env import EnvConfig, ReachEnv, densify, first_collision, in_collision
from urplanner_core.geometry.slab import segment_box_overlap, uoar
from urplanner_core.planning.ik import solve_ik
from urplanner_core.scene import load_scene


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def test_state_layout(scene):
    env = ReachEnv(scene, rng=np.random.default_rng(0))
    obs = env.reset()
    dof = scene.robot.dof
    assert obs.shape == (env.obs_dim,) == (dof + 9 + 9 + 3 + 3 + 2,)
    np.testing.assert_allclose(obs[:dof], scene.start_configuration)
    tcp = scene.robot.tcp_pose(scene.start_configuration)
    np.testing.assert_allclose(obs[dof : dof + 3], tcp[:3, 3])
    np.testing.assert_allclose(obs[dof + 9 : dof + 12], env.base_T_goal[:3, 3])
    np.testing.assert_allclose(obs[dof + 18 : dof + 21], env.base_T_goal[:3, 3] - tcp[:3, 3])
    assert obs[-2] == 0.0 and obs[-1] == 0.0


def test_reset_goals_come_from_the_region_and_are_seeded(scene):
    a = ReachEnv(scene, rng=np.random.default_rng(5))
    b = ReachEnv(scene, rng=np.random.default_rng(5))
    region = scene.target_region
    for _ in range(20):
        ga, gb = a.sample_goal(), b.sample_goal()
        np.testing.assert_array_equal(ga, gb)
        world = scene.world_T_base @ ga
        assert np.all(np.abs(world[:3, 3] - region.center) <= region.size / 2 + 1e-12)


def test_peek_has_no_side_effects_and_matches_step(scene):
    env = ReachEnv(scene, rng=np.random.default_rng(1))
    env.reset()
    q_before, obs_before = env.q.copy(), env.obs
    actions = np.random.default_rng(2).uniform(-1, 1, (7, scene.robot.dof))
    next_obs, immediate = env.peek(actions)
    np.testing.assert_array_equal(env.q, q_before)
    np.testing.assert_array_equal(env.obs, obs_before)
    # Stepping any candidate (peeked or not) gives exactly the peeked outcome.
    for k in (3, 0):
        twin = ReachEnv(scene, rng=np.random.default_rng(1))
        twin.reset(base_T_goal=env.base_T_goal)
        result = twin.step(actions[k])
        np.testing.assert_allclose(result.obs, next_obs[k])
        assert result.reward == pytest.approx(immediate[k])
    result = env.step(actions[3])
    np.testing.assert_allclose(result.obs, next_obs[3])


def test_peek_horizon_sums_rewards(scene):
    env = ReachEnv(scene, rng=np.random.default_rng(1))
    env.reset()
    action = np.full((1, scene.robot.dof), 0.5)
    _, r1 = env.peek(action, horizon=1)
    _, r3 = env.peek(action, horizon=3)
    twin = ReachEnv(scene, rng=np.random.default_rng(1))
    twin.reset(base_T_goal=env.base_T_goal)
    total = sum(twin.step(action[0]).reward for _ in range(3))
    assert r3[0] == pytest.approx(total)
    assert r1[0] != pytest.approx(r3[0])


def test_actions_are_bounded_and_limits_respected(scene):
    env = ReachEnv(scene, EnvConfig(max_joint_step=0.05), rng=np.random.default_rng(0))
    env.reset()
    q0 = env.q.copy()
    env.step(np.full(scene.robot.dof, 10.0))
    assert np.max(np.abs(env.q - q0)) <= 0.05 + 1e-12
    for _ in range(200):
        env.step(np.ones(scene.robot.dof))
    assert scene.robot.within_limits(env.q)


def test_reward_is_integrative_uoar(scene):
    env = ReachEnv(scene, EnvConfig(collision_voids_goal=False), rng=np.random.default_rng(0))
    env.reset()
    q = np.random.default_rng(3).uniform(scene.robot.lower, scene.robot.upper, (16, 7))
    ev = env.evaluate(q)
    start, end, _ = scene.robot.segment_points(q)
    r_uoar = uoar(
        segment_box_overlap(start, end, scene.expanded_obstacles),
        np.linalg.norm(end - start, axis=-1),
    )
    no_obstacles = ReachEnv(
        scene, EnvConfig(collision_voids_goal=False), rng=np.random.default_rng(0)
    )
    no_obstacles.boxes = scene.expanded_obstacles.__class__.empty()
    no_obstacles.reset(base_T_goal=env.base_T_goal)
    pose_only = no_obstacles.evaluate(q).reward
    np.testing.assert_allclose(ev.reward, pose_only + r_uoar, atol=1e-12)
    np.testing.assert_array_equal(ev.collided, r_uoar < 0)


def test_success_needs_reaching_without_collision(scene):
    rng = np.random.default_rng(0)
    region = scene.target_region
    goal = scene.goal_in_base(region.center, region.rotation)
    ik = solve_ik(
        scene.robot,
        goal,
        rng,
        scene.start_configuration,
        in_collision=lambda q: in_collision(scene, q),
    )
    q_goal = ik.best_free
    assert q_goal is not None
    env = ReachEnv(scene, EnvConfig(hold_steps=3), rng=rng)
    env.reset(base_T_goal=goal, q_start=q_goal)
    results = [env.step(np.zeros(scene.robot.dof)) for _ in range(3)]
    assert all(r.success and r.reward > 0.5 for r in results)
    # Reaching is not terminal; holding the goal for hold_steps ends the episode (truncated).
    assert [r.truncated for r in results] == [False, False, True]
    assert not any(r.terminated for r in results) and env.episode_success
    # The same goal after passing through an obstacle is not a success.
    env.reset(base_T_goal=goal, q_start=q_goal)
    env.collided = True
    assert not env.step(np.zeros(scene.robot.dof)).success
    assert not env.episode_success


def test_collision_voids_goal_bonus_and_sets_flag(scene):
    from urplanner_core.geometry.rewards import aux_reward

    env = ReachEnv(scene, rng=np.random.default_rng(0))
    plain = ReachEnv(scene, EnvConfig(collision_voids_goal=False), rng=np.random.default_rng(0))
    env.reset()
    plain.reset(base_T_goal=env.base_T_goal)
    q = np.random.default_rng(3).uniform(scene.robot.lower, scene.robot.upper, (16, 7))
    clean = env.evaluate(q, collided_before=False)
    dirty = env.evaluate(q, collided_before=True)
    ref = plain.evaluate(q)
    bonus = aux_reward(ref.position_error, ref.euler_error, env.reward_config)
    np.testing.assert_allclose(dirty.reward, ref.reward - bonus, atol=1e-12)
    expected_clean = np.where(ref.collided, ref.reward - bonus, ref.reward)
    np.testing.assert_allclose(clean.reward, expected_clean, atol=1e-12)
    np.testing.assert_array_equal(clean.obs[:, -1], ref.collided.astype(float))
    assert np.all(dirty.obs[:, -1] == 1.0)


def test_step_cap_truncates(scene):
    env = ReachEnv(scene, EnvConfig(max_steps=3), rng=np.random.default_rng(0))
    env.reset()
    flags = [env.step(np.zeros(scene.robot.dof)).truncated for _ in range(3)]
    assert flags == [False, False, True]


@pytest.mark.parametrize("kind", ["plr", "car", "cor"])
def test_comparison_rewards_penalize_the_same_collision(scene, kind):
    env = ReachEnv(scene, EnvConfig(obstacle_reward=kind), rng=np.random.default_rng(0))
    ref = ReachEnv(scene, EnvConfig(obstacle_reward="uoar"), rng=np.random.default_rng(0))
    env.reset()
    ref.reset(base_T_goal=env.base_T_goal)
    q = np.random.default_rng(9).uniform(scene.robot.lower, scene.robot.upper, (32, 7))
    ev, ev_ref = env.evaluate(q), ref.evaluate(q)
    np.testing.assert_array_equal(ev.collided, ev_ref.collided)
    deep = ev_ref.collided
    if deep.any() and kind != "plr":
        assert np.all(ev.reward[deep] <= ev_ref.reward[deep] + 1.0)
    with pytest.raises(ValueError, match="obstacle_reward"):
        EnvConfig(obstacle_reward="nope")


def test_densify_and_first_collision(scene):
    q0 = scene.start_configuration
    q1 = q0 + 0.3
    dense, owner = densify(np.stack([q0, q1]), 0.01)
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 0.01 + 1e-12
    assert owner[0] == 0 and owner[-1] == 1
    hits = in_collision(scene, dense)
    expected = None if not hits.any() else int(owner[np.flatnonzero(hits)[0]])
    assert first_collision(scene, np.stack([q0, q1])) == expected


def test_reward_matches_eq_3_9_and_3_10_from_geometry(scene):
    from urplanner_core.geometry.rewards import integrative_reward, pose_reward

    env = ReachEnv(
        scene, EnvConfig(collision_voids_goal=False, zeta=5.0), rng=np.random.default_rng(0)
    )
    env.reset()
    q = np.random.default_rng(8).uniform(scene.robot.lower, scene.robot.upper, (16, 7))
    ev = env.evaluate(q)
    start, end, _ = scene.robot.segment_points(q)
    r_uoar = uoar(
        segment_box_overlap(start, end, scene.expanded_obstacles),
        np.linalg.norm(end - start, axis=-1),
    )
    r_pose = pose_reward(
        ev.position_error, ev.euler_error, ev.orientation_error, env.reward_config
    )
    np.testing.assert_allclose(ev.reward, integrative_reward(r_pose, r_uoar, env.reward_config))
    assert env.reward_config.zeta == 5.0


def test_densify_matches_the_per_segment_definition():
    """The compiled densify == interpolating each segment in ceil(max|Δq| / step) steps, to
    the bit; a bad path or step is refused."""
    from urplanner_core.env.space import densify

    def reference(q_path, max_step):
        out, owner = [q_path[:1]], [np.zeros(1, dtype=int)]
        for i in range(1, len(q_path)):
            d = q_path[i] - q_path[i - 1]
            n = max(1, int(np.ceil(np.max(np.abs(d)) / max_step - 1e-12)))
            out.append(q_path[i - 1] + (np.arange(1, n + 1)[:, None] / n) * d)
            owner.append(np.full(n, i, dtype=int))
        return np.concatenate(out), np.concatenate(owner)

    rng = np.random.default_rng(0)
    for length in (1, 2, 3, 10, 50):
        q = rng.normal(size=(length, 7))
        q[length // 2] = q[max(length // 2 - 1, 0)]  # a zero-length segment
        for step in (0.01, 0.05, 0.3, 10.0):
            dense, owner = densify(q, step)
            ref_dense, ref_owner = reference(q, step)
            np.testing.assert_array_equal(owner, ref_owner)
            np.testing.assert_array_equal(dense, ref_dense)
            assert np.abs(np.diff(dense, axis=0)).max(initial=0.0) <= step + 1e-12
    for bad, step in ((np.zeros((0, 7)), 0.01), (np.zeros(7), 0.01), (q, 0.0)):
        with pytest.raises(ValueError, match="q_path|max_step"):
            densify(bad, step)
