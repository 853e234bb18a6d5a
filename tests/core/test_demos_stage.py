"""The demos stage: the fit's verified demonstrations as experience
(planning.stages.demos), the file beside the policy, and the fit installing it."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from urplanner_core.agents.agent import ActorCriticAgent
from urplanner_core.agents.config import algorithm_config
from urplanner_core.agents.policy import save_policy
from urplanner_core.demonstrations import DEMOS_FILE, Demonstrations
from urplanner_core.diffusion.demos import resample
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.planning.ompl_planner import OmplPlanner
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline, PlanningRequest
from urplanner_core.scene.scene import load_scene
from urplanner_core.verify import check_path

#: The demos stage alone after the direct rollouts (an untrained policy's rollouts miss).
ONLY_DEMOS = PipelineConfig(fallback=False, stages=("demos",))


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def goal(scene):
    region = scene.target_region
    return scene.goal_in_base(region.center, region.rotation)


@pytest.fixture(scope="module")
def demo_path(scene, goal):
    """A verified RRTConnect path from the scene's start to ``goal``, as 80 waypoints."""
    result = OmplPlanner().plan(scene, goal, scene.start_configuration, np.random.default_rng(3))
    assert result.success, result.message
    return resample(result.path.positions, 80)


def _demos(scene, goal, paths, scene_hash=None) -> Demonstrations:
    world = scene.world_T_base @ goal
    n = len(paths)
    return Demonstrations(
        trajectories=np.asarray(paths, dtype=float),
        goals=np.repeat(world[None, :3, 3], n, axis=0),
        goal_rotations=np.repeat(world[None, :3, :3], n, axis=0),
        sub_area=np.zeros(n, dtype=np.int64),
        source="rrtconnect",
        k=n,
        per_axis=5,
        seed=0,
        scene_name=scene.name,
        scene_hash=scene_hash or scene.content_hash,
        joint_names=tuple(scene.robot.joint_names),
    )


@pytest.fixture(scope="module")
def library(scene, tmp_path_factory):
    """An untrained policy (its rollouts miss) in a folder of its own."""
    env = ReachEnv(scene, EnvConfig(), np.random.default_rng(0))
    offset, scale = env.observation_normalization()
    agent = ActorCriticAgent(
        env.obs_dim, env.action_dim, algorithm_config("ape2", 1, hidden=(16,)), 0, offset, scale
    )
    folder = tmp_path_factory.mktemp("policies")
    save_policy(folder / "untrained.pt", agent, scene, EnvConfig(), env.max_joint_step)
    return folder


def _verified(scene, response, goal):
    assert response.success, response.message
    traj = response.trajectory
    assert check_path(scene, traj.positions, 0.01).min_distance > 0.0
    final = scene.robot.tcp_pose(traj.positions[-1])
    assert np.linalg.norm(final[:3, 3] - goal[:3, 3]) <= 1e-3


def test_a_demonstration_answers_what_the_rollouts_miss(scene, goal, demo_path, library):
    request = PlanningRequest(goal, scene.start_configuration)
    target = library / "untrained" / DEMOS_FILE
    target.unlink(missing_ok=True)
    without = PlanningPipeline(scene, library, ONLY_DEMOS)
    assert without.demos == {}
    missed = without.plan(request, np.random.default_rng(0))
    assert not missed.success  # the untrained policy's rollouts miss
    _demos(scene, goal, [demo_path]).save(target)
    try:
        pipeline = PlanningPipeline(scene, library, ONLY_DEMOS)
        assert "untrained" in pipeline.demos
        response = pipeline.plan(request, np.random.default_rng(0))
        _verified(scene, response, goal)
        assert response.attempts[-1].startswith("urplanner:untrained+demos: verified")
        assert not response.used_fallback
        # From a start beside the demonstration's middle, it joins the demonstration there.
        q_mid = demo_path[40] + 0.02
        assert scene.robot.within_limits(q_mid)
        mid = pipeline.plan(PlanningRequest(goal, q_mid), np.random.default_rng(0))
        _verified(scene, mid, goal)
        assert np.allclose(mid.trajectory.positions[0], q_mid)
        # A goal far from every demonstration's goal gets no demonstration.
        far = goal.copy()
        far[:3, 3] += [0.0, 0.25, 0.0]
        other = pipeline.plan(PlanningRequest(far, scene.start_configuration),
                              np.random.default_rng(0))
        assert not any("+demos" in line for line in other.attempts)
        # The stage switched off: the same request is missed again.
        off = PlanningPipeline(scene, library, PipelineConfig(fallback=False, stages=()))
        assert not off.plan(request, np.random.default_rng(0)).success
    finally:
        target.unlink(missing_ok=True)


def test_demonstrations_of_another_scene_are_not_used(scene, goal, demo_path, library):
    target = library / "untrained" / DEMOS_FILE
    _demos(scene, goal, [demo_path], scene_hash="0" * 64).save(target)
    try:
        pipeline = PlanningPipeline(scene, library, ONLY_DEMOS)
        assert pipeline.demos == {}
        assert "not 'default'" in pipeline.demos_notes["untrained"]
        target.write_bytes(b"not an archive")
        pipeline = PlanningPipeline(scene, library, ONLY_DEMOS)
        assert "not a readable demonstrations file" in pipeline.demos_notes["untrained"]
        # Arrays that do not fit the robot are refused by name, not used.
        wrong = _demos(scene, goal, [demo_path[:, :5]])
        wrong.save(target)
        pipeline = PlanningPipeline(scene, library, ONLY_DEMOS)
        assert "trajectories must be (n, N, 7)" in pipeline.demos_notes["untrained"]
        request = PlanningRequest(goal, scene.start_configuration)
        assert not pipeline.plan(request, np.random.default_rng(0)).success
    finally:
        target.unlink(missing_ok=True)


def test_fit_installs_the_expert_rungs_demonstrations(scene, goal, demo_path, library, tmp_path):
    from urplanner_core.training import fit as fitting

    out = tmp_path / "fit"
    (out / "0_expert" / "expert").mkdir(parents=True)
    shutil.copyfile(library / "untrained.pt", out / "0_expert" / "policy_best.pt")
    _demos(scene, goal, [demo_path]).save(out / "0_expert" / "expert" / DEMOS_FILE)
    chosen = fitting.RungResult("expert", "why", "0_expert", success=0.5)
    policies = tmp_path / "policies"
    target = fitting._install(chosen, out, policies, scene.name, False, {})
    assert target == policies / f"{scene.name}.pt"
    installed = Demonstrations.load(policies / scene.name / DEMOS_FILE, scene)
    np.testing.assert_array_equal(installed.trajectories[0], demo_path)


def test_training_validation_measures_the_service_with_the_expert_demonstrations(
    scene, tmp_path
):
    """The trainer validates through the service with the expert cache's demonstrations
    (what the fit installs beside the policy): a seen validation call the untrained policy
    misses is answered through a demonstration toward its goal."""
    from urplanner_core.env.reach_env import EnvConfig
    from urplanner_core.evaluation.workcell import run_class
    from urplanner_core.training.trainer import VALIDATION_SEED, TrainConfig, Trainer

    config = TrainConfig(
        algo="ape2", critics=1, episodes=1, out=tmp_path / "run", env=EnvConfig(max_steps=10),
        agent_overrides={"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16},
        eval_every=1, eval_goals=1,
    )
    trainer = Trainer(scene, config)
    trainer.validation_classes = lambda: ["seen"]
    assert trainer.evaluate_and_keep_best() == 0.0  # no demonstrations: missed
    # The seen validation call's goal, drawn as validation draws it, and a demonstration.
    probe = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    call = run_class(scene, "seen", 1, probe, None, VALIDATION_SEED)[0]
    assert call.learned.success, call.learned.message  # RRTConnect reaches it
    demo = resample(call.learned.trajectory.positions, 80)
    _demos(scene, call.base_T_goal, [demo]).save(tmp_path / "run" / "expert" / DEMOS_FILE)
    fresh = Trainer(scene, config)
    fresh.validation_classes = lambda: ["seen"]
    assert fresh.evaluate_and_keep_best() == 1.0
