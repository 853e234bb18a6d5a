"""Actor-critic core: configs, the batched ensemble, Eq. 4.8 gradients, APE2 selection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from urplanner_core.agents import (
    ActorCriticAgent,
    AgentConfig,
    ReplayBuffer,
    algorithm_config,
    expert_count,
    sample_mixed,
)
from urplanner_core.agents.buffer import to_batch
from urplanner_core.agents.networks import CriticEnsemble


def _batch(rng, n=16, obs_dim=6, act_dim=3, dones=None):
    arrays = (
        rng.normal(size=(n, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, obs_dim)).astype(np.float32),
        (np.zeros(n) if dones is None else dones).astype(np.float32),
    )
    return to_batch(arrays)


def test_algorithm_configs():
    assert algorithm_config("ddpg").critics == 1
    td3 = algorithm_config("td3")
    assert (td3.critics, td3.target_rule, td3.actor_q, td3.policy_delay) == (2, "min", "first", 2)
    e3ac = algorithm_config("e3ac")
    assert (e3ac.critics, e3ac.target_rule, e3ac.actor_q) == (5, "mean", "mean")
    for k, base_rule in ((1, "own"), (2, "min"), (5, "mean")):
        ape2 = algorithm_config("ape2", k)
        assert ape2.ape2 and ape2.critics == k and ape2.target_rule == base_rule
        assert ape2.name == f"APE2:{k}C" and ape2.actor_q == "mean"
    cfg = AgentConfig()
    assert cfg.candidates == 7  # M = 2 noise scales x N = 3 + the raw action (Table I)
    assert (cfg.lr_actor, cfg.tau, cfg.batch_size, cfg.gamma) == (1e-3, 0.01, 64, 0.98)
    assert (cfg.memory_capacity, cfg.eta_horizon, cfg.horizon) == (60_000, 2e5, 1)
    assert (cfg.omega1, cfg.omega2) == (0.6, 0.1)
    with pytest.raises(ValueError, match="unknown algorithm"):
        algorithm_config("sac")
    with pytest.raises(ValueError, match="critics"):
        AgentConfig(critics=0)


def test_ensemble_equals_independent_critics():
    torch.manual_seed(0)
    ens = CriticEnsemble(6, 3, critics=4, hidden=(8, 8))
    obs, act = torch.randn(10, 6), torch.randn(10, 3)
    out = ens(obs, act)
    assert out.shape == (4, 10)
    x = torch.cat([obs, act], -1)
    for k in range(4):
        h = x
        for i, (w, b) in enumerate(zip(ens.weights, ens.biases, strict=True)):
            h = h @ w[k] + b[k, 0]
            if i < len(ens.weights) - 1:
                h = torch.relu(h)
        torch.testing.assert_close(out[k], h[:, 0])
    assert not torch.allclose(out[0], out[1])  # independently initialized


def test_hybrid_loss_gradient_per_critic():
    """∂(Σ_k L_H,k)/∂θ_k equals ∂L_H,k/∂θ_k with the other critics held fixed (Eq. 4.8)."""
    rng = np.random.default_rng(0)
    cfg = algorithm_config("ape2", 3, hidden=(8,))
    agent = ActorCriticAgent(6, 3, cfg, seed=1)
    batch = _batch(rng)
    loss, _ = agent.critic_loss(batch)
    agent.critics.zero_grad()
    loss.backward()
    grads = [p.grad.clone() for p in agent.critics.parameters()]
    with torch.no_grad():
        y = agent._targets(batch)
        q_all = agent.critics(batch.obs, batch.actions)
    w1, w2, k = cfg.omega1, cfg.omega2, cfg.critics
    for j in range(k):
        agent.critics.zero_grad()
        q = agent.critics(batch.obs, batch.actions)
        q_mixed = torch.stack([q[i] if i == j else q_all[i] for i in range(k)])
        td2 = (y - q_mixed).pow(2)
        q_ltr = q_mixed.mean(0)
        l_h = w1 * td2[j] + (1 - w1) / k * td2.sum(0) + w2 * (q_mixed[j] - q_ltr).pow(2)
        l_h.mean().backward()
        for p, g in zip(agent.critics.parameters(), grads, strict=True):
            torch.testing.assert_close(p.grad[j], g[j], rtol=1e-5, atol=1e-7)


def test_single_critic_hybrid_loss_is_plain_td():
    rng = np.random.default_rng(1)
    plain = ActorCriticAgent(6, 3, algorithm_config("ddpg", hidden=(8,)), seed=2)
    hybrid = ActorCriticAgent(6, 3, algorithm_config("ape2", 1, hidden=(8,)), seed=2)
    batch = _batch(rng)
    torch.testing.assert_close(plain.critic_loss(batch)[0], hybrid.critic_loss(batch)[0])


def test_targets_follow_the_rule_and_stop_at_terminals():
    rng = np.random.default_rng(2)
    dones = np.array([1.0] * 4 + [0.0] * 12)
    batch = _batch(rng, dones=dones)
    for algo, k in (("ddpg", 1), ("e3ac", 5), ("td3", 2)):
        agent = ActorCriticAgent(
            6, 3, algorithm_config(algo, k, hidden=(8,), target_noise=0.0), seed=3
        )
        y = agent._targets(batch)
        with torch.no_grad():
            nxt = agent.critics_target(batch.next_obs, agent.actor_target(batch.next_obs))
        reduce = {
            "own": nxt,
            "mean": nxt.mean(0).expand_as(nxt),
            "min": nxt.min(0).values.expand_as(nxt),
        }[agent.config.target_rule]
        expected = batch.rewards + 0.98 * (1 - batch.dones) * reduce
        torch.testing.assert_close(y, expected)
        torch.testing.assert_close(y[:, :4], batch.rewards[:4].expand(k, -1))


def test_actor_update_increases_q_ltr():
    rng = np.random.default_rng(3)
    agent = ActorCriticAgent(6, 3, algorithm_config("e3ac", hidden=(16,)), seed=4)
    batch = _batch(rng, n=64)
    with torch.no_grad():
        before = agent.critics(batch.obs, agent.actor(batch.obs)).mean()
    agent.critics.requires_grad_(False)
    for _ in range(20):
        loss = agent.actor_loss(batch)
        agent.actor_opt.zero_grad()
        loss.backward()
        agent.actor_opt.step()
    with torch.no_grad():
        after = agent.critics(batch.obs, agent.actor(batch.obs)).mean()
    assert after > before


def test_candidates_and_hybrid_selection():
    rng = np.random.default_rng(4)
    agent = ActorCriticAgent(6, 3, algorithm_config("ape2", 5, hidden=(8,)), seed=5)
    raw = np.zeros(3)
    cands = agent.candidates(raw, rng)
    assert cands.shape == (7, 3)
    np.testing.assert_array_equal(cands[0], raw)
    assert np.all(np.abs(cands) <= 1.0)
    obs = rng.normal(size=6)
    immediate = rng.normal(size=7)
    peek = lambda actions, horizon: (None, immediate)  # noqa: E731
    best0, v0 = agent.select(obs, cands, peek, eta=0.0)
    assert best0 == int(np.argmax(immediate))
    np.testing.assert_allclose(v0, immediate)
    best1, v1 = agent.select(obs, cands, peek, eta=1.0)
    assert best1 == int(np.argmax(agent.q_ltr(obs, cands)))
    _, vh = agent.select(obs, cands, peek, eta=0.25)
    np.testing.assert_allclose(vh, 0.25 * agent.q_ltr(obs, cands) + 0.75 * immediate)
    agent.updates = int(agent.config.eta_horizon // 2)
    assert agent.eta == pytest.approx(0.5)


def test_frozen_numpy_nets_match_the_torch_modules():
    """The planner's NumPy forward passes give the agent's numbers and selections."""
    from urplanner_core.agents.inference import FrozenNets

    rng = np.random.default_rng(8)
    agent = ActorCriticAgent(
        6,
        3,
        algorithm_config("ape2", 5),
        seed=2,
        obs_offset=rng.normal(size=6),
        obs_scale=rng.uniform(0.5, 2.0, 6),
    )
    nets = FrozenNets(agent)
    obs = rng.normal(size=(4, 6))
    np.testing.assert_allclose(nets.policy(obs), agent.policy(obs), atol=1e-5)
    np.testing.assert_allclose(nets.policy(obs[0]), agent.policy(obs[0]), atol=1e-5)
    cands = agent.candidates(agent.policy(obs[0]), rng)
    with torch.no_grad():
        o = agent.normalizer(torch.as_tensor(obs[0], dtype=torch.float32).expand(7, -1))
        q_all = agent.critics(o, torch.as_tensor(cands, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(nets.q_values(obs[0], cands), q_all, atol=1e-4)
    np.testing.assert_allclose(nets.q_ltr(obs[0], cands), agent.q_ltr(obs[0], cands), atol=1e-4)
    immediate = rng.normal(size=7)
    peek = lambda actions, horizon: (None, immediate)  # noqa: E731
    for eta in (0.0, 0.3, 1.0):
        best, value = nets.select(obs[0], cands, peek, eta)
        ref_best, ref_value = agent.select(obs[0], cands, peek, eta=eta)
        np.testing.assert_allclose(value, ref_value, atol=1e-4)
        assert best == ref_best
    # A snapshot: training the agent further does not change the copy.
    before = nets.policy(obs)
    with torch.no_grad():
        agent.actor.net[0].weight.add_(1.0)
    np.testing.assert_array_equal(nets.policy(obs), before)


def test_update_counts_and_delays():
    rng = np.random.default_rng(5)
    agent = ActorCriticAgent(6, 3, algorithm_config("td3", hidden=(8,)), seed=6)
    infos = [agent.update(_batch(rng)) for _ in range(4)]
    assert agent.updates == 4
    assert ["actor_loss" in i for i in infos] == [False, True, False, True]


def test_replay_buffer_fifo_and_state():
    buf = ReplayBuffer(3, 2, 1)
    for i in range(5):
        buf.add(np.full(2, i), np.full(1, i), i, np.full(2, i + 1), i == 4)
    assert buf.size() == 3
    assert sorted(buf.rewards.tolist()) == [2.0, 3.0, 4.0]
    batch = buf.sample(np.random.default_rng(0), 8)
    assert batch.obs.shape == (3, 2) and batch.obs.dtype == torch.float32
    copy = ReplayBuffer(3, 2, 1)
    copy.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(copy.obs, buf.obs)
    assert (copy.pos, copy.full) == (buf.pos, buf.full)


def test_expert_mixing_follows_eq_5_6():
    assert [expert_count(t, 64, 2000, 32) for t in (0, 1999, 2000, 9000, 10**6)] == [
        0,
        0,
        1,
        4,
        32,
    ]
    assert expert_count(10**6, 16, 2000, 32) == 16
    im, em = ReplayBuffer(100, 2, 1), ReplayBuffer(100, 2, 1)
    for _ in range(50):
        im.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False)
        em.add(np.ones(2), np.ones(1), 1.0, np.ones(2), False)
    rng = np.random.default_rng(0)
    batch = sample_mixed(im, em, rng, 32, expert_rows=5)
    assert batch.rewards.shape == (32,) and int(batch.rewards.sum()) == 5
    small = ReplayBuffer(100, 2, 1)
    for _ in range(10):
        small.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False)
    assert sample_mixed(small, em, rng, 32, expert_rows=4).rewards.shape == (10,)
    assert int(sample_mixed(im, None, rng, 32, expert_rows=5).rewards.sum()) == 0
