"""Replay memories: the interaction memory (IM) and an expert memory (EM) mixed into batches.

A small API (``add``, ``sample``, ``size``) returning typed batches; every random draw
comes from an injected ``np.random.Generator``. The state can be exported as plain arrays
(``state_dict``) so checkpoints need no pickle.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

_FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


class Batch(NamedTuple):
    """A batch of transitions (s, a, r, s', done) as float32 tensors.

    obs: ``(B, obs_dim)``; actions: ``(B, act_dim)``; rewards: ``(B,)``;
    next_obs: ``(B, obs_dim)``; dones: ``(B,)`` 1.0 where s' is terminal (no bootstrap).
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    dones: torch.Tensor


class ReplayBuffer:
    """Fixed-capacity FIFO of transitions."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, act_dim), np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.pos = 0
        self.full = False

    def size(self) -> int:
        """Number of stored transitions."""
        return self.capacity if self.full else self.pos

    def add(
        self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray, done: bool
    ) -> None:
        """Store one transition (overwriting the oldest when full)."""
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.next_obs[i], self.dones[i] = next_obs, float(done)
        self.pos = (self.pos + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def add_many(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Store ``(n, …)`` transitions."""
        for row in zip(obs, actions, rewards, next_obs, dones, strict=True):
            self.add(*row)

    def indices(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` uniform random indices of stored transitions."""
        if self.size() == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return rng.integers(0, self.size(), size=count)

    def gather(self, idx: np.ndarray) -> tuple[np.ndarray, ...]:
        """The arrays of the transitions at ``idx``."""
        return (
            self.obs[idx],
            self.actions[idx],
            self.rewards[idx],
            self.next_obs[idx],
            self.dones[idx],
        )

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        """A uniform batch (fewer rows while the buffer holds fewer than ``batch_size``)."""
        return to_batch(self.gather(self.indices(rng, min(batch_size, self.size()))))

    def state_dict(self) -> dict[str, np.ndarray | int | bool]:
        """Plain-array state (for checkpoints)."""
        n = self.size()
        arrays = {k: getattr(self, k)[:n].copy() for k in _FIELDS}
        return {**arrays, "pos": self.pos, "full": self.full}

    def load_state_dict(self, state: dict[str, np.ndarray | int | bool]) -> None:
        """Restore :meth:`state_dict` output."""
        n = len(state["rewards"])
        if n > self.capacity or state["obs"].shape[1:] != self.obs.shape[1:]:
            raise ValueError("replay state does not fit this buffer")
        for key in _FIELDS:
            getattr(self, key)[:n] = state[key]
        self.pos = int(state["pos"])
        self.full = bool(state["full"])


def to_batch(arrays: tuple[np.ndarray, ...]) -> Batch:
    """Arrays (obs, actions, rewards, next_obs, dones) → a tensor :class:`Batch`."""
    return Batch(*(torch.from_numpy(np.ascontiguousarray(a)) for a in arrays))


def expert_count(step: int, batch_size: int, period: float, maximum: int) -> int:
    """B_EM = clip(⌊t / T_B⌋, 0, B_EM_max) of Eq. 5.6, never more than the batch."""
    return int(min(max(step // period, 0), maximum, batch_size))


def sample_mixed(
    interaction: ReplayBuffer,
    expert: ReplayBuffer | None,
    rng: np.random.Generator,
    batch_size: int,
    expert_rows: int,
) -> Batch:
    """A batch of ``B_IM = B − B_EM`` interaction rows and ``B_EM`` expert rows (Eq. 5.6).

    While IM holds fewer than ``B`` transitions, ``B`` shrinks to what it holds.
    """
    b = min(batch_size, interaction.size())
    em = 0 if expert is None or expert.size() == 0 else min(expert_rows, b)
    parts = [interaction.gather(interaction.indices(rng, b - em))] if b - em > 0 else []
    if em:
        parts.append(expert.gather(expert.indices(rng, em)))
    if not parts:
        raise ValueError("cannot sample from an empty replay buffer")
    return to_batch(tuple(np.concatenate(cols) for cols in zip(*parts, strict=True)))
