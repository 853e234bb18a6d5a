"""Which goal poses the planner service accepts: one rule for the service and the trainer.

The planner service refuses a goal before planning when its TCP position

- lies beyond the arm's reach (farther from joint 1's origin than the sum of the link
  lengths, plus the request's position tolerance): ``"reach"``;
- lies inside a real obstacle box: ``"obstacle"``;
- lies inside an obstacle expanded by the safety margin a_r + a_o, where no link may be:
  ``"margin"``.

The trainer draws its goals through the same rule (:meth:`GoalCheck.accepts`), so it never
trains toward a goal the service would refuse, and ``urplanner scene check`` reports the
share of the target region the rule accepts and why the rest is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.scene.scene import Scene

#: Refusal kinds, in the order they are tested.
REFUSALS = ("reach", "obstacle", "margin")


@dataclass(frozen=True)
class GoalRefusal:
    """Why a goal is refused: ``kind`` (one of :data:`REFUSALS`) and a message."""

    kind: str
    message: str


class GoalCheck:
    """The service's goal acceptance rule for one scene (see the module docstring)."""

    def __init__(self, scene: Scene) -> None:
        #: Joint 1's origin (on its axis, so fixed) and an upper bound of its TCP distance.
        self.shoulder, self.reach = scene.robot.reach()
        self._real = scene.obstacles.transformed(scene.base_T_world)
        self._expanded = scene.goal_obstacles
        self._real_inv = self._real.box_T_world
        self._expanded_inv = self._expanded.box_T_world

    def kinds(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> np.ndarray:
        """Refusal index per goal position ``(B, 3)`` (base frame): ``(B,)`` int.

        ``-1`` = accepted, else the index into :data:`REFUSALS` of the first rule that
        refuses it.
        """
        p = np.atleast_2d(np.asarray(p_goal, dtype=float))
        out = np.full(len(p), -1, dtype=int)
        span = np.linalg.norm(p - self.shoulder, axis=1)
        out[span > self.reach + position_tolerance] = 0
        for index, boxes, inv in (
            (1, self._real, self._real_inv),
            (2, self._expanded, self._expanded_inv),
        ):
            if boxes.count == 0:
                continue
            local = np.einsum("gij,bj->bgi", inv[:, :3, :3], p) + inv[None, :, :3, 3]
            inside = np.all(np.abs(local) < boxes.half_extents[None], axis=2).any(axis=1)
            out[(out < 0) & inside] = index
        return out

    def accepts(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> np.ndarray:
        """``(B,)`` True where the service accepts a goal at ``p_goal (B, 3)`` (base frame)."""
        return self.kinds(p_goal, position_tolerance) < 0

    def refusal(self, p_goal: np.ndarray, position_tolerance: float = 0.0) -> GoalRefusal | None:
        """Why the goal position ``(3,)`` (base frame) is refused, or ``None``."""
        p = np.asarray(p_goal, dtype=float).reshape(3)
        kind = int(self.kinds(p[None], position_tolerance)[0])
        if kind < 0:
            return None
        if kind == 0:
            span = float(np.linalg.norm(p - self.shoulder))
            return GoalRefusal(
                "reach",
                f"goal is {span:.3f} m from the shoulder, beyond the arm's reach of "
                f"{self.reach:.3f} m: no joint configuration reaches it",
            )
        boxes, inv, what = (
            (self._real, self._real_inv, "inside obstacle")
            if kind == 1
            else (
                self._expanded,
                self._expanded_inv,
                "within the safety margin a_r + a_o of obstacle",
            )
        )
        local = inv[:, :3, :3] @ p + inv[:, :3, 3]
        hit = int(np.flatnonzero(np.all(np.abs(local) < boxes.half_extents, axis=1))[0])
        return GoalRefusal(
            REFUSALS[kind],
            f"goal position lies {what} '{boxes.names[hit]}': the TCP cannot be there "
            "without collision",
        )


def region_acceptance(
    scene: Scene, samples: int = 2000, seed: int = 0
) -> tuple[float, dict[str, float]]:
    """Share of the target region's goals the service accepts, and the refused shares by kind.

    ``samples`` positions are drawn uniformly from the region (``default_rng(seed)``).
    """
    if samples < 1:
        raise ValueError("samples must be >= 1")
    pos, rot = scene.target_region.sample(np.random.default_rng(seed), samples)
    p_base = (scene.base_T_world[:3, :3] @ pos.T).T + scene.base_T_world[:3, 3]
    kinds = GoalCheck(scene).kinds(p_base)
    refused = {name: float(np.mean(kinds == i)) for i, name in enumerate(REFUSALS)}
    return float(np.mean(kinds < 0)), refused
