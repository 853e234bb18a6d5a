"""Deployment-time forward passes of a trained agent in NumPy (no autograd, no torch calls).

The planner evaluates μ(s) once and Q_LTR on the M×N+1 candidates at every rollout step.
The networks are tiny (in × 256 × 256 × out), so a torch call is dominated by its fixed
dispatch cost (tensor wrapping, module hooks, ~0.1–0.4 ms per forward on this machine),
not by arithmetic. :class:`FrozenNets` copies the weights once into float32 arrays and runs
the same layers with ``numpy`` matrix products: the same numbers as the torch modules up to
float32 rounding, at a fraction of the cost.

The copy is a snapshot: it does not follow later training updates of the agent.
"""

from __future__ import annotations

import numpy as np
import torch

from urplanner_core.agents.agent import ActorCriticAgent, PeekFn


def _array(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy().astype(np.float32, copy=True)


class FrozenNets:
    """The actor, the K-critic ensemble and the observation normalization of an agent.

    Args:
        agent: the trained agent whose weights are copied.
    """

    def __init__(self, agent: ActorCriticAgent) -> None:
        linears = [m for m in agent.actor.net if isinstance(m, torch.nn.Linear)]
        #: Actor layers ``(W (in, out), b (out,))``: ReLU between them, tanh at the end.
        self.actor = [(_array(m.weight).T.copy(), _array(m.bias)) for m in linears]
        #: Critic layers ``(W (K, in, out), b (K, 1, out))``: ReLU between them.
        self.critics = [
            (_array(w), _array(b))
            for w, b in zip(agent.critics.weights, agent.critics.biases, strict=True)
        ]
        self.offset = _array(agent.normalizer.offset)
        self.scale = _array(agent.normalizer.scale)
        self.config = agent.config
        # μ(s) of one observation, the rollout's per-step call: the normalization folded
        # into the first layer, ((s − o) / c) W + b = s (W / c) + (b − (o / c) W).
        (w0, b0), *rest = self.actor
        self._actor_folded = [
            (
                (w0 / self.scale[:, None]).astype(np.float32),
                (b0 - (self.offset / self.scale) @ w0).astype(np.float32),
            ),
            *rest,
        ]
        self._folded_lists: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]] | None = None

    @property
    def actor_folded(self) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """The actor's layers with the normalization folded into the first: float32
        weights ``(in, out)`` and biases ``(out,)`` applied to the raw observation (ReLU
        between layers, tanh at the end), as tuples of C-contiguous arrays for the compiled
        rollout (a numba typed list would cost ~0.8 s of compilation in every process)."""
        if self._folded_lists is None:
            self._folded_lists = (
                tuple(np.ascontiguousarray(w) for w, _ in self._actor_folded),
                tuple(np.ascontiguousarray(b) for _, b in self._actor_folded),
            )
        return self._folded_lists

    def _normalize(self, obs: np.ndarray) -> np.ndarray:
        return (np.asarray(obs, dtype=np.float32) - self.offset) / self.scale

    def policy(self, obs: np.ndarray) -> np.ndarray:
        """μ(s): ``(obs_dim,)`` → ``(act_dim,)`` or ``(B, obs_dim)`` → ``(B, act_dim)``."""
        if np.ndim(obs) == 1:
            x = np.asarray(obs, dtype=np.float32)
            *hidden, (w_out, b_out) = self._actor_folded
            for w, b in hidden:
                x = np.maximum(x @ w + b, 0.0)
            return np.tanh(x @ w_out + b_out).astype(float)
        x = self._normalize(np.atleast_2d(obs))
        last = len(self.actor) - 1
        for i, (w, b) in enumerate(self.actor):
            x = x @ w + b
            x = np.tanh(x) if i == last else np.maximum(x, 0.0)
        out = x.astype(float)
        return out[0] if np.ndim(obs) == 1 else out

    def q_values(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """All K critics on ``obs (obs_dim,)`` with ``actions (C, act_dim)``: ``(K, C)``."""
        actions = np.asarray(actions, dtype=np.float32)
        state = np.broadcast_to(self._normalize(obs), (len(actions), len(self.offset)))
        x = np.concatenate([state, actions], axis=1)[None]
        last = len(self.critics) - 1
        for i, (w, b) in enumerate(self.critics):
            x = np.matmul(x, w) + b
            if i < last:
                x = np.maximum(x, 0.0)
        return x[..., 0].astype(float)

    def q_ltr(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Q_LTR (Eq. 4.3), the mean over the K critics: ``(C,)``."""
        return self.q_values(obs, actions).mean(axis=0)

    def select(
        self, obs: np.ndarray, actions: np.ndarray, peek: PeekFn, eta: float
    ) -> tuple[int, np.ndarray]:
        """Eq. 4.6 as :meth:`ActorCriticAgent.select`, with these forward passes."""
        _, immediate = peek(actions, self.config.horizon)
        value = (1.0 - eta) * immediate
        if eta > 0.0:
            value = value + eta * self.q_ltr(obs, actions)
        return int(np.argmax(value)), value
