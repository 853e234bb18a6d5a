"""One actor-critic core; DDPG, TD3, E3AC and APE2 are configurations of it (Sec. IV).

The update reads like the paper:

* TD error of critic k (Eq. 4.7): ``L_k = y_k − Q_k(s, a)``, with ``y_k`` from the target
  rule (own target critic, min, or mean over the K target critics).
* Hybrid critic loss (Eq. 4.8), each critic optimized by its own
  ``L_H,k = ω1 L_k² + (1−ω1)/K Σ_j L_j² + ω2 (Q_k − Q_LTR)²`` (the other critics' terms
  enter as constants for critic k's gradient).
* Actor (Eq. 4.10): ascend ``Q_LTR(s, μ(s)) = 1/K Σ_k Q_k`` (Q_1 for TD3); in a transfer
  run with ``anchor`` > 0, plus a decaying pull toward the base policy's action.
* Action selection (Eqs. 4.2–4.6): raw action plus M×N Gaussian perturbations, scored by
  ``V_HPE = η Q_LTR + (1−η) R_IR``, ``η = clip(t_c / T, 0, 1)``, R_IR from the
  environment's analytic peek.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch

from urplanner_core.agents.buffer import Batch
from urplanner_core.agents.config import AgentConfig
from urplanner_core.agents.networks import Actor, CriticEnsemble, soft_update

#: peek(actions (C, dof), horizon) -> (next_obs (C, obs_dim), R_IR (C,)).
PeekFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]


class Normalizer(torch.nn.Module):
    """Fixed affine observation normalization ``(obs − offset) / scale`` (stored in policies)."""

    def __init__(self, offset: np.ndarray, scale: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("offset", torch.as_tensor(offset, dtype=torch.float32))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, obs_dim)`` → normalized ``(B, obs_dim)``."""
        return (obs - self.offset) / self.scale


class ActorCriticAgent:
    """Actor, K-critic ensemble, their targets and optimizers, plus the update counter t_c."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        config: AgentConfig,
        seed: int = 0,
        obs_offset: np.ndarray | None = None,
        obs_scale: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        torch.manual_seed(seed)
        self.normalizer = Normalizer(
            np.zeros(obs_dim) if obs_offset is None else obs_offset,
            np.ones(obs_dim) if obs_scale is None else obs_scale,
        )
        self.actor = Actor(obs_dim, act_dim, config.hidden)
        self.critics = CriticEnsemble(obs_dim, act_dim, config.critics, config.hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critics_target = copy.deepcopy(self.critics).requires_grad_(False)
        self._actor_opt: torch.optim.Adam | None = None
        self._critic_opt: torch.optim.Adam | None = None
        self.updates = 0
        self.torch_gen = torch.Generator().manual_seed(seed + 1)
        #: The frozen base actor of a transfer run (:meth:`init_from`), else ``None``.
        self.anchor_actor: Actor | None = None

    # The optimizers are built on first use: a policy loaded for planning never updates,
    # and the first Adam of a process costs ~1 s (torch imports its optimizer machinery),
    # once per planner process at start-up. Fused Adam (one kernel over all parameters):
    # the same update as the default per-tensor loop, ~2.7x faster for the 5-critic weight
    # stacks on this CPU.
    @property
    def actor_opt(self) -> torch.optim.Adam:
        """The actor's optimizer (built on first use)."""
        if self._actor_opt is None:
            self._actor_opt = torch.optim.Adam(
                self.actor.parameters(), lr=self.config.lr_actor, fused=True
            )
        return self._actor_opt

    @property
    def critic_opt(self) -> torch.optim.Adam:
        """The critics' optimizer (built on first use)."""
        if self._critic_opt is None:
            self._critic_opt = torch.optim.Adam(
                self.critics.parameters(), lr=self.config.lr_critic, fused=True
            )
        return self._critic_opt

    # -- acting ------------------------------------------------------------------------
    @property
    def eta(self) -> float:
        """η = clip(t_c / T, 0, 1) of Eq. 4.5."""
        return float(np.clip(self.updates / self.config.eta_horizon, 0.0, 1.0))

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic μ(s): ``(obs_dim,)`` → ``(act_dim,)`` or ``(B, obs_dim)`` → ``(B, …)``."""
        with torch.no_grad():
            x = torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32)
            out = self.actor(self.normalizer(x)).numpy().astype(float)
        return out[0] if np.ndim(obs) == 1 else out

    def candidates(self, raw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A_t of Eq. 4.2: ``(M·N + 1, act_dim)``, the raw action first, clipped to [−1, 1]."""
        cfg = self.config
        sigmas = np.repeat(np.asarray(cfg.noise_scales, dtype=float), cfg.noise_repeats)
        noise = rng.standard_normal((len(sigmas), self.act_dim)) * sigmas[:, None]
        return np.clip(np.vstack([raw, raw + noise]), -1.0, 1.0)

    def q_ltr(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q_LTR (Eq. 4.3) of ``actions (C, act_dim)`` in state ``obs (obs_dim,)``: ``(C,)``."""
        with torch.no_grad():
            o = torch.as_tensor(obs, dtype=torch.float32).expand(len(actions), -1)
            a = torch.as_tensor(actions, dtype=torch.float32)
            return self.critics(self.normalizer(o), a).mean(0).numpy().astype(float)

    def select(
        self, obs: np.ndarray, actions: np.ndarray, peek: PeekFn, eta: float | None = None
    ) -> tuple[int, np.ndarray]:
        """Eq. 4.6: index of the best candidate by V_HPE, and the V_HPE values ``(C,)``."""
        eta = self.eta if eta is None else eta
        _, immediate = peek(actions, self.config.horizon)
        value = (1.0 - eta) * immediate
        if eta > 0.0:
            value = value + eta * self.q_ltr(obs, actions)
        return int(np.argmax(value)), value

    def act(
        self,
        obs: np.ndarray,
        rng: np.random.Generator,
        explore: bool = True,
        peek: PeekFn | None = None,
    ) -> np.ndarray:
        """The action to execute in state ``obs``.

        APE2 (``config.ape2`` and a ``peek``): best of the M×N+1 candidates by V_HPE.
        Otherwise μ(s) plus Gaussian exploration noise when ``explore``.
        """
        raw = self.policy(obs)
        if self.config.ape2 and peek is not None and explore:
            actions = self.candidates(raw, rng)
            best, _ = self.select(obs, actions, peek)
            return actions[best]
        if explore:
            noise = rng.standard_normal(self.act_dim) * self.config.exploration_noise
            return np.clip(raw + noise, -1.0, 1.0)
        return raw

    # -- learning ----------------------------------------------------------------------
    def _targets(self, batch: Batch) -> torch.Tensor:
        """y of Eq. 4.7 per critic: ``(K, B)``."""
        cfg = self.config
        with torch.no_grad():
            next_obs = self.normalizer(batch.next_obs)
            next_act = self.actor_target(next_obs)
            if cfg.target_noise > 0.0:
                noise = torch.randn(next_act.shape, generator=self.torch_gen) * cfg.target_noise
                noise = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
                next_act = (next_act + noise).clamp(-1.0, 1.0)
            q_next = self.critics_target(next_obs, next_act)
            if cfg.target_rule == "min":
                q_next = q_next.min(0, keepdim=True).values.expand_as(q_next)
            elif cfg.target_rule == "mean":
                q_next = q_next.mean(0, keepdim=True).expand_as(q_next)
            return batch.rewards + cfg.gamma * (1.0 - batch.dones) * q_next

    def critic_loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """Σ_k L_H,k (Eq. 4.8) for APE2, else Σ_k mean L_k²; plus logged values."""
        cfg = self.config
        k = cfg.critics
        q = self.critics(self.normalizer(batch.obs), batch.actions)
        td = self._targets(batch) - q
        sq = td.pow(2)
        if cfg.ape2 and k > 1:
            # Critic k's own loss: the other critics' terms are constants for its gradient.
            sq_others = sq.detach().sum(0, keepdim=True) - sq.detach()
            q_ltr = (q + (q.detach().sum(0, keepdim=True) - q.detach())) / k
            per_critic = (
                cfg.omega1 * sq
                + (1.0 - cfg.omega1) / k * (sq + sq_others)
                + cfg.omega2 * (q - q_ltr).pow(2)
            )
        else:
            per_critic = sq
        loss = per_critic.mean(1).sum()
        return loss, {"critic_loss": float(sq.detach().mean()), "q_mean": float(q.detach().mean())}

    @property
    def anchor_weight(self) -> float:
        """β_t of the transfer anchor (:class:`AgentConfig` ``anchor``); 0 without a base."""
        cfg = self.config
        if self.anchor_actor is None or cfg.anchor <= 0:
            return 0.0
        return cfg.anchor * max(0.0, 1.0 - self.updates / cfg.anchor_updates)

    def actor_loss(self, batch: Batch) -> torch.Tensor:
        """−Q_LTR(s, μ(s)) (Eq. 4.10), or −Q_1 for TD3; with the transfer anchor active,
        ``−Q/mean|Q| + β_t mean ‖μ(s) − μ_base(s)‖²``."""
        obs = self.normalizer(batch.obs)
        action = self.actor(obs)
        q = self.critics(obs, action)
        q_used = q[0] if self.config.actor_q == "first" else q.mean(0)
        weight = self.anchor_weight
        if weight <= 0.0:
            return -q_used.mean()
        with torch.no_grad():
            base = self.anchor_actor(obs)
        scale = q_used.detach().abs().mean().clamp_min(1e-6)
        return -q_used.mean() / scale + weight * (action - base).pow(2).sum(-1).mean()

    def update(self, batch: Batch, actor: bool = True) -> dict[str, float]:
        """One critic update; actor and soft target updates every ``policy_delay``.

        ``actor=False``: the critics alone (their targets follow), the actor is kept: the
        critic warm-up of a transfer run, which fits the critics to a changed cell before
        their gradients move a policy that already works."""
        loss, info = self.critic_loss(batch)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        self.updates += 1
        if not actor:
            soft_update(self.critics_target, self.critics, self.config.tau)
        elif self.updates % self.config.policy_delay == 0:
            self.critics.requires_grad_(False)
            actor_loss = self.actor_loss(batch)
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.critics.requires_grad_(True)
            soft_update(self.actor_target, self.actor, self.config.tau)
            soft_update(self.critics_target, self.critics, self.config.tau)
            info["actor_loss"] = float(actor_loss.detach())
        info["eta"] = self.eta
        return info

    # -- state -------------------------------------------------------------------------
    def init_from(self, other: ActorCriticAgent) -> None:
        """Start from ``other``'s networks (transfer learning): actor, critics and their
        targets are copied; optimizers, replay and schedules start fresh. With
        ``config.anchor`` > 0 a frozen copy of ``other``'s actor becomes the anchor.

        Raises ValueError unless both have the same dimensions, critics and hidden layers.
        """
        mine = (self.obs_dim, self.act_dim, self.config.critics, tuple(self.config.hidden))
        theirs = (other.obs_dim, other.act_dim, other.config.critics, tuple(other.config.hidden))
        if mine != theirs:
            raise ValueError(
                f"cannot start from a policy with (obs, act, critics, hidden) = {theirs}: "
                f"this run trains {mine}"
            )
        self.actor.load_state_dict(other.actor.state_dict())
        self.critics.load_state_dict(other.critics.state_dict())
        self.actor_target.load_state_dict(other.actor.state_dict())
        self.critics_target.load_state_dict(other.critics.state_dict())
        if self.config.anchor > 0:
            self.anchor_actor = copy.deepcopy(other.actor).requires_grad_(False)

    def state_dict(self) -> dict[str, object]:
        """Everything needed to resume (tensors and plain values only)."""
        return {
            "actor": self.actor.state_dict(),
            "critics": self.critics.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critics_target": self.critics_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "updates": self.updates,
            "torch_gen": self.torch_gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` output."""
        self.actor.load_state_dict(state["actor"])
        self.critics.load_state_dict(state["critics"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critics_target.load_state_dict(state["critics_target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.normalizer.load_state_dict(state["normalizer"])
        self.updates = int(state["updates"])
        self.torch_gen.set_state(state["torch_gen"])
