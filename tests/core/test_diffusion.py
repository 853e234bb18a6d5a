"""ED2 (Sec. V): schedule, U-Net, DDPM, expert memory, BC hybrid, DC training end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from urplanner_core.agents import expert_count, load_policy
from urplanner_core.agents.bc import HybridPolicy, hybrid_action, train_bc
from urplanner_core.diffusion import (
    DiffusionSchedule,
    ED2Config,
    TemporalUnet,
    build_model,
    fill_expert_memory,
    load_ed2,
    resample,
    save_ed2,
    train_ed2,
    trajectories_to_transitions,
)
from urplanner_core.diffusion import build as build_module
from urplanner_core.diffusion.demos import Demonstrations, make_demonstrations, sub_area_of
from urplanner_core.env import EnvConfig, ReachEnv
from urplanner_core.env.reach_env import pose_features
from urplanner_core.env.space import in_collision, path_is_free
from urplanner_core.planning.learned import LearnedPlanner
from urplanner_core.scene import load_scene
from urplanner_core.training import trainer as trainer_module
from urplanner_core.training.trainer import TrainConfig, Trainer

TINY_AGENT = {"warmup_steps": 16, "hidden": (16, 16), "batch_size": 16}


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


def _free_path(scene, n: int = 16) -> np.ndarray:
    """A short collision-free joint path from the start (a slow wrist and elbow motion)."""
    q0 = scene.start_configuration
    delta = np.array([0.0, 0.0, 0.0, 0.15, 0.0, 0.2, 0.3])
    path = q0 + np.linspace(0.0, 1.0, n)[:, None] * delta
    assert path_is_free(scene, path)
    return path


def _colliding_path(scene, n: int = 16) -> np.ndarray:
    """From the start straight down through the divider/table (shoulder pitched forward)."""
    q0 = scene.start_configuration
    q1 = q0 + np.array([0.0, 1.2, 0.0, 1.0, 0.0, 0.0, 0.0])
    q1 = scene.robot.clip(q1)
    path = q0 + np.linspace(0.0, 1.0, n)[:, None] * (q1 - q0)
    assert in_collision(scene, path).any()
    return path


# -- schedule and forward process ---------------------------------------------------------
@pytest.mark.parametrize("kind", ["linear", "cosine"])
def test_schedule_constants_match_closed_form(kind):
    s = DiffusionSchedule(20, kind)
    betas = s.betas.double().numpy()
    abar = np.cumprod(1.0 - betas)
    np.testing.assert_allclose(s.alphas_cumprod.numpy(), abar, rtol=1e-4, atol=1e-9)
    prev = np.concatenate([[1.0], abar[:-1]])
    np.testing.assert_allclose(s.alphas_cumprod_prev.numpy(), prev, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(
        s.posterior_variance.numpy(), betas * (1 - prev) / (1 - abar), rtol=1e-4, atol=1e-8
    )
    assert set(dict(s.named_buffers())) >= {"betas", "alphas_cumprod", "posterior_variance"}
    if kind == "linear":
        np.testing.assert_allclose(betas[[0, -1]], [50 * 1e-4, 0.999], rtol=1e-6)
    else:
        f = [math.cos((t / 20 + 0.008) / 1.008 * math.pi / 2) ** 2 for t in range(21)]
        np.testing.assert_allclose(abar[:10], np.array(f[1:11]) / f[0], rtol=1e-5)


def test_schedule_rejects_bad_arguments():
    with pytest.raises(ValueError, match="kind"):
        DiffusionSchedule(10, "quadratic")
    with pytest.raises(ValueError, match="timesteps"):
        DiffusionSchedule(0)


def test_q_sample_closed_form(scene):
    model = build_model(ED2Config(horizon=8, timesteps=10, dim=8, dim_mults=(1, 2)),
                        scene.robot.lower, scene.robot.upper)
    gen = torch.Generator().manual_seed(0)
    x0 = torch.rand((3, 8, 7), generator=gen) * 2 - 1
    noise = torch.randn((3, 8, 7), generator=gen)
    t = torch.tensor([0, 4, 9])
    abar = model.schedule.alphas_cumprod[t].reshape(3, 1, 1)
    expected = abar.sqrt() * x0 + (1 - abar).sqrt() * noise
    torch.testing.assert_close(model.q_sample(x0, t, noise), expected)


def test_normalization_maps_limits_to_unit_box(scene):
    model = build_model(ED2Config(horizon=8, timesteps=4, dim=8, dim_mults=(1,)),
                        scene.robot.lower, scene.robot.upper)
    lo = torch.tensor(scene.robot.lower, dtype=torch.float32)
    hi = torch.tensor(scene.robot.upper, dtype=torch.float32)
    torch.testing.assert_close(model.normalize(torch.stack([lo, hi])),
                               torch.stack([-torch.ones(7), torch.ones(7)]))
    q = torch.tensor(scene.start_configuration, dtype=torch.float32)
    torch.testing.assert_close(model.unnormalize(model.normalize(q)), q)


# -- U-Net and DDPM -----------------------------------------------------------------------
def test_unet_shape_contract():
    net = TemporalUnet(horizon=16, dof=7, dim=8, dim_mults=(1, 2, 4))
    x = torch.randn(3, 16, 7)
    assert net(x, torch.tensor([0, 5, 9])).shape == (3, 16, 7)
    with pytest.raises(ValueError, match="divisible"):
        TemporalUnet(horizon=18, dof=7, dim=8, dim_mults=(1, 2, 4))


def test_tiny_training_reduces_the_loss(scene):
    cfg = ED2Config(horizon=16, timesteps=10, dim=8, dim_mults=(1, 2), train_steps=80,
                    batch_size=8, lr=3e-3)
    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, 16)[None, :, None]
    trajs = scene.start_configuration + s * rng.uniform(-0.5, 0.5, (6, 1, 7))
    model = build_model(cfg, scene.robot.lower, scene.robot.upper)
    losses = train_ed2(model, trajs, cfg)
    assert np.mean(losses[-10:]) < 0.7 * np.mean(losses[:10])


def test_sampling_pins_the_start_and_roundtrips(scene, tmp_path):
    cfg = ED2Config(horizon=8, timesteps=5, dim=8, dim_mults=(1, 2))
    model = build_model(cfg, scene.robot.lower, scene.robot.upper)
    start = model.normalize(torch.tensor(scene.start_configuration, dtype=torch.float32))
    x = model.p_sample_loop((4, 8, 7), start, torch.Generator().manual_seed(0))
    assert torch.equal(x[:, 0], start.expand(4, -1))
    q = model.sample(4, scene.start_configuration, torch.Generator().manual_seed(1))
    assert q.shape == (4, 8, 7)
    assert np.array_equal(q[:, 0], np.broadcast_to(scene.start_configuration, (4, 7)))
    assert np.all(scene.robot.within_limits(q.reshape(-1, 7)))
    path = save_ed2(tmp_path / "ed2.pt", model, cfg, {"scene_hash": scene.content_hash})
    loaded, cfg2, meta = load_ed2(path)
    assert cfg2 == cfg and meta["scene_hash"] == scene.content_hash
    q2 = loaded.sample(4, scene.start_configuration, torch.Generator().manual_seed(1))
    np.testing.assert_allclose(q2, q, atol=1e-6)


# -- demonstrations -----------------------------------------------------------------------
def test_resample_keeps_vertices_and_bounds_steps():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.3]])
    out = resample(path, 14)
    assert out.shape == (14, 2)
    assert any(np.allclose(row, [1.0, 0.0]) for row in out)
    np.testing.assert_allclose(out[[0, -1]], path[[0, -1]])
    assert np.abs(np.diff(out, axis=0)).max() <= 0.1 + 1e-12


def test_sub_area_index_and_demo_file(scene, tmp_path):
    region = scene.target_region
    centres = region.sub_area_centres(5)
    assert np.array_equal(sub_area_of(region, centres), np.arange(25))
    assert sub_area_of(region, region.center[None] + [[0.0, 0.0, 0.3]])[0] == -1
    demos = make_demonstrations(scene, 1, seed=0, per_axis=1)
    assert demos.trajectories.shape == (1, 80, 7)
    assert np.allclose(demos.trajectories[0, 0], scene.start_configuration)
    path = demos.save(tmp_path / "demos.npz")
    with np.load(path, allow_pickle=False) as data:
        assert str(data["source"]) == "rrtconnect" and int(data["k"]) == 1
    back = Demonstrations.load(path, scene)
    np.testing.assert_array_equal(back.trajectories, demos.trajectories)
    assert back.scene_hash == scene.content_hash


def test_demonstrations_within_a_time_budget_take_turns_and_skip_what_fails(
    scene, monkeypatch
):
    """With ``time_budget`` the sub-areas take turns, a sub-area whose attempts all fail is
    skipped (without a budget it is refused), and generation stops when the time is spent
    (the former goal rule, so that every demonstration is a call of the stub planner)."""
    from types import SimpleNamespace

    from urplanner_core.diffusion import demos as demos_module

    free = _free_path(scene)
    calls = []

    class Stub:
        def __init__(self, fail_every: int = 0, sleep: float = 0.0) -> None:
            self.fail_every, self.sleep = fail_every, sleep

        def plan(self, scene, goal, q_start, rng, timeout):
            import time

            calls.append(timeout)
            time.sleep(self.sleep)
            fail = self.fail_every and len(calls) % self.fail_every == 0
            return SimpleNamespace(path=None if fail else SimpleNamespace(positions=free))

    limits = []
    monkeypatch.setattr(demos_module, "_planner",
                        lambda scene, source, *limit: limits.append(limit) or Stub())
    out = make_demonstrations(scene, 2, per_axis=2, attempts=1, consistent=False, time_budget=60.0)
    assert out.sub_area.tolist() == [0, 1, 2, 3, 0, 1, 2, 3]
    assert limits == [(demos_module.BUDGETED_SEARCH_S,)]  # a longer search than the baseline
    assert max(calls) <= demos_module.BUDGETED_SEARCH_S + 2.0
    monkeypatch.setattr(demos_module, "_planner", lambda scene, source, *limit: Stub(fail_every=2))
    calls.clear()
    out = make_demonstrations(scene, 2, per_axis=2, attempts=1, consistent=False, time_budget=60.0)
    assert out.sub_area.tolist() == [0, 2, 0, 2]  # every second query fails: skipped
    calls.clear()
    with pytest.raises(ValueError, match="sub-area 0"):  # its second demonstration
        make_demonstrations(scene, 2, per_axis=2, attempts=1, consistent=False)
    monkeypatch.setattr(demos_module, "_planner", lambda scene, source, *limit: Stub(sleep=0.2))
    calls.clear()
    out = make_demonstrations(scene, 5, per_axis=2, attempts=1, consistent=False, time_budget=0.5)
    assert 1 <= len(out) < 20 and len(calls) == len(out)
    assert calls[-1] < 0.5  # a query gets what is left of the budget, not the timeout
    monkeypatch.setattr(demos_module, "_planner", lambda scene, source, *limit: Stub(fail_every=1))
    with pytest.raises(ValueError, match="no verified demonstration in 1 s"):
        make_demonstrations(scene, 1, per_axis=1, attempts=1, consistent=False, time_budget=1.0)


# -- expert memory ------------------------------------------------------------------------
def test_colliding_trajectory_never_reaches_the_expert_memory(scene, monkeypatch):
    free, bad = _free_path(scene), _colliding_path(scene)
    memory, stats, kept = fill_expert_memory(scene, np.stack([free, bad]))
    assert kept.tolist() == [True, False]
    assert stats.rejected_slab == 1 and stats.kept == 1 and stats.yield_ == 0.5
    only_free = trajectories_to_transitions(scene, free[None])
    assert memory.size() == len(only_free.rewards)
    np.testing.assert_allclose(memory.obs[: memory.size()], only_free.obs, atol=1e-6)

    class Touching:
        min_distance = -0.001

    # A path the slab test passes but the exact check rejects is dropped as well.
    monkeypatch.setattr("urplanner_core.verify.check_path", lambda *_: Touching())
    memory, stats, kept = fill_expert_memory(scene, free[None])
    assert stats.rejected_exact == 1 and stats.kept == 0 and memory.size() == 0


def test_transitions_goal_is_final_tcp_and_actions_bounded(scene):
    free = _free_path(scene, 6)  # steps of up to 0.06 rad: some must be split
    data = trajectories_to_transitions(scene, free[None])
    env = ReachEnv(scene)
    base_T_tcp = scene.robot.tcp_pose(free[-1:])[0]
    np.testing.assert_allclose(data.goals[0], base_T_tcp)
    goal_slice = slice(7 + 9, 7 + 18)
    np.testing.assert_allclose(data.obs[:, goal_slice], pose_features(base_T_tcp[None])
                               .repeat(len(data.obs), 0))
    assert np.abs(data.actions).max() <= 1.0
    assert len(data.actions) > len(free) - 1
    np.testing.assert_allclose(data.next_obs[:-1], data.obs[1:])
    # Replaying the actions in the environment reproduces the states and rewards.
    obs = env.reset(base_T_goal=base_T_tcp, q_start=free[0])
    np.testing.assert_allclose(obs, data.obs[0], atol=1e-9)
    for a, r, nxt in zip(data.actions, data.rewards, data.next_obs, strict=True):
        step = env.step(a)
        np.testing.assert_allclose(step.obs, nxt, atol=1e-6)
        assert step.reward == pytest.approx(r, abs=1e-6)
    assert step.success


# -- BC hybrid ----------------------------------------------------------------------------
def test_hybrid_action_formula():
    bc = np.array([0.5, -0.2, 0.9])
    drl = np.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(hybrid_action(bc, drl, 0, 80, 0.1), [0.6, -0.1, 1.0])
    np.testing.assert_allclose(hybrid_action(bc, drl, 79, 80, 0.1), [0.6, -0.1, 1.0])
    np.testing.assert_allclose(hybrid_action(bc, drl, 80, 80, 0.1), [0.1, 0.1, 0.1])
    np.testing.assert_allclose(hybrid_action(bc, -drl, 200, 80, 0.1), [-0.1, -0.1, -0.1])


def _expert_memory(scene, env_config=None):
    free = _free_path(scene)
    trajs = np.stack([free, free[::-1]])
    memory, _, _ = fill_expert_memory(scene, trajs, env_config)
    return memory


def test_bc_hybrid_training_and_planner_rollout(scene, tmp_path):
    env_cfg = EnvConfig(max_steps=12)
    memory = _expert_memory(scene, env_cfg)
    offset, scale = ReachEnv(scene, env_cfg).observation_normalization()
    bc, losses = train_bc(memory, offset, scale, (16, 16), steps=60, batch_size=32)
    assert losses[-1] < losses[0]
    hybrid = HybridPolicy(bc, phi=0.1, n_d=8)
    obs = ReachEnv(scene, env_cfg).reset()
    drl = np.full(7, 0.5)
    np.testing.assert_allclose(
        hybrid.action(obs, drl, 3), np.clip(bc.act(obs) + 0.05, -1, 1), atol=1e-6
    )
    np.testing.assert_allclose(hybrid.action(obs, drl, 8), np.full(7, 0.05))
    cfg = TrainConfig(algo="ape2", critics=1, episodes=1, out=tmp_path, env=env_cfg,
                      agent_overrides=TINY_AGENT, expert="ed2", use="bc")
    trainer = Trainer(scene, cfg, hybrid=hybrid)
    trainer.run(progress=False)
    policy = load_policy(tmp_path / "policy.pt", scene)
    assert policy.hybrid is not None and policy.hybrid.n_d == 8
    assert policy.metadata["bc_hybrid"] is True and policy.metadata["expert_use"] == "bc"
    np.testing.assert_allclose(policy.hybrid.bc.act(obs), bc.act(obs), atol=1e-6)
    result = LearnedPlanner(policy, "ape2", max_steps=5).plan(
        scene, scene.goal_in_base(scene.target_region.center, scene.target_region.rotation),
        scene.start_configuration, np.random.default_rng(0))
    assert result.planning_time >= 0.0


# -- data compensation --------------------------------------------------------------------
def test_dc_batches_follow_the_schedule(scene, tmp_path, monkeypatch):
    env_cfg = EnvConfig(max_steps=20)
    expert = _expert_memory(scene, env_cfg)
    expert_obs = {row.tobytes() for row in expert.obs[: expert.size()]}
    seen = []
    original = trainer_module.sample_mixed

    def recording(interaction, em, rng, batch_size, expert_rows):
        batch = original(interaction, em, rng, batch_size, expert_rows)
        tail = batch.obs.numpy()[len(batch.obs) - expert_rows:] if expert_rows else []
        seen.append((trainer.total_steps, expert_rows, all(r.tobytes() in expert_obs
                                                            for r in tail)))
        return batch

    monkeypatch.setattr(trainer_module, "sample_mixed", recording)
    cfg = TrainConfig(algo="ddpg", episodes=2, out=tmp_path, env=env_cfg,
                      agent_overrides=TINY_AGENT, expert_period=4, expert_max=6, expert="rl")
    trainer = Trainer(scene, cfg, expert=expert)
    metrics = trainer.run(progress=False)
    assert seen and all(ok for *_, ok in seen)
    for step, rows, _ in seen:
        assert rows == expert_count(step, 16, 4, 6)
    assert max(rows for _, rows, _ in seen) == 6
    assert metrics[-1]["expert_rows"] == 6
    assert load_policy(tmp_path / "policy.pt").metadata["expert"] == "rl"


def test_train_cli_expert_ed2_dc_end_to_end(tmp_path, monkeypatch):
    from urplanner_core.cli import main

    real = build_module.make_demonstrations
    monkeypatch.setattr(  # 4 sub-areas instead of 25 keeps the test short
        build_module, "make_demonstrations", lambda *a, **kw: real(*a, per_axis=2, **kw)
    )
    seen = []
    original = trainer_module.sample_mixed

    def recording(interaction, em, rng, batch_size, expert_rows):
        seen.append((em is not None, expert_rows))
        return original(interaction, em, rng, batch_size, expert_rows)

    monkeypatch.setattr(trainer_module, "sample_mixed", recording)
    out = tmp_path / "run"
    args = ["train", "--algo", "ape2", "--critics", "1", "--episodes", "2", "--max-steps", "20",
            "--out", str(out), "--no-progress", "--expert", "ed2", "--use", "dc",
            "--n-d", "16", "--timesteps", "5", "--dim", "8", "--dim-mults", "1", "2",
            "--ed2-steps", "5", "--expert-samples", "6", "--expert-period", "4",
            "--expert-max", "8", *[f"--set={k}={json.dumps(v)}" for k, v in TINY_AGENT.items()]]
    assert main(args) == 0
    report = json.loads((out / "expert" / "expert.json").read_text())["report"]
    assert report["generated"] == 6 and report["demonstrations"] == 4
    assert (out / "expert" / "ed2.png").exists()
    assert seen and all(has_em for has_em, _ in seen)
    assert [r for _, r in seen][-1] == 8
    meta = load_policy(out / "policy.pt").metadata
    assert meta["expert"] == "ed2" and meta["expert_use"] == "dc"
    assert meta["expert_generated"] == 6


def test_consistent_demonstrations_share_a_posture_and_a_route(tmp_path):
    """The classical expert's demonstrations of a cage cell arrive in neighbouring
    configurations and share their way in: the goal configuration closest to one reference
    posture, reached along one reference route (the former rule, IK closest to the start and
    RRTConnect per goal, ended demonstrations to goals centimetres apart on other wrist
    branches)."""
    from urplanner_core.diffusion.demos import (
        ROUTE_CHECK_STEP,
        along_route,
        goal_configuration,
        reference_posture,
        reference_route,
    )
    from urplanner_core.planning.ompl_planner import OmplConfig, OmplPlanner
    from urplanner_core.scene.families import generate

    path = tmp_path / "cage.yaml"
    path.write_text(generate("cage", 101).text)
    cage = load_scene(path)
    demos = make_demonstrations(cage, 1, seed=0, per_axis=3)
    assert len(demos) == 9
    ends = demos.trajectories[:, -1]
    spread = np.abs(ends - ends.mean(axis=0)).max()
    assert spread < 1.0, f"goal configurations {spread:.2f} rad apart"
    for traj in demos.trajectories:
        np.testing.assert_allclose(traj[0], cage.start_configuration)
        assert path_is_free(cage, traj)
    # The rule's parts: the posture's IK solution reaches the goal; a route is followed up
    # to its first vertex with a free line to the goal, and refused where none has one.
    rng = np.random.default_rng(0)
    goal = cage.goal_in_base(demos.goals[0], demos.goal_rotations[0])
    q_goal = goal_configuration(cage, goal, ends[0], rng)
    assert q_goal is not None
    np.testing.assert_allclose(cage.robot.tcp_pose(q_goal)[:3, 3], goal[:3, 3], atol=1e-3)
    route = np.array([cage.start_configuration, q_goal])
    np.testing.assert_allclose(along_route(cage, route, q_goal)[-1], q_goal)
    posture = reference_posture(cage, np.random.default_rng(1))
    planner = OmplPlanner(OmplConfig(algorithm="rrtconnect"))
    route = reference_route(cage, planner, posture, np.random.default_rng(2), 10.0)
    np.testing.assert_allclose(route[[0, -1]], [cage.start_configuration, posture])
    assert path_is_free(cage, route, ROUTE_CHECK_STEP)
    blocked = cage.start_configuration.copy()
    blocked[1] = cage.robot.upper[1] + 1.0  # out of limits: no line from it is free
    assert along_route(cage, np.array([blocked]), q_goal) is None


@pytest.mark.parametrize("independent", [False, True])
def test_the_expert_setup_and_the_cli_choose_the_demonstrations_rule(
    scene, tmp_path, monkeypatch, independent
):
    """``ExpertSetup.independent_demos`` (``urplanner train --independent-demos``) and
    ``urplanner ed2 demos --independent`` plan each demonstration on its own, as the paper;
    by default they share the reference posture and route."""
    from urplanner_core.cli import main
    from urplanner_core.diffusion import build, cli
    from urplanner_core.env.reach_env import EnvConfig

    seen = []

    def stub(*args, consistent=True, **kwargs):
        seen.append(consistent)
        raise ValueError("stub: no demonstrations")

    monkeypatch.setattr(build, "make_demonstrations", stub)
    monkeypatch.setattr(cli, "make_demonstrations", stub)
    setup = build.ExpertSetup(source="demos", demos_per_area=1, independent_demos=independent)
    with pytest.raises(ValueError, match="stub"):
        build.build_expert(scene, setup, EnvConfig(), tmp_path / "em")
    flags = ["--independent"] if independent else []
    with pytest.raises(ValueError, match="stub"):
        main(["ed2", "demos", "--k", "1", "--out", str(tmp_path / "d.npz"), *flags])
    assert seen == [not independent, not independent]


def test_train_independent_demos_flag_reaches_the_expert_setup():
    from urplanner_core.cli import build_parser
    from urplanner_core.training.cli import experiment_config

    base = ["train", "--scene", "default", "--expert", "demos", "--out", "x"]
    for flags, independent in (([], False), (["--independent-demos"], True)):
        config = experiment_config(build_parser().parse_args(base + flags))
        assert config.expert.independent_demos is independent


def test_without_a_reference_route_the_first_demonstration_becomes_the_route(
    tmp_path, monkeypatch
):
    """Where RRTConnect finds no route to the reference posture (a cage whose opening it
    rarely threads), the first verified demonstration's plan is the route the others follow:
    one search instead of one per demonstration."""
    from urplanner_core.diffusion import demos as demos_module
    from urplanner_core.scene.families import generate

    path = tmp_path / "cage.yaml"
    path.write_text(generate("cage", 101).text)
    cage = load_scene(path)
    searches = []
    real = demos_module._planner

    def counted(scene, source, *limit):
        planner = real(scene, source, *limit)
        search = planner.plan_to_configuration

        def plan_to_configuration(*args, **kwargs):
            searches.append(1)
            return search(*args, **kwargs)

        planner.plan_to_configuration = plan_to_configuration
        return planner

    monkeypatch.setattr(demos_module, "_planner", counted)
    monkeypatch.setattr(demos_module, "reference_route", lambda *args, **kwargs: None)
    demos = make_demonstrations(cage, 1, seed=0, per_axis=2)
    assert len(demos) == 4 and len(searches) == 1
    for traj in demos.trajectories:
        assert path_is_free(cage, traj)
