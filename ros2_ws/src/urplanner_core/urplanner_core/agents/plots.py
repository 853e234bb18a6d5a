"""Training plots as PNG (episode reward, error variation, total success rate; Figs. 7.2–7.3)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) < window or window <= 1:
        return values
    kernel = np.ones(window) / window
    head = np.cumsum(values[: window - 1]) / np.arange(1, window)
    return np.concatenate([head, np.convolve(values, kernel, mode="valid")])


def plot_training(
    metrics: Sequence[Mapping[str, object]], path: Path, title: str = "", window: int = 20
) -> Path:
    """Three panels over episodes: reward, final position error, cumulative success rate.

    Args:
        metrics: per-episode rows with ``reward``, ``position_error``, ``success``.
        path: PNG file to write.
        title: figure title.
        window: moving-average window of the smoothed curves.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episodes = np.array([r["episode"] for r in metrics], dtype=float)
    reward = np.array([r["reward"] for r in metrics], dtype=float)
    error = np.array([r["position_error"] for r in metrics], dtype=float)
    success = np.array([r["success"] for r in metrics], dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if len(episodes):
        axes[0].plot(episodes, reward, alpha=0.3, color="tab:blue")
        axes[0].plot(episodes, _smooth(reward, window), color="tab:blue")
        axes[1].plot(episodes, 100 * error, alpha=0.3, color="tab:orange")
        axes[1].plot(episodes, 100 * _smooth(error, window), color="tab:orange")
        axes[2].plot(
            episodes,
            100 * np.cumsum(success) / np.arange(1, len(success) + 1),
            color="tab:green",
            label="total",
        )
        axes[2].plot(
            episodes,
            100 * _smooth(success, window),
            color="tab:green",
            alpha=0.5,
            label=f"rolling {window}",
        )
        axes[2].legend(loc="lower right")
    axes[0].set(xlabel="episode", ylabel="episode reward", title="Episode reward")
    axes[1].set(xlabel="episode", ylabel="final position error (cm)", title="Error variation")
    axes[1].set_yscale("log")
    axes[2].set(xlabel="episode", ylabel="success rate (%)", title="Success rate", ylim=(0, 100))
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
