"""Behaviour-cloned start (``TrainConfig.bc_start``) and its corrective rows (DART)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.diffusion.expert import (
    corrective_rows,
    respaced,
    trajectory_transitions,
)
from urplanner_core.env.reach_env import EnvConfig, ReachEnv
from urplanner_core.env.space import path_is_free
from urplanner_core.scene import load_scene
from urplanner_core.training import trainer as trainer_module
from urplanner_core.training.trainer import RunError, TrainConfig, Trainer

TINY = {"warmup_steps": 16, "hidden": (32, 32), "batch_size": 16}


@pytest.fixture(scope="module")
def scene():
    return load_scene("default")


@pytest.fixture(scope="module")
def memory(scene) -> ReplayBuffer:
    """An expert memory of two free straight joint paths from the scene's start."""
    env = ReachEnv(scene)
    q0 = scene.start_configuration
    paths = []
    for delta in (np.array([0.5, -0.3, 0.2, 0.3, 0.0, 0.2, 0.4]),
                  np.array([-0.5, 0.2, -0.2, 0.2, 0.1, -0.2, -0.3])):
        path = q0 + np.linspace(0.0, 1.0, 30)[:, None] * delta[: len(q0)]
        assert path_is_free(scene, path)
        paths.append(path)
    parts = [trajectory_transitions(env, p) for p in paths]
    obs = np.concatenate([p.obs for p in parts])
    mem = ReplayBuffer(len(obs), env.obs_dim, env.action_dim)
    mem.add_many(obs, *(np.concatenate([getattr(p, k) for p in parts])
                        for k in ("actions", "rewards", "next_obs", "dones")))
    return mem


def test_goal_poses_are_the_observed_goals(scene, memory):
    env = ReachEnv(scene)
    obs = memory.gather(np.arange(memory.size()))[0]
    goals = env.goal_poses(obs)
    again = np.stack([env.evaluate(obs[i : i + 1, : env.action_dim], goals[i]).obs[0]
                      for i in range(0, len(obs), 7)])
    np.testing.assert_allclose(again, obs[::7], atol=1e-5)
    np.testing.assert_allclose(goals[:, :3, :3] @ goals[:, :3, :3].transpose(0, 2, 1),
                               np.broadcast_to(np.eye(3), (len(obs), 3, 3)), atol=1e-5)


def test_respaced_walks_the_same_polyline_at_full_speed():
    path = np.array([[0.0, 0.0], [0.3, 0.1], [0.3, 0.5]])
    out = respaced(path, 0.05)
    steps = np.abs(np.diff(out, axis=0)).max(axis=1)
    np.testing.assert_allclose(steps[:-1], 0.05, atol=1e-9)
    assert 0 < steps[-1] <= 0.05 + 1e-9
    np.testing.assert_array_equal(out[[0, -1]], path[[0, -1]])
    first, second = out[out[:, 1] <= 0.1 + 1e-12], out[out[:, 1] > 0.1 + 1e-12]
    np.testing.assert_allclose(first[:, 1], first[:, 0] / 3.0, atol=1e-9)  # on segment 1
    np.testing.assert_allclose(second[:, 0], 0.3)  # on segment 2
    assert len(respaced(path[:1].repeat(3, axis=0), 0.05)) == 1


def test_corrective_rows_label_disturbed_free_states_back_onto_the_path(scene, memory):
    env = ReachEnv(scene)
    obs, _, _, next_obs, _ = memory.gather(np.arange(memory.size()))
    out_obs, out_act = corrective_rows(env, memory, np.random.default_rng(0), copies=2)
    dof, step = env.action_dim, env.max_joint_step
    assert np.all(np.abs(out_act) <= 1.0)
    # The demonstrations at full speed: all but the last two actions have a joint at the
    # bound, and the end is held.
    goals = env.goal_poses(out_obs)
    q = out_obs[:, :dof].astype(float)
    poses = env.goal_poses(obs).reshape(len(obs), -1)
    n = int(np.flatnonzero(np.any(np.diff(poses, axis=0) != 0, axis=1))[0]) + 1  # demo 1's rows
    demo = np.concatenate([obs[:n, :dof], next_obs[n - 1 : n, :dof]]).astype(float)
    fast = respaced(demo, step)
    np.testing.assert_allclose(q[: len(fast)], fast, atol=1e-5)
    np.testing.assert_allclose(np.abs(out_act[: len(fast) - 2]).max(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(out_act[len(fast) - 1], 0.0, atol=1e-6)
    assert len(out_obs) > 2 * len(fast)
    # Every row is a free state with its observation under its goal; a disturbed one's
    # action points at the next configuration of the respaced demonstration (reached
    # exactly where no joint saturates).
    for i in range(0, len(out_obs), 7):
        ev = env.evaluate(q[i : i + 1], goals[i])
        assert not ev.collided[0]
        np.testing.assert_allclose(ev.obs[0], out_obs[i], atol=1e-4)
    targets = np.concatenate([fast, respaced(np.concatenate(
        [obs[n:, :dof], next_obs[-1:, :dof]]).astype(float), step)])
    moved = q + out_act * step
    free = np.all(np.abs(out_act) < 1.0 - 1e-6, axis=1)
    assert free.sum() > 3
    gaps = np.abs(moved[free][:, None, :] - targets[None]).max(axis=2).min(axis=1)
    assert np.mean(gaps < 1e-4) > 0.95
    with pytest.raises(ValueError, match="copies"):
        corrective_rows(env, memory, np.random.default_rng(0), copies=-1)


def _config(tmp_path, **kw) -> TrainConfig:
    return TrainConfig(algo="ape2", critics=1, episodes=2, seed=0, out=tmp_path / "run",
                       env=EnvConfig(max_steps=10), agent_overrides=TINY, expert="demos",
                       **kw)


def test_bc_start_clones_the_expert_and_anchors_the_actor_to_it(scene, memory, tmp_path):
    obs, actions, *_ = memory.gather(np.arange(memory.size()))
    scratch = Trainer(scene, _config(tmp_path / "s"), expert=memory)
    cloned = Trainer(scene, _config(tmp_path / "c", bc_start=400, critic_warmup=10_000),
                     expert=memory)

    def agreement(trainer: Trainer) -> float:
        """Mean cosine between the actor's and the demonstrations' actions (the clone
        learns them at full speed, so their direction)."""
        with torch.no_grad():
            out = trainer.agent.actor(trainer.agent.normalizer(torch.from_numpy(obs)))
        return float(torch.nn.functional.cosine_similarity(
            out, torch.from_numpy(actions), dim=1).mean())

    assert agreement(cloned) > 0.8 and agreement(cloned) > agreement(scratch) + 0.3
    assert cloned.agent.anchor_actor is not None and scratch.agent.anchor_actor is None
    assert cloned.agent.anchor_weight > 0.0
    clone = {k: v.clone() for k, v in cloned.agent.actor.state_dict().items()}
    cloned.run(progress=False)
    assert cloned.agent.updates > 0
    # The critic warm-up keeps the cloned actor while the critics learn.
    for key, value in clone.items():
        torch.testing.assert_close(cloned.agent.actor.state_dict()[key], value)
    meta = torch.load(tmp_path / "c" / "run" / "policy.pt", weights_only=True)["metadata"]
    assert meta["bc_start_rows"] > memory.size() and meta["bc_start_loss"] < 1.0
    assert meta["bc_start_corrections"] == ""  # no correction rounds asked
    # The same seed rebuilds the same clone (a resume's anchor).
    again = Trainer(scene, _config(tmp_path / "a", bc_start=400), expert=memory)
    for key, value in again.agent.anchor_actor.state_dict().items():
        torch.testing.assert_close(cloned.agent.anchor_actor.state_dict()[key], value)


def test_a_clone_that_already_answers_trains_no_episode(scene, memory, tmp_path, monkeypatch):
    seen = []

    def validate(self: Trainer) -> float:
        seen.append(self.episode)
        return 1.0

    monkeypatch.setattr(trainer_module.Trainer, "evaluate_and_keep_best", validate)
    cfg = _config(tmp_path, bc_start=50, eval_every=1, stop_validation=0.95)
    trainer = Trainer(scene, cfg, expert=memory)
    trainer.run(progress=False)
    assert seen == [0] and trainer.episode == 0 and trainer.agent.updates == 0
    assert (tmp_path / "run" / "policy.pt").exists()
    # Below the target it trains on.
    monkeypatch.setattr(trainer_module.Trainer, "evaluate_and_keep_best",
                        lambda self: seen.append(self.episode) or 0.5)
    seen.clear()
    Trainer(scene, replace(cfg, out=tmp_path / "more"), expert=memory).run(progress=False)
    assert seen == [0, 1, 2]


def test_bc_start_needs_expert_data(scene, tmp_path, capsys):
    from urplanner_core.cli import main

    with pytest.raises(RunError, match="expert data"):
        Trainer(scene, _config(tmp_path, bc_start=10))
    with pytest.raises(ValueError, match="use dc"):
        _config(tmp_path, bc_start=10, use="bc")
    assert main(["train", "--out", str(tmp_path / "x"), "--bc-start", "10",
                 "--no-progress"]) != 0
    assert "--bc-start clones expert data" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_correction_rounds_add_expert_plans_from_where_the_clone_fails(scene, memory, tmp_path):
    """A clone of two demonstrations fails most training calls; each failure gets an
    IK + RRTConnect plan from a few steps before its first overlap, the plans join the
    expert memory (verified, so no overlapping row), and μ_BC is fitted again."""
    from urplanner_core.training import clone

    env = ReachEnv(scene, EnvConfig(max_steps=40))
    trainer = Trainer(scene, _config(tmp_path), expert=memory)
    lines = []
    bc, grown, report = clone.clone_expert(
        scene, env, memory, trainer.calls, (32, 32), 200, seed=0, rounds=1, report=lines.append
    )
    assert len(lines) == 3 and "correction round 1/1" in lines[1]
    assert report.failed[0] > 0 and report.corrections[0] > 0
    assert grown.size() == memory.size() + report.transitions > memory.size()
    old = memory.gather(np.arange(memory.size()))
    new = grown.gather(np.arange(grown.size()))
    np.testing.assert_array_equal(new[0][: memory.size()], old[0])
    # Corrections are collision-free demonstrations: the "dirty" flag never rises.
    assert not new[0][:, -1].any()
    reached, path, hit = clone.rollout(env, bc, scene.goal_in_base(
        scene.target_region.center, np.eye(3)), scene.start_configuration)
    assert path.shape[1] == scene.robot.dof and (hit is None or hit < len(path))


def test_correction_rounds_that_would_end_after_the_deadline_are_skipped(
    scene, memory, tmp_path
):
    """With a deadline too near for a round (its plans' budget and a fit), the clone of the
    memory is returned at once, the rounds skipped with the reason; a far deadline runs
    them; the trainer passes its ``validate_by``, which a resume does not check."""
    import time

    from urplanner_core.training import clone

    env = ReachEnv(scene, EnvConfig(max_steps=40))
    trainer = Trainer(scene, _config(tmp_path), expert=memory)
    lines = []
    near = time.time() + clone.ROUND_BUDGET_S / 2
    bc, kept, report = clone.clone_expert(
        scene, env, memory, trainer.calls, (32, 32), 200, seed=0, rounds=2,
        report=lines.append, deadline=near,
    )  # fmt: skip
    assert kept is memory and report.failed == [] and report.corrections == []
    assert "2 of 2 correction rounds skipped" in lines[-1] and "deadline" in lines[-1]
    far = time.time() + 10 * clone.ROUND_BUDGET_S
    _, grown, report = clone.clone_expert(
        scene, env, memory, trainer.calls, (32, 32), 200, seed=0, rounds=1, deadline=far
    )
    assert len(report.failed) == 1 and grown.size() >= memory.size()
    due = Trainer(scene, replace(_config(tmp_path / "due"), validate_by=near), expert=memory)
    assert due.settings() == Trainer(scene, _config(tmp_path / "now"), expert=memory).settings()


def test_goal_postures_are_where_the_demonstrations_arrive(scene, memory):
    """Corrections aim at the arrival posture of the nearest demonstration: the memory's
    rows whose TCP is at its goal, with that goal (base frame) and configuration."""
    from urplanner_core.training.clone import ARRIVED, goal_postures

    env = ReachEnv(scene)
    goals, postures = goal_postures(env, memory)
    assert len(goals) >= 2 and postures.shape == (len(goals), scene.robot.dof)
    for goal, q in zip(goals, postures, strict=True):
        assert np.linalg.norm(scene.robot.tcp_pose(q)[:3, 3] - goal) <= ARRIVED + 1e-9
    ends = memory.gather(np.arange(memory.size()))[3][:, : env.action_dim]
    last = [ends[29 - 1], ends[-1]]  # each 30-waypoint path's last step
    for q in last:
        assert np.min(np.abs(postures - q).max(axis=1)) < 1e-9
