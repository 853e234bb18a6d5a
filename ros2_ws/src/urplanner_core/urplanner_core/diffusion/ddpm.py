"""The ED2 diffusion model: a DDPM over joint trajectories (Sec. V-A, Eqs. 5.1–5.4).

Trajectories live in a normalized space: each joint mapped by its limits to [−1, 1]
(:meth:`GaussianDiffusion.normalize` and back). The model predicts the noise ε (Eq. 5.4);
sampling runs the reverse process of Eq. 5.3 with Σ_t = β̃_t I, clips each x̂_0 to [−1, 1]
(the joint limits) and pins the first waypoint to the start configuration by overwriting it
after every denoising step. The number of diffusion steps T is independent of the
trajectory length (horizon).

Shape contract: trajectories are ``(B, horizon, dof)``; diffusion steps ``t`` are ``(B,)``
integers in ``[0, T)`` (0-indexed; the paper's t = 1 … T).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from urplanner_core.diffusion.schedule import DiffusionSchedule, extract
from urplanner_core.diffusion.temporal_unet import TemporalUnet
from urplanner_core.safe_io import POLICY_LIMIT, InputFileError, open_bounded, write_atomically


class GaussianDiffusion(nn.Module):
    """ε_θ plus its noise schedule and the joint-limit normalization.

    Args:
        model: the noise model ε_θ(x_t, t).
        schedule: β_t and derived constants (its T is the number of diffusion steps).
        lower, upper: ``(dof,)`` joint limits (rad) that normalize to −1 and +1.
    """

    def __init__(
        self,
        model: TemporalUnet,
        schedule: DiffusionSchedule,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> None:
        super().__init__()
        self.model = model
        self.schedule = schedule
        self.horizon, self.dof = model.horizon, model.dof
        # float64, so the clipped samples map back into the limits exactly.
        lower = torch.tensor(np.array(lower, dtype=np.float64))
        upper = torch.tensor(np.array(upper, dtype=np.float64))
        if lower.shape != (self.dof,) or upper.shape != (self.dof,) or torch.any(upper <= lower):
            raise ValueError(f"GaussianDiffusion: need ({self.dof},) limits with upper > lower")
        self.register_buffer("lower", lower)
        self.register_buffer("upper", upper)
        # The pinned start is given, not predicted: it carries no loss.
        weights = torch.ones(self.horizon, self.dof)
        weights[0] = 0.0
        self.register_buffer("loss_weights", weights)

    @property
    def timesteps(self) -> int:
        """T, the number of diffusion steps."""
        return self.schedule.timesteps

    # -- normalization -----------------------------------------------------------------
    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        """Joint angles ``(…, dof)`` → [−1, 1] by the joint limits."""
        lower, upper = self.lower.to(q.dtype), self.upper.to(q.dtype)
        return 2.0 * (q - lower) / (upper - lower) - 1.0

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`."""
        lower, upper = self.lower.to(x.dtype), self.upper.to(x.dtype)
        return lower + (x + 1.0) * 0.5 * (upper - lower)

    # -- forward process ---------------------------------------------------------------
    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """τ_t = √ᾱ_t τ_0 + √(1 − ᾱ_t) ε (Eq. 5.2): ``(B, H, dof)`` at steps ``t (B,)``."""
        s = self.schedule
        return (
            extract(s.sqrt_alphas_cumprod, t, x0.shape) * x0
            + extract(s.sqrt_one_minus_alphas_cumprod, t, x0.shape) * noise
        )

    def p_losses(
        self,
        x0: torch.Tensor,
        t: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """‖ε − ε_θ(τ_t, t)‖² of Eq. 5.4 / Algorithm 1, averaged; ``x0 (B, H, dof)`` normalized.

        ``t ~ U{0, …, T−1}`` and ``ε ~ N(0, I)`` are drawn from ``generator`` unless given.
        The noised trajectory keeps the clean start waypoint, as in sampling.
        """
        batch = x0.shape[0]
        if t is None:
            t = torch.randint(0, self.timesteps, (batch,), generator=generator)
        if noise is None:
            noise = torch.randn(x0.shape, generator=generator)
        x_noisy = self.q_sample(x0, t, noise)
        x_noisy[:, 0] = x0[:, 0]
        eps = self.model(x_noisy, t)
        weighted = (eps - noise).pow(2) * self.loss_weights
        return weighted.sum() / (self.loss_weights.sum() * batch)

    # -- reverse process ---------------------------------------------------------------
    def predict_start_from_noise(
        self, x_t: torch.Tensor, t: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        """x̂_0 = √(1/ᾱ_t) x_t − √(1/ᾱ_t − 1) ε."""
        s = self.schedule
        return (
            extract(s.sqrt_recip_alphas_cumprod, t, x_t.shape) * x_t
            - extract(s.sqrt_recipm1_alphas_cumprod, t, x_t.shape) * noise
        )

    def q_posterior(
        self, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of q(τ_{t−1} | τ_t, τ_0)."""
        s = self.schedule
        mean = (
            extract(s.posterior_mean_coef1, t, x_t.shape) * x0
            + extract(s.posterior_mean_coef2, t, x_t.shape) * x_t
        )
        return mean, extract(s.posterior_log_variance_clipped, t, x_t.shape)

    @torch.no_grad()
    def p_sample(
        self, x: torch.Tensor, t: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """One denoising step τ_t → τ_{t−1} of Eq. 5.3 (no noise at t = 0)."""
        x0 = self.predict_start_from_noise(x, t, self.model(x, t)).clamp(-1.0, 1.0)
        mean, log_var = self.q_posterior(x0, x, t)
        noise = torch.randn(x.shape, generator=generator)
        nonzero = (t != 0).float().reshape(-1, *((1,) * (x.dim() - 1)))
        return mean + nonzero * (0.5 * log_var).exp() * noise

    @torch.no_grad()
    def p_sample_loop(
        self,
        shape: tuple[int, int, int],
        start: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Reverse process from white noise: normalized trajectories ``shape = (B, H, dof)``.

        ``start (dof,)`` (normalized) overwrites waypoint 0 before the first and after every
        denoising step, so every returned trajectory begins exactly there.
        """
        batch = shape[0]
        x = torch.randn(shape, generator=generator)
        x[:, 0] = start
        for i in reversed(range(self.timesteps)):
            t = torch.full((batch,), i, dtype=torch.long)
            x = self.p_sample(x, t, generator)
            x[:, 0] = start
        return x

    def sample(
        self, n: int, q_start: np.ndarray, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """``n`` joint trajectories ``(n, horizon, dof)`` (rad) starting exactly at ``q_start``."""
        start = self.normalize(torch.as_tensor(np.asarray(q_start), dtype=torch.float32))
        x = self.p_sample_loop((n, self.horizon, self.dof), start, generator)
        q = self.unnormalize(x.double()).numpy()
        q[:, 0] = q_start
        return q


ED2_FORMAT = "urplanner-ed2"
ED2_VERSION = 1


@dataclass(frozen=True)
class ED2Config:
    """The ED2 model and its training (Algorithm 1).

    Attributes:
        horizon: waypoints per trajectory (N_D of the demonstrations, Table I: 80).
        timesteps: diffusion steps T, independent of ``horizon``.
        schedule: ``cosine`` (Diffuser's default) or ``linear`` β_t.
        dim: U-Net channels at the first level.
        dim_mults: channel multipliers per U-Net level (``len − 1`` halvings of the horizon).
        kernel_size: temporal convolution kernel.
        train_steps: gradient updates.
        batch_size: trajectories per update (drawn with replacement from the demonstrations).
        lr: Adam learning rate.
        seed: seeds the weights, the batches and the diffusion noise of training.
    """

    horizon: int = 80
    timesteps: int = 80
    schedule: str = "cosine"
    dim: int = 32
    dim_mults: tuple[int, ...] = (1, 2, 4)
    kernel_size: int = 5
    train_steps: int = 2000
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.horizon, self.timesteps, self.train_steps, self.batch_size) < 1:
            raise ValueError("ED2Config: horizon, timesteps, train_steps, batch_size must be >= 1")
        if self.lr <= 0:
            raise ValueError("ED2Config: lr must be > 0")


def build_model(config: ED2Config, lower: np.ndarray, upper: np.ndarray) -> GaussianDiffusion:
    """An untrained ED2 model for joints with limits ``lower``/``upper`` ``(dof,)``."""
    torch.manual_seed(config.seed)
    unet = TemporalUnet(
        config.horizon, len(lower), config.dim, config.dim_mults, config.kernel_size
    )
    schedule = DiffusionSchedule(config.timesteps, config.schedule)
    return GaussianDiffusion(unet, schedule, lower, upper)


def train_ed2(
    model: GaussianDiffusion,
    trajectories: np.ndarray,
    config: ED2Config,
    progress: bool = False,
) -> list[float]:
    """Algorithm 1 on ``trajectories (n, horizon, dof)`` (rad); returns the loss per step."""
    from tqdm import tqdm

    data = np.asarray(trajectories, dtype=np.float32)
    if data.ndim != 3 or data.shape[1:] != (model.horizon, model.dof):
        raise ValueError(
            f"train_ed2: trajectories must be (n, {model.horizon}, {model.dof}), got {data.shape}"
        )
    x_all = model.normalize(torch.from_numpy(data))
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(model.model.parameters(), lr=config.lr, fused=True)
    losses = []
    model.train()
    bar = tqdm(range(config.train_steps), desc="ED2 train", disable=not progress, unit="step")
    for step in bar:
        idx = torch.randint(0, len(x_all), (config.batch_size,), generator=gen)
        loss = model.p_losses(x_all[idx], generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if step % 50 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
    model.eval()
    return losses


def save_ed2(
    path: str | os.PathLike[str],
    model: GaussianDiffusion,
    config: ED2Config,
    metadata: dict[str, object] | None = None,
) -> Path:
    """Write an ED2 file: ``torch.save`` of plain values and a state dict (weights only).

    Keys: ``format`` ("urplanner-ed2"), ``version``, ``config`` (ED2Config fields),
    ``model`` (state dict: U-Net weights, schedule buffers, joint limits), ``metadata``
    (scene name/hash, source and k of the demonstrations, training time, final loss).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": ED2_FORMAT,
        "version": ED2_VERSION,
        "config": {
            k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()
        },
        "model": model.state_dict(),
        "metadata": dict(metadata or {}),
    }
    return write_atomically(target, lambda tmp: torch.save(payload, tmp), "ED2 file")


def load_ed2(path: str | os.PathLike[str]) -> tuple[GaussianDiffusion, ED2Config, dict]:
    """Load :func:`save_ed2` output (``weights_only=True``): model, config, metadata."""
    source = Path(path)
    try:
        with open_bounded(source, "ED2 file", POLICY_LIMIT) as handle:
            data = torch.load(handle, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"{source}: ED2 file not found") from None
    except InputFileError as exc:
        raise ValueError(str(exc)) from None
    except Exception as exc:
        raise ValueError(f"{source}: not a readable ED2 file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != ED2_FORMAT:
        raise ValueError(f"{source}: not a URPlanner ED2 file")
    if data.get("version") != ED2_VERSION:
        raise ValueError(f"{source}: ED2 version {data.get('version')} is not supported")
    cfg = ED2Config(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in data["config"].items()}
    )
    state = data["model"]
    model = build_model(cfg, state["lower"].numpy(), state["upper"].numpy())
    model.load_state_dict(state)
    model.eval()
    return model, cfg, dict(data.get("metadata", {}))
