"""Actor and the K-critic ensemble (Sec. VII-A shapes: in × 256 × 256 × out).

The ensemble holds all K critics' weights as stacked tensors and evaluates them with
batched matrix products: one forward for all K critics, not a Python loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class Actor(nn.Module):
    """μ(s): state → action in [−1, 1]^dof (ReLU hidden layers, tanh output)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers += [nn.Linear(width, act_dim), nn.Tanh()]
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs: (B, obs_dim)`` → ``(B, act_dim)``."""
        return self.net(obs)


class CriticEnsemble(nn.Module):
    """K critics Q_k(s, a) as one batched module.

    Parameters are ``(K, in, out)`` weight stacks; layer l computes
    ``x_l = relu(x_{l-1} @ W_l + b_l)`` for all critics with one ``torch.baddbmm``.
    Each critic is initialized like ``nn.Linear`` (independently, so they differ).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, critics: int, hidden: Sequence[int] = (256, 256)
    ) -> None:
        super().__init__()
        self.critics = critics
        dims = [obs_dim + act_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(dims[:-1], dims[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(critics, fan_in, fan_out).uniform_(-bound, bound)
            b = torch.empty(critics, 1, fan_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """All critics on the same batch.

        Args:
            obs: ``(B, obs_dim)``; act: ``(B, act_dim)``.

        Returns:
            ``(K, B)`` Q-values.
        """
        x = torch.cat([obs, act], dim=-1).unsqueeze(0).expand(self.critics, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x.squeeze(-1)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging θ' ← τ θ + (1 − τ) θ' (in place, no gradient)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters(), strict=True):
            t.mul_(1.0 - tau).add_(s, alpha=tau)
