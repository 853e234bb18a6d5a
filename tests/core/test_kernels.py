"""The compiled UOAR evaluation (env/kernels.py) against its NumPy definition."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.robot.model import models_dir
from urplanner_core.scene.scene import load_scene

SCENES = sorted(p.stem for p in (models_dir() / "scenes").glob("*.yaml"))
FIELDS = ("obs", "reward", "position_error", "orientation_error", "angle_error", "base_T_tcp")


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
