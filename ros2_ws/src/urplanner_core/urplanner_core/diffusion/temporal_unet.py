"""Temporal U-Net ε_θ(τ_t, t) over joint trajectories, after Janner et al.'s Diffuser.

1-D convolutions over time (channels = joints), residual blocks that add a diffusion-time
embedding, ``len(dim_mults) − 1`` halvings of the horizon on the way down and as many
doublings on the way up, with skip connections between the two.

One change to Diffuser's layout: Diffuser never uses the skip of its first (full-resolution)
level, so the output is rebuilt from the halved horizon. That suits its x_0-predicting
configurations (smooth targets), but the ε target of Eq. 5.4 is white noise at full
resolution: without that skip the ε-loss stalls near 0.17 even at t = T (where ε_θ only has
to return its input). A last residual block here merges the full-resolution skip back in.

Shape contract: ``x: (B, horizon, dof)``, ``t: (B,)`` integer diffusion steps →
``(B, horizon, dof)``; ``horizon`` must be divisible by ``2 ** (len(dim_mults) − 1)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    """Transformer-style sinusoidal embedding of the diffusion step: ``(B,)`` → ``(B, dim)``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        arg = t.float()[:, None] * freq[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


def _groups(channels: int, n_groups: int) -> int:
    """The largest group count ≤ ``n_groups`` dividing ``channels`` (tiny models stay valid)."""
    return math.gcd(channels, n_groups)


class Conv1dBlock(nn.Module):
    """Conv1d → GroupNorm → Mish: ``(B, C_in, H)`` → ``(B, C_out, H)``."""

    def __init__(self, inp: int, out: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(inp, out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(_groups(out, n_groups), out),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    """Two conv blocks with the time embedding added in between, plus a 1×1 residual."""

    def __init__(self, inp: int, out: int, embed_dim: int, kernel_size: int = 5) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [Conv1dBlock(inp, out, kernel_size), Conv1dBlock(out, out, kernel_size)]
        )
        self.time_mlp = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, out))
        self.residual_conv = nn.Conv1d(inp, out, 1) if inp != out else nn.Identity()

    def forward(self, x: torch.Tensor, t_emb: torch.Tensor) -> torch.Tensor:
        """``x (B, C_in, H)``, ``t_emb (B, embed_dim)`` → ``(B, C_out, H)``."""
        out = self.blocks[0](x) + self.time_mlp(t_emb)[:, :, None]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class TemporalUnet(nn.Module):
    """ε_θ: predicts the noise of a noised trajectory.

    Args:
        horizon: trajectory length (waypoints, N_D of the demonstrations).
        dof: joints per waypoint (the channels of the 1-D convolutions).
        dim: channels at the first level; level i has ``dim * dim_mults[i]``.
        dim_mults: channel multipliers per level (Diffuser: ``(1, 2, 4, 8)``).
        kernel_size: temporal kernel of the conv blocks.
    """

    def __init__(
        self,
        horizon: int,
        dof: int,
        dim: int = 32,
        dim_mults: Sequence[int] = (1, 2, 4),
        kernel_size: int = 5,
    ) -> None:
        super().__init__()
        if dim < 2 or dim % 2 or not dim_mults:
            raise ValueError("TemporalUnet: dim must be an even number >= 2, dim_mults non-empty")
        factor = 2 ** (len(dim_mults) - 1)
        if horizon % factor:
            raise ValueError(
                f"TemporalUnet: horizon {horizon} must be divisible by {factor} "
                f"({len(dim_mults) - 1} down-samplings)"
            )
        self.horizon, self.dof = horizon, dof
        dims = [dof, *(dim * m for m in dim_mults)]
        in_out = list(zip(dims[:-1], dims[1:], strict=True))
        embed = dim
        self.time_mlp = nn.Sequential(
            SinusoidalPosEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
        )
        self.downs = nn.ModuleList()
        for i, (d_in, d_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(d_in, d_out, embed, kernel_size),
                        ResidualTemporalBlock(d_out, d_out, embed, kernel_size),
                        nn.Conv1d(d_out, d_out, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid_block1 = ResidualTemporalBlock(mid, mid, embed, kernel_size)
        self.mid_block2 = ResidualTemporalBlock(mid, mid, embed, kernel_size)
        self.ups = nn.ModuleList()
        # As in Diffuser, every level on the way up doubles the horizon; the first level's
        # skip is merged by top_block at full resolution.
        for d_in, d_out in reversed(in_out[1:]):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(d_out * 2, d_in, embed, kernel_size),
                        ResidualTemporalBlock(d_in, d_in, embed, kernel_size),
                        nn.ConvTranspose1d(d_in, d_in, 4, 2, 1),
                    ]
                )
            )
        self.top_block = ResidualTemporalBlock(dims[1] * 2, dim, embed, kernel_size)
        self.final_conv = nn.Sequential(
            Conv1dBlock(dim, dim, kernel_size), nn.Conv1d(dim, dof, 1)
        )

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``x (B, horizon, dof)``, ``t (B,)`` → predicted noise ``(B, horizon, dof)``."""
        x = x.transpose(1, 2)
        t_emb = self.time_mlp(t)
        skips = []
        for block1, block2, down in self.downs:
            x = block2(block1(x, t_emb), t_emb)
            skips.append(x)
            x = down(x)
        x = self.mid_block2(self.mid_block1(x, t_emb), t_emb)
        for block1, block2, up in self.ups:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(block2(block1(x, t_emb), t_emb))
        x = self.top_block(torch.cat([x, skips.pop()], dim=1), t_emb)
        return self.final_conv(x).transpose(1, 2)
