"""Which goal poses the planner service accepts: one rule for the service and the trainer.

The planner service refuses a goal before planning when its TCP position

- lies beyond the arm's reach (farther from joint 1's origin than the sum of the link
  lengths, plus the request's position tolerance): ``"reach"``;
- lies inside a real obstacle box: ``"obstacle"``;
- lies inside an obstacle expanded by the safety margin a_r + a_o, where no link may be:
  ``"margin"``.

A pose goal is refused as well when the goal pose alone puts a link segment in collision
(:meth:`GoalCheck.pose_refusal`): the segments rigid in the TCP frame (the hand, a held
object) sit where the goal pose puts them in every configuration that reaches it, so when
one of them overlaps an expanded obstacle, no collision-free configuration of the
parameterized space reaches the goal, and neither the learned stages nor IK + RRTConnect
(which plan in the same space) can answer it. The test is exact, not a guess: it takes the
request's tolerances off the boxes first, so a pose within tolerance of the goal is refused
only if it collides as well. It costs one slab test of a few segments.

The trainer draws its goals through the same rule (:meth:`GoalCheck.accepts`), so it never
trains toward a goal the service would refuse, and ``urplanner scene check`` reports the
share of the target region the rule accepts and why the rest is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from urplanner_core.geometry.slab import segment_box_overlap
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
        # The pose rule (pose_refusal): the end points rigid in the TCP frame, the segments
        # with both ends rigid and the rigid ends of the others, in the parameterized space.
        robot = scene.robot
        self._robot = robot
        self._offset = scene.safety_offset
        self._boxes = scene.reachable_obstacles
        self._boxes_inv = self._boxes.box_T_world
        fixed, tcp_p = robot.tcp_fixed_points()
        self._fixed = fixed
        self._fixed_p = tcp_p
        self._point_span = np.linalg.norm(tcp_p, axis=1)
        self._segment_span = self._point_span.reshape(-1, 2).max(axis=1)
        pad = scene.segment_pad
        self._pad = np.zeros(robot.n_segments) if pad is None else np.asarray(pad, float)
        pairs = fixed.reshape(-1, 2)
        length = np.linalg.norm(tcp_p[1::2] - tcp_p[0::2], axis=1)
        self._rigid = np.flatnonzero(pairs.all(axis=1) & (length > 1e-9))
        one = pairs.any(axis=1) & ~pairs.all(axis=1)
        self._ends = np.flatnonzero(np.repeat(one, 2) & fixed)

    def pose_refusal(
        self,
        base_T_goal: np.ndarray,
        position_tolerance: float = 0.0,
        orientation_tolerance: float = 0.0,
    ) -> GoalRefusal | None:
        """Why no collision-free configuration reaches the pose ``base_T_goal (4, 4)`` (base
        frame) within the tolerances (m, rad): a segment rigid in the TCP frame overlaps an
        obstacle expanded by its r_k + a_o (kind ``"pose"``), or ``None`` when none does
        (see the module docstring).

        Every point rigid in the TCP frame at ``x`` moves by at most ``position_tolerance +
        orientation_tolerance * |x|`` between the goal and a pose within tolerance of it; each
        segment's boxes shrink by that much (``|x|`` of its farther end) before the test, so
        the refusal holds for every such pose.
        """
        if self._boxes.count == 0 or not self._fixed.any():
            return None
        goal = np.asarray(base_T_goal, dtype=float)
        # Per segment: its points move at most tol_p + tol_r * (its farthest end's |x|).
        shrink = position_tolerance + orientation_tolerance * self._segment_span
        world = self._fixed_p @ goal[:3, :3].T + goal[:3, 3]
        pad = self._pad - shrink
        # A tolerance larger than a box leaves nothing to test against (never a refusal).
        testable = self._boxes.half_extents.min() + pad > 0.0
        if self._rigid.size:
            k = self._rigid[testable[self._rigid]]
            overlap = segment_box_overlap(world[2 * k], world[2 * k + 1], self._boxes, pad[k])
            if np.any(overlap > 0.0):
                seg, box = np.unravel_index(int(np.argmax(overlap)), overlap.shape)
                return self._pose_message(int(k[seg]), int(box), float(overlap[seg, box]))
        if self._ends.size:
            p = world[self._ends]
            local = np.einsum("gij,bj->bgi", self._boxes_inv[:, :3, :3], p)
            local += self._boxes_inv[None, :, :3, 3]
            reach = position_tolerance + orientation_tolerance * self._point_span[self._ends]
            end_pad = self._pad[self._ends // 2] - reach
            half = self._boxes.half_extents[None] + end_pad[:, None, None]
            inside = np.all(np.abs(local) < half, axis=2)
            if inside.any():
                end, box = np.argwhere(inside)[0]
                return self._pose_message(int(self._ends[end] // 2), int(box), 0.0)
        return None

    def _pose_message(self, seg: int, box: int, overlap: float) -> GoalRefusal:
        """The ``"pose"`` refusal of segment ``seg`` in box ``box``."""
        spec = self._robot.segments[seg]
        what = f"the held object '{spec.attached}'" if spec.attached else (
            f"link segment {seg} ({spec.from_frame} → {spec.to_frame})"
        )
        depth = f" runs {overlap:.3f} m" if overlap > 0 else " ends"
        margin = float(self._robot.segment_radii[seg]) + self._offset
        return GoalRefusal(
            "pose",
            f"goal pose puts {what}, which is rigid in the TCP frame,{depth} inside obstacle "
            f"'{self._boxes.names[box]}' expanded by a_r + a_o = {margin:.3f} m: no "
            "collision-free configuration reaches this pose",
        )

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


def pose_acceptance(
    scene: Scene,
    samples: int = 2000,
    seed: int = 0,
    position_tolerance: float = 1e-3,
    orientation_tolerance: float = 0.01,
) -> float:
    """Share of the target region's goal *poses* (positions the position rule accepts,
    orientations drawn as the trainer draws them) that the pose rule leaves reachable
    (:meth:`GoalCheck.pose_refusal` at the service's default tolerances); 1.0 when the rule
    accepts no position at all."""
    if samples < 1:
        raise ValueError("samples must be >= 1")
    pos, rot = scene.target_region.sample(np.random.default_rng(seed), samples)
    goals = scene.goal_in_base(pos, rot)
    check = GoalCheck(scene)
    accepted = goals[check.accepts(goals[:, :3, 3])]
    if not len(accepted):
        return 1.0
    free = [
        check.pose_refusal(g, position_tolerance, orientation_tolerance) is None
        for g in accepted
    ]
    return float(np.mean(free))

