"""Trajectory plots: TCP paths over the scene's real boxes, top (x–y) and side (x–z) views.

World frame; each planner one colour, each trial one line. Figures are drawn on matplotlib's
Agg canvas without pyplot, so no display and no global backend switch are needed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Polygon
from scipy.spatial import ConvexHull, QhullError

from urplanner_core.evaluation.harness import Goal
from urplanner_core.planning.path import JointPath
from urplanner_core.scene.scene import Scene

#: (axis indices, label) of the two views.
VIEWS = (((0, 1), "top (x-y)"), ((0, 2), "side (x-z)"))
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def box_outlines(scene: Scene, axes: tuple[int, int]) -> list[np.ndarray]:
    """Projected outline ``(k, 2)`` of each real box onto two world axes."""
    boxes = scene.obstacles
    outlines = []
    for world_T_box, half in zip(boxes.world_T_box, boxes.half_extents, strict=True):
        corners = (_CORNERS * half) @ world_T_box[:3, :3].T + world_T_box[:3, 3]
        pts = corners[:, list(axes)]
        try:
            outlines.append(pts[ConvexHull(pts).vertices])
        except QhullError:  # degenerate outline, e.g. a zero-thickness box
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            outlines.append(np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]]))
    return outlines


def plot_tcp_paths(
    scene: Scene,
    goals: Sequence[Goal],
    paths: Mapping[str, Sequence[Sequence[JointPath]]],
    out: Path,
    title: str = "",
) -> Path:
    """Write a PNG: one row per goal, top and side views.

    Args:
        scene: the workcell (real boxes are drawn).
        goals: the goals, one row each.
        paths: planner name → per goal, the successful paths of its trials.
        out: PNG file to write (folders created).
        title: figure title.
    """
    rows = len(goals)
    fig = Figure(figsize=(10, 4.2 * rows))
    FigureCanvasAgg(fig)
    axs = fig.subplots(rows, 2, squeeze=False)
    colours = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    world_T_base = scene.world_T_base
    start = (world_T_base @ scene.robot.tcp_pose(scene.start_configuration))[:3, 3]
    for r, goal in enumerate(goals):
        for c, (axes, view) in enumerate(VIEWS):
            ax = axs[r, c]
            for outline in box_outlines(scene, axes):
                ax.add_patch(Polygon(outline, closed=True, fc="0.6", ec="0.3", lw=0.8, alpha=0.35))
            for i, (name, per_goal) in enumerate(paths.items()):
                colour = colours[i % len(colours)]
                for j, path in enumerate(per_goal[r]):
                    tcp_base = path.tcp_path(scene)
                    tcp = tcp_base @ world_T_base[:3, :3].T + world_T_base[:3, 3]
                    label = name if j == 0 else None
                    ax.plot(tcp[:, axes[0]], tcp[:, axes[1]], color=colour, lw=1.0, label=label)
            ax.plot(*start[list(axes)], "ks", ms=6, label="start")
            ax.plot(*goal.position[list(axes)], "r*", ms=12, label="goal")
            ax.set_aspect("equal", adjustable="datalim")
            ax.autoscale_view()
            names = "xyz"
            ax.set_xlabel(f"{names[axes[0]]} (m)")
            ax.set_ylabel(f"{names[axes[1]]} (m)")
            ax.set_title(f"{goal.label}: {view}")
            ax.grid(True, lw=0.3)
    axs[0, 1].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
