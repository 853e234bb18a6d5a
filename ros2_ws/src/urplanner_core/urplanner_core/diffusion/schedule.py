"""Noise schedules of the DDPM forward process (Eqs. 5.1–5.3, Ho et al. 2020).

Diffusion time is 0-indexed in code: ``t ∈ {0, …, T−1}`` is the paper's ``t ∈ {1, …, T}``.
Every constant the forward and reverse processes need is computed once, in float64, and
kept as a float32 buffer of :class:`DiffusionSchedule` (so it moves with the module and is
saved in its state dict).
"""

from __future__ import annotations

import math

import torch
from torch import nn

SCHEDULES = ("linear", "cosine")


def linear_beta_schedule(timesteps: int) -> torch.Tensor:
    """β_t linear from 1e-4 to 2e-2, rescaled by 1000 / T (Ho et al.'s range at any T)."""
    scale = 1000.0 / timesteps
    return torch.linspace(scale * 1e-4, min(scale * 2e-2, 0.999), timesteps, dtype=torch.float64)


def cosine_beta_schedule(timesteps: int, s: float = 0.008) -> torch.Tensor:
    """β_t of Nichol & Dhariwal's cosine schedule (ᾱ_t = f(t)/f(0), f = cos²), clipped at 0.999."""
    steps = torch.arange(timesteps + 1, dtype=torch.float64)
    f = torch.cos(((steps / timesteps) + s) / (1 + s) * math.pi * 0.5) ** 2
    alphas_cumprod = f / f[0]
    betas = 1.0 - alphas_cumprod[1:] / alphas_cumprod[:-1]
    return betas.clamp(0.0, 0.999)


class DiffusionSchedule(nn.Module):
    """β_t and the derived constants, as buffers of shape ``(T,)``.

    Buffers: ``betas``, ``alphas_cumprod`` (ᾱ_t), ``alphas_cumprod_prev`` (ᾱ_{t−1}, 1 at t=0),
    ``sqrt_alphas_cumprod``, ``sqrt_one_minus_alphas_cumprod`` (Eq. 5.2),
    ``sqrt_recip_alphas_cumprod``, ``sqrt_recipm1_alphas_cumprod`` (x̂_0 from ε),
    ``posterior_variance`` (β̃_t = β_t (1 − ᾱ_{t−1}) / (1 − ᾱ_t), Σ_t of Eq. 5.3),
    ``posterior_log_variance_clipped``, ``posterior_mean_coef1``/``posterior_mean_coef2``
    (μ̃_t = coef1 · x̂_0 + coef2 · x_t).
    """

    def __init__(self, timesteps: int, kind: str = "cosine") -> None:
        super().__init__()
        if timesteps < 1:
            raise ValueError("DiffusionSchedule: timesteps must be >= 1")
        if kind not in SCHEDULES:
            raise ValueError(f"DiffusionSchedule: kind must be one of {SCHEDULES}, got '{kind}'")
        self.timesteps = timesteps
        self.kind = kind
        betas = linear_beta_schedule(timesteps) if kind == "linear" else cosine_beta_schedule(
            timesteps
        )
        alphas = 1.0 - betas
        alphas_cumprod = torch.cumprod(alphas, dim=0)
        alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), alphas_cumprod[:-1]])
        posterior_variance = betas * (1.0 - alphas_cumprod_prev) / (1.0 - alphas_cumprod)
        buffers = {
            "betas": betas,
            "alphas_cumprod": alphas_cumprod,
            "alphas_cumprod_prev": alphas_cumprod_prev,
            "sqrt_alphas_cumprod": alphas_cumprod.sqrt(),
            "sqrt_one_minus_alphas_cumprod": (1.0 - alphas_cumprod).sqrt(),
            "sqrt_recip_alphas_cumprod": (1.0 / alphas_cumprod).sqrt(),
            "sqrt_recipm1_alphas_cumprod": (1.0 / alphas_cumprod - 1.0).sqrt(),
            "posterior_variance": posterior_variance,
            # β̃_0 = 0: use β̃_1 in the log so it stays finite (as Ho et al. and Diffuser do).
            "posterior_log_variance_clipped": torch.log(
                torch.cat([posterior_variance[1:2], posterior_variance[1:]])
                if timesteps > 1
                else betas
            ),
            "posterior_mean_coef1": betas * alphas_cumprod_prev.sqrt() / (1.0 - alphas_cumprod),
            "posterior_mean_coef2": (1.0 - alphas_cumprod_prev)
            * alphas.sqrt()
            / (1.0 - alphas_cumprod),
        }
        for name, value in buffers.items():
            self.register_buffer(name, value.to(torch.float32))


def extract(values: torch.Tensor, t: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    """``values (T,)`` at ``t (B,)``, shaped ``(B, 1, …)`` to broadcast against ``shape``."""
    return values.gather(0, t).reshape(t.shape[0], *((1,) * (len(shape) - 1)))
