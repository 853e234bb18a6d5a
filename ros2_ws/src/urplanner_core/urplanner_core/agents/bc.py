"""Behaviour cloning on the expert memory and the BC + DRL hybrid policy (Sec. V-B).

μ_BC has the actor's shape (Sec. VII-A: state × 256 × 256 × action, tanh) and is fitted by
L_BC = (a_E − μ_BC(s_E))² on EM. The hybrid policy of Eq. 5.5 executes
``a_t = μ_BC(s_t) + φ ā_t`` for the first N_D steps of an episode and ``φ ā_t`` after, where
ā_t is the DRL agent's (selected) action; the sum is clipped to the action bounds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

from urplanner_core.agents.agent import Normalizer
from urplanner_core.agents.buffer import ReplayBuffer
from urplanner_core.agents.networks import Actor

#: peek(actions (C, dof), horizon) -> (next_obs (C, obs_dim), R_IR (C,)).
PeekFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]


class BCPolicy(nn.Module):
    """μ_BC(s): the actor network behind the policies' fixed observation normalization."""

    def __init__(
        self,
        obs_offset: np.ndarray,
        obs_scale: np.ndarray,
        act_dim: int,
        hidden: Sequence[int] = (256, 256),
    ) -> None:
        super().__init__()
        self.normalizer = Normalizer(obs_offset, obs_scale)
        self.actor = Actor(len(obs_offset), act_dim, hidden)
        self.hidden = tuple(hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs (B, obs_dim)`` → ``(B, act_dim)`` in [−1, 1]."""
        return self.actor(self.normalizer(obs))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ_BC of ``(obs_dim,)`` → ``(act_dim,)`` (or batched ``(B, …)``), no gradient."""
        with torch.no_grad():
            x = torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32)
            out = self(x).numpy().astype(float)
        return out[0] if np.ndim(obs) == 1 else out


def train_bc(
    memory: ReplayBuffer,
    obs_offset: np.ndarray,
    obs_scale: np.ndarray,
    hidden: Sequence[int] = (256, 256),
    steps: int = 3000,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    progress: bool = False,
) -> tuple[BCPolicy, list[float]]:
    """Fit μ_BC to the (s, a) pairs of ``memory`` by MSE; returns it and the loss per step."""
    from tqdm import tqdm

    if memory.size() == 0:
        raise ValueError("train_bc: the expert memory is empty")
    torch.manual_seed(seed)
    bc = BCPolicy(obs_offset, obs_scale, memory.actions.shape[1], hidden)
    opt = torch.optim.Adam(bc.actor.parameters(), lr=lr, fused=True)
    rng = np.random.default_rng(seed)
    losses = []
    for _ in tqdm(range(steps), desc="BC", disable=not progress, unit="step"):
        obs, actions, *_ = memory.gather(memory.indices(rng, batch_size))
        loss = (bc(torch.from_numpy(obs)) - torch.from_numpy(actions)).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    bc.eval()
    return bc, losses


def hybrid_action(
    bc_action: np.ndarray, drl_action: np.ndarray, step: int, n_d: int, phi: float
) -> np.ndarray:
    """Eq. 5.5: ``clip(μ_BC(s) + φ ā, −1, 1)`` while ``step < n_d``, then ``φ ā``.

    ``bc_action`` ``(dof,)`` broadcasts against ``drl_action`` ``(dof,)`` or ``(C, dof)``;
    ``step`` counts the episode's executed steps from 0.
    """
    drl_action = np.asarray(drl_action, dtype=float)
    if step < n_d:
        return np.clip(np.asarray(bc_action, dtype=float) + phi * drl_action, -1.0, 1.0)
    return phi * drl_action


class HybridPolicy:
    """μ_BC with its φ and N_D: turns the agent's actions into the executed ones.

    Used alike by the trainer and the learned planner, so a policy runs at deployment with
    the hybrid it was trained under.
    """

    def __init__(self, bc: BCPolicy, phi: float = 0.1, n_d: int = 80) -> None:
        if phi <= 0 or n_d < 0:
            raise ValueError("HybridPolicy: phi must be > 0 and n_d >= 0")
        self.bc, self.phi, self.n_d = bc, float(phi), int(n_d)

    def action(self, obs: np.ndarray, drl_action: np.ndarray, step: int) -> np.ndarray:
        """The executed action(s) for the agent's ``drl_action`` at episode step ``step``."""
        bc_action = self.bc.act(obs) if step < self.n_d else 0.0
        return hybrid_action(bc_action, drl_action, step, self.n_d, self.phi)

    def peek(self, peek: PeekFn, obs: np.ndarray, step: int) -> PeekFn:
        """The environment's ``peek`` seen through the hybrid: scores what would execute."""

        def hybrid_peek(actions: np.ndarray, horizon: int = 1) -> tuple[np.ndarray, np.ndarray]:
            return peek(self.action(obs, actions, step), horizon)

        return hybrid_peek

    def state(self) -> dict[str, object]:
        """What a policy file stores: ``bc`` (state dict), ``hidden``, ``phi``, ``n_d``."""
        return {
            "bc": self.bc.state_dict(),
            "hidden": list(self.bc.hidden),
            "phi": self.phi,
            "n_d": self.n_d,
        }

    @classmethod
    def from_state(cls, state: dict[str, object]) -> HybridPolicy:
        """Inverse of :meth:`state`."""
        weights = state["bc"]
        offset = weights["normalizer.offset"].numpy()
        scale = weights["normalizer.scale"].numpy()
        act_dim = weights[next(k for k in reversed(list(weights)) if k.endswith("bias"))].shape[0]
        bc = BCPolicy(offset, scale, int(act_dim), tuple(state["hidden"]))
        bc.load_state_dict(weights)
        bc.eval()
        return cls(bc, float(state["phi"]), int(state["n_d"]))
