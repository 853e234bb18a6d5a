"""Fig. 8.7-style figure: demonstrations vs ED2-generated trajectories (TCP paths).

Top (x–y) and side (x–z) views in the world frame over the real boxes; the target region
and its sub-area grid are drawn in the top view. Generated trajectories that failed the
verification are drawn faint red.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle

from urplanner_core.evaluation.plots import VIEWS, box_outlines
from urplanner_core.scene.scene import Scene


def _tcp_world(scene: Scene, trajectories: np.ndarray) -> np.ndarray:
    """``(n, T, dof)`` → TCP positions ``(n, T, 3)`` in the world frame."""
    n, horizon, dof = trajectories.shape
    base_T_tcp = scene.robot.tcp_pose(trajectories.reshape(-1, dof))
    world_T_base = scene.world_T_base
    pos = base_T_tcp[:, :3, 3] @ world_T_base[:3, :3].T + world_T_base[:3, 3]
    return pos.reshape(n, horizon, 3)


def plot_demos_vs_generated(
    scene: Scene,
    demos: np.ndarray,
    generated: np.ndarray,
    kept: np.ndarray,
    out: Path,
    per_axis: int = 5,
    title: str = "",
) -> Path:
    """Write a PNG: row 1 the demonstrations ``(n, T, dof)``, row 2 the generated ones.

    ``kept (m,)`` marks the generated trajectories that passed both checks.
    """
    fig = Figure(figsize=(10, 8.4))
    FigureCanvasAgg(fig)
    axs = fig.subplots(2, 2, squeeze=False)
    region = scene.target_region
    rows = [
        (f"demonstrations ({len(demos)})", [(_tcp_world(scene, demos), "tab:blue", 0.9)]),
        (
            f"ED2: {int(kept.sum())} kept / {len(generated)} generated",
            [
                (_tcp_world(scene, generated[~kept]), "tab:red", 0.25),
                (_tcp_world(scene, generated[kept]), "tab:green", 0.6),
            ],
        ),
    ]
    start = _tcp_world(scene, scene.start_configuration[None, None])[0, 0]
    for r, (label, groups) in enumerate(rows):
        for c, (axes, view) in enumerate(VIEWS):
            ax = axs[r, c]
            for outline in box_outlines(scene, axes):
                ax.add_patch(Polygon(outline, closed=True, fc="0.6", ec="0.3", lw=0.8, alpha=0.35))
            for tcp, colour, alpha in groups:
                for path in tcp:
                    ax.plot(path[:, axes[0]], path[:, axes[1]], color=colour, lw=0.8, alpha=alpha)
                if len(tcp):
                    ax.plot(tcp[:, -1, axes[0]], tcp[:, -1, axes[1]], ".", color=colour, ms=3)
            if axes == (0, 1):
                lo = region.center[:2] - region.size[:2] / 2
                cell = region.size[:2] / per_axis
                for i in range(per_axis):
                    for j in range(per_axis):
                        corner = lo + cell * np.array([i, j])
                        ax.add_patch(Rectangle(corner, *cell, fill=False, ec="k", lw=0.4))
            ax.plot(*start[list(axes)], "ks", ms=6)
            ax.set_aspect("equal", adjustable="datalim")
            ax.autoscale_view()
            ax.set_xlabel(f"{'xyz'[axes[0]]} (m)")
            ax.set_ylabel(f"{'xyz'[axes[1]]} (m)")
            ax.set_title(f"{label}: {view}", fontsize=9)
            ax.grid(True, lw=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
