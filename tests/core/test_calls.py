"""The training call distribution (training/calls.py) and the workcell call classes."""

from __future__ import annotations

import copy
import json
from dataclasses import replace

import numpy as np
import pytest

from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.env.space import in_collision
from urplanner_core.evaluation import workcell
from urplanner_core.planning.pipeline import PipelineConfig, PlanningPipeline
from urplanner_core.scene import load_scene
from urplanner_core.scene.goals import GoalCheck
from urplanner_core.training.calls import CallConfig, CallSampler, Episode
from urplanner_core.training.trainer import TrainConfig, Trainer


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def yaw_scene(scene):
    """The default cell with goals turned up to ±90° about the tool axis."""
    from urplanner_core.scene.scene import scene_from_dict

    data = scene.to_dict()
    data["target_region"] = {**data["target_region"], "orientation_range": [0.0, 0.0, 1.5708]}
    return scene_from_dict(data, None, name="default_yaw", robot=scene.robot)


def _sampler(scene, config: CallConfig) -> CallSampler:
    env = ReachEnv(scene)
    return CallSampler(scene, config, env.joint_bounds, lambda q: in_collision(scene, q))


def test_config_is_validated():
    with pytest.raises(ValueError, match="start weights"):
        CallConfig(start_scene=0, start_goal=0, start_near=0)
    with pytest.raises(ValueError, match="moving_share"):
        CallConfig(moving_share=1.5)
    with pytest.raises(ValueError, match="goal_margin"):
        CallConfig(goal_margin=float("nan"))
    assert CallConfig.paper().start_scene == 1.0 and CallConfig.paper().moving_share == 0.0


def test_starts_are_valid_collision_free_and_follow_the_mixture(scene):
    config = CallConfig(start_scene=0.2, start_goal=0.5, start_near=0.3, ik_share=0.4)
    sampler = _sampler(scene, config)
    rng = np.random.default_rng(0)
    # Without pool states every goal-configuration start comes from IK.
    kinds = [sampler.sample_start(rng)[1] for _ in range(100)]
    assert "goal" not in kinds and kinds.count("ik") > 30
    # Pool: configurations the arm held at goals (here: random collision-free states).
    env = ReachEnv(scene)
    free = []
    while len(free) < 20:
        q = rng.uniform(*env.joint_bounds)
        if not in_collision(scene, q[None])[0]:
            free.append(q)
    for q in free:
        sampler.record(q)
    draws = [sampler.sample_start(rng) for _ in range(500)]
    share = {k: np.mean([d[1] == k for d in draws]) for k in ("scene", "goal", "ik", "near")}
    assert abs(share["scene"] - 0.2) < 0.06  # IK failures would add to it: none here
    assert abs(share["goal"] - 0.5 * 0.6) < 0.07
    assert abs(share["ik"] - 0.5 * 0.4) < 0.06
    assert abs(share["near"] - 0.3) < 0.07
    low, high = env.joint_bounds
    starts = np.array([d[0] for d in draws])
    assert np.all(starts >= low - 1e-12) and np.all(starts <= high + 1e-12)
    assert not in_collision(scene, starts).any()
    pool = sampler.pool_states
    assert all(np.min(np.abs(pool - d[0]).max(axis=1)) == 0 for d in draws if d[1] == "goal")
    # IK starts hold the TCP at a goal of the grown region (1 mm / 0.01 rad).
    world = np.linalg.inv(scene.base_T_world)
    region = scene.target_region
    for q in [d[0] for d in draws if d[1] == "ik"][:10]:
        p = world[:3, :3] @ scene.robot.tcp_pose(q)[:3, 3] + world[:3, 3]
        grown = 0.5 * region.size + config.goal_margin + 2e-3
        assert np.all(np.abs(p - region.center) <= grown)


def test_pool_is_bounded_and_round_trips(scene):
    sampler = _sampler(scene, CallConfig(pool_size=3))
    for i in range(5):
        sampler.record(np.full(scene.robot.dof, float(i)))
    assert len(sampler.pool_states) == 3
    assert sorted(sampler.pool_states[:, 0]) == [2.0, 3.0, 4.0]
    other = _sampler(scene, CallConfig(pool_size=3))
    other.load_state_dict(sampler.state_dict())
    np.testing.assert_array_equal(other.pool_states, sampler.pool_states)
    with pytest.raises(ValueError, match="pool shape"):
        _sampler(scene, CallConfig(pool_size=4)).load_state_dict(sampler.state_dict())


def test_goals_cover_the_grown_region_and_the_orientation_range(yaw_scene):
    scene = yaw_scene
    margin = 0.05
    sampler = _sampler(scene, CallConfig(goal_margin=margin))
    rng = np.random.default_rng(1)
    goals = np.array([sampler.sample_goal(rng) for _ in range(300)])
    world = np.linalg.inv(scene.base_T_world)
    pos = goals[:, :3, 3] @ world[:3, :3].T + world[:3, 3]
    region = scene.target_region
    lo = region.center - 0.5 * region.size - margin
    hi = region.center + 0.5 * region.size + margin
    assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
    outside = np.any(np.abs(pos - region.center) > 0.5 * region.size + 1e-9, axis=1)
    assert outside.mean() > 0.2  # the margin is used
    assert GoalCheck(scene).accepts(goals[:, :3, 3]).all()
    # Yaw about the tool axis spreads over the scene's range.
    rel = np.einsum("ji,njk->nik", region.rotation, goals[:, :3, :3])
    yaw = np.arctan2(rel[:, 1, 0], rel[:, 0, 0])
    top = region.orientation_range[2]
    assert top > 0 and yaw.min() < -0.7 * top and yaw.max() > 0.7 * top
    np.testing.assert_allclose(rel[:, 2, 2], 1.0, atol=1e-9)  # only the yaw varies


def test_moving_goals_move_within_the_region(scene):
    config = CallConfig(moving_share=1.0, moving_speed=0.01, moving_distance=0.1)
    sampler = _sampler(scene, config)
    rng = np.random.default_rng(2)
    check = GoalCheck(scene)
    moved = 0
    for _ in range(30):
        episode = sampler.sample(rng)
        if episode.goal_end is None:
            continue
        moved += 1
        p0 = episode.base_T_goal[:3, 3]
        assert np.linalg.norm(episode.goal_end - p0) <= 0.1 + 1e-9
        path = np.array([episode.goal_at(k, 0.01)[:3, 3] for k in range(0, 30)])
        assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= 0.01 + 1e-9)
        np.testing.assert_allclose(path[-1], episode.goal_end)  # it arrives and stays
        assert check.accepts(path).all()
        rot = episode.goal_at(5, 0.01)[:3, :3]
        np.testing.assert_array_equal(rot, episode.base_T_goal[:3, :3])
    assert moved >= 25
    fixed = Episode(np.zeros(7), np.eye(4), "scene")
    assert fixed.goal_at(100, 0.01) is fixed.base_T_goal


def test_env_move_goal_keeps_the_arm_and_updates_the_observation(scene):
    env = ReachEnv(scene, EnvConfig(max_steps=10))
    sampler = _sampler(scene, CallConfig())
    rng = np.random.default_rng(3)
    env.reset(sampler.sample_goal(rng))
    env.step(np.zeros(scene.robot.dof))
    q, steps = env.q.copy(), env.steps
    goal = sampler.sample_goal(rng)
    obs = env.move_goal(goal)
    np.testing.assert_array_equal(env.q, q)
    assert env.steps == steps and env.hold == 0
    np.testing.assert_allclose(obs, env.evaluate(q[None], goal).obs[0])


def test_training_with_calls_records_its_distribution_and_resumes(scene, tmp_path):
    tiny = {"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16}
    calls = CallConfig(moving_share=0.5, start_scene=0.5, start_goal=0.0, start_near=0.5)
    config = TrainConfig(
        algo="ape2", critics=1, episodes=6, seed=0, out=tmp_path / "a",
        checkpoint_every=3, env=EnvConfig(max_steps=20), agent_overrides=tiny, calls=calls,
    )
    rows = Trainer(scene, config).run(progress=False)
    assert {r["start"] for r in rows} <= {"scene", "near"}
    assert any(r["moving"] for r in rows)
    import torch

    raw = torch.load(tmp_path / "a" / "policy.pt", weights_only=True)
    assert raw["metadata"]["calls"]["moving_share"] == 0.5
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["calls"]["start_near"] == 0.5
    # A resumed run continues the same episodes (the call pool is in the checkpoint).
    half = Trainer(scene, replace(config, episodes=3, out=tmp_path / "b"))
    half.run(progress=False)
    rest = Trainer(scene, replace(config, out=tmp_path / "b"))
    resumed = rest.run(resume=True, progress=False)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_time"} for r in rs]  # noqa: E731
    assert strip(resumed) == strip(rows)


def test_call_classes_on_a_small_scene(scene):
    """Every class yields feasible queries with the documented starts and goals."""
    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    feasible = workcell.Feasibility(scene)
    rng = np.random.default_rng(0)
    region = scene.target_region
    for label in workcell.CLASSES:
        calls = workcell.run_class(scene, label, 2, pipeline, None, seed=5)
        assert len(calls) == 2 and all(c.label == label for c in calls)
        for c in calls:
            assert feasible(c.base_T_goal, rng)
            assert not in_collision(scene, c.q_start[None])[0]
            world = np.linalg.inv(scene.base_T_world)
            p = world[:3, :3] @ c.base_T_goal[:3, 3] + world[:3, 3]
            dy = abs(p[1] - region.center[1]) - 0.5 * region.size[1]
            if label == "unseen5":
                assert 0.0 <= dy <= 0.05 + 1e-9
            if label == "unseen10":
                assert 0.05 - 1e-9 <= dy <= 0.10 + 1e-9
            if label == "jittered":
                jitter = np.abs(c.q_start - scene.start_configuration)
                assert jitter.max() <= workcell.JITTER + 1e-9 and jitter.max() > 0
            if label in ("seen", "unseen5", "unseen10", "rotated"):
                np.testing.assert_array_equal(c.q_start, scene.start_configuration)
            if label == "rotated":
                rel = region.rotation.T @ c.base_T_goal[:3, :3]
                yaw = abs(np.arctan2(rel[1, 0], rel[0, 0]))
                lo, hi = workcell.rotated_band(scene)
                assert lo - 1e-9 <= yaw <= hi + 1e-9
        if label == "sequence":
            # The second call starts where the first answer ended.
            first = calls[0].learned
            if first.success:
                np.testing.assert_allclose(
                    calls[1].q_start, first.trajectory.positions[-1]
                )
        if label == "moving":
            assert not np.allclose(calls[0].q_start, scene.start_configuration)
    # A goal IK cannot reach collision-free is not feasible.
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.5]
    assert not feasible(far, rng)
    assert workcell.summarize(calls)["queries"] == 2.0


def test_init_from_starts_with_the_base_networks_and_records_it(scene, tmp_path):
    import torch

    from urplanner_core.agents import PolicyError

    tiny = {"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16}
    base_cfg = TrainConfig(
        algo="ape2", critics=1, episodes=2, seed=0, out=tmp_path / "base",
        env=EnvConfig(max_steps=10), agent_overrides=tiny,
    )
    Trainer(scene, base_cfg).run(progress=False)
    base = tmp_path / "base" / "policy.pt"
    other_scene = load_scene("scenario2_panda_simple")  # same robot, another cell
    trainer = Trainer(
        other_scene, replace(base_cfg, out=tmp_path / "t", seed=5, init_from=base)
    )
    raw = torch.load(base, weights_only=True)
    for key, value in raw["actor"].items():
        torch.testing.assert_close(trainer.agent.actor.state_dict()[key], value)
        torch.testing.assert_close(trainer.agent.actor_target.state_dict()[key], value)
    trainer.run(progress=False)
    meta = torch.load(tmp_path / "t" / "policy.pt", weights_only=True)["metadata"]
    assert meta["init_from"] == str(base) and meta["init_from_scene"] == "default"
    with pytest.raises(PolicyError, match="robot 'panda'"):
        Trainer(load_scene("scenario1_kuka"), replace(base_cfg, init_from=base))
    with pytest.raises(PolicyError, match="critics"):
        Trainer(scene, replace(base_cfg, critics=2, init_from=base))


def test_transfer_critic_warmup_keeps_the_base_actor(scene, tmp_path):
    """During ``critic_warmup`` updates of a transfer run only the critics learn: the
    actor is still the base's afterwards; with no warm-up the actor moves. A run from
    scratch ignores the setting."""
    import torch

    tiny = {"warmup_steps": 16, "hidden": (32, 32), "batch_size": 16}
    base_cfg = TrainConfig(
        algo="ape2", critics=1, episodes=2, seed=0, out=tmp_path / "base",
        env=EnvConfig(max_steps=10), agent_overrides=tiny,
    )
    Trainer(scene, base_cfg).run(progress=False)
    base = torch.load(tmp_path / "base" / "policy.pt", weights_only=True)
    runs = {}
    for warmup in (10_000, 0):
        cfg = replace(base_cfg, out=tmp_path / f"w{warmup}", seed=3,
                      init_from=tmp_path / "base" / "policy.pt", critic_warmup=warmup)
        trainer = Trainer(scene, cfg)
        critic_before = {k: v.clone() for k, v in trainer.agent.critics.state_dict().items()}
        trainer.run(progress=False)
        assert trainer.agent.updates > 0
        runs[warmup] = trainer
        moved = any(not torch.equal(critic_before[k], v)
                    for k, v in trainer.agent.critics.state_dict().items())
        assert moved  # the critics learn either way
    warm, cold = runs[10_000].agent.actor.state_dict(), runs[0].agent.actor.state_dict()
    for key, value in base["actor"].items():
        torch.testing.assert_close(warm[key], value)
    assert any(not torch.equal(cold[k], v) for k, v in base["actor"].items())
    scratch = Trainer(scene, replace(base_cfg, out=tmp_path / "s", critic_warmup=10_000))
    initial = {k: v.clone() for k, v in scratch.agent.actor.state_dict().items()}
    scratch.run(progress=False)
    assert any(not torch.equal(scratch.agent.actor.state_dict()[k], v)
               for k, v in initial.items())



def test_transfer_anchor_holds_the_actor_near_the_base(scene, tmp_path):
    """With the anchor, a transfer run's actor stays closer to the base's actions than
    without it (same seed, same updates); the weight decays linearly and is 0 without a
    base or with ``anchor=0``; a negative anchor is refused."""
    import torch

    from urplanner_core.agents.config import AgentConfig

    tiny = {"warmup_steps": 16, "hidden": (32, 32), "batch_size": 16, "lr_actor": 1e-2}
    base_cfg = TrainConfig(
        algo="ape2", critics=1, episodes=3, seed=0, out=tmp_path / "base",
        env=EnvConfig(max_steps=10), agent_overrides=tiny,
    )
    Trainer(scene, base_cfg).run(progress=False)
    drift = {}
    for weight in (0.0, 50.0):
        cfg = replace(base_cfg, out=tmp_path / f"a{weight}", seed=3, critic_warmup=0,
                      init_from=tmp_path / "base" / "policy.pt",
                      agent_overrides={**tiny, "anchor": weight})
        trainer = Trainer(scene, cfg)
        agent = trainer.agent
        assert (agent.anchor_actor is not None) == (weight > 0)
        assert agent.anchor_weight == weight
        base_actor = copy.deepcopy(agent.actor)
        trainer.run(progress=False)
        assert agent.updates > 0
        if weight:
            assert agent.anchor_weight == pytest.approx(
                weight * (1 - agent.updates / agent.config.anchor_updates)
            )
        obs = torch.as_tensor(trainer.memory.state_dict()["obs"][:64], dtype=torch.float32)
        with torch.no_grad():
            x = agent.normalizer(obs)
            drift[weight] = float((agent.actor(x) - base_actor(x)).pow(2).sum(-1).mean())
    assert drift[50.0] < drift[0.0]
    scratch = Trainer(scene, replace(base_cfg, out=tmp_path / "s",
                                     agent_overrides={**tiny, "anchor": 1.0}))
    assert scratch.agent.anchor_actor is None and scratch.agent.anchor_weight == 0.0
    with pytest.raises(ValueError, match="anchor"):
        AgentConfig(anchor=-1.0)

@pytest.mark.slow
def test_bench_workcell_writes_its_table(tmp_path, capsys):
    from urplanner_core.cli import main

    out = tmp_path / "bench.md"
    args = ["bench", "workcell", "--scenes", "bookshelf_small_0001", "--classes", "seen,moving",
            "--n", "2", "--no-progress", "--no-proxy-first", "--out", str(out)]
    assert main(args) == 0
    text = out.read_text()
    assert "--no-proxy-first" in text  # the command line the table records
    assert "<!-- begin workcell -->" in text and "| bookshelf_small_0001 |" in text
    rows = [line for line in text.splitlines() if line.startswith("| bookshelf_small_0001")]
    assert [r.split(" | ")[2] for r in rows] == ["seen", "moving"]
    # The share the policy's own rollout answered sits beside the learned success.
    assert "| Learned | Rollout | Fallback |" in text
    assert all(r.split(" | ")[4].endswith("%") for r in rows)
    assert main(["bench", "workcell", "--classes", "bogus"]) == 2
    assert "unknown ['bogus']" in capsys.readouterr().err
    assert main(["bench", "workcell", "--stages", "proxy,warp"]) == 2
    assert "--stages: unknown ['warp']" in capsys.readouterr().err


def test_learned_config_switches_the_optional_stages():
    from urplanner_core.bench.workcell_bench import STAGES, learned_config
    from urplanner_core.planning.pipeline import PipelineConfig

    full = learned_config()
    assert not full.fallback and full.stages == PipelineConfig().stages
    assert full.terminal_settings.escape_samples > 0 and full.terminal_settings.unwind
    bare = learned_config(frozenset())
    assert bare.stages == () and bare.terminal_settings.escape_samples == 0
    assert bare.terminal_settings.limit_recoveries == 0 and not bare.terminal_settings.unwind
    assert learned_config(frozenset({"via"})).stages == ("via",)
    assert "via" not in learned_config(STAGES - {"via"}).stages
    assert full.proxy_first and not learned_config(proxy_first=False).proxy_first
    with pytest.raises(ValueError, match="unknown pipeline stages"):
        learned_config(frozenset({"warp"}))


def test_rotated_band(scene, yaw_scene):
    # The default scene's range is ±45° (0.7854 rad), the floor's value too.
    assert workcell.rotated_band(scene) == pytest.approx((np.pi / 8, np.pi / 4), abs=1e-5)
    assert workcell.rotated_band(yaw_scene) == pytest.approx((0.7854, 1.5708))
    assert workcell.rotated_band(scene, np.pi / 2) == pytest.approx((np.pi / 4, np.pi / 2))
    with pytest.raises(ValueError, match="rotated yaw"):
        workcell.rotated_band(scene, 4.0)
    pipeline = PlanningPipeline(scene, None, PipelineConfig(fallback=True))
    calls = workcell.run_class(scene, "rotated", 2, pipeline, None, seed=1, rotated_yaw=np.pi / 2)
    for c in calls:
        rel = scene.target_region.rotation.T @ c.base_T_goal[:3, :3]
        assert np.pi / 4 - 1e-9 <= abs(np.arctan2(rel[1, 0], rel[0, 0])) <= np.pi / 2 + 1e-9


def test_validation_skips_a_class_the_cell_cannot_pose(scene, tmp_path, monkeypatch):
    """A cell with no collision-free jittered start does not stop training: the class is
    recorded as empty and the others decide."""
    tiny = {"warmup_steps": 32, "hidden": (32, 32), "batch_size": 16}
    config = TrainConfig(
        algo="ape2", critics=1, episodes=2, seed=0, out=tmp_path / "v", eval_every=2,
        eval_goals=2, env=EnvConfig(max_steps=10), agent_overrides=tiny,
    )

    def no_jitter(scene_, rng):
        raise ValueError("no collision-free jittered start in 200 draws")

    monkeypatch.setattr(workcell, "jittered_start", no_jitter)
    Trainer(scene, config).run(progress=False)
    best = json.loads((tmp_path / "v" / "policy_best.json").read_text())
    assert best["classes"]["jittered"]["queries"] == 0
    assert "jittered start" in best["classes"]["jittered"]["note"]
    assert best["classes"]["seen"]["queries"] == 2


def test_generalization_goals_by_label(scene):
    from urplanner_core.evaluation.harness import generalization_goals

    every = generalization_goals(scene, 3, 4)
    seen = generalization_goals(scene, 3, 4, ["seen"])
    assert list(seen) == ["seen"]
    assert [g.position.tolist() for g in seen["seen"]] == [
        g.position.tolist() for g in every["seen"]
    ]
    cabinet = load_scene("shelf_cell")  # walls right beside the region: no unseen goals
    assert len(generalization_goals(cabinet, 3, 0, ["seen"])["seen"]) == 3
    with pytest.raises(ValueError, match="too few 'unseen"):
        generalization_goals(cabinet, 3, 0)
